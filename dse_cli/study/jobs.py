"""`dse study`: every condition x seed of a study.toml as one `dse evolve` run, its hall of fame
post-evaluated on fresh seeds, then the analysis (dse_cli.study.report).

The study directory (default studies/<name>/):

* ``study.toml``: the study file as last run (``dse study --analyse DIR`` reads it);
* ``conditions/<condition>.toml``: each condition's full configuration (what its runs were given);
* ``runs/<condition>_seed<seed>/``: one run directory per condition and seed (dse evolve's files);
* ``logs/``: one log per run and ``summary.json`` (runrepeat's, with each run's directory and exit codes);
* ``results.csv``, ``summary.md``, ``summary.tex``, ``figures/``, ``report/index.html``: the analysis.

A run directory is the truth of what is done: a finished run is never run again; a stopped one is
continued with ``dse evolve --resume``; a missing one is started.
"""

from __future__ import annotations

import shlex
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .. import config as cfgmod
from .. import reading
from ..errors import DseError, Interrupted
from ..run import runs as runsmod
from ..storage import atomic_write_text
from .spec import Study

STUDIES = Path("studies")
EXE = [sys.executable, "-m", "dse_cli.cli"]


@dataclass(frozen=True)
class Job:
    condition: str
    seed: int
    run_dir: Path
    config: Path  # the condition's configuration file
    state: str  # start, resume or finished

    @property
    def name(self) -> str:
        return self.run_dir.name

    def cmd(self) -> list[str]:
        if self.state == "resume":
            return [*EXE, "evolve", "--resume", str(self.run_dir), "--quiet", "--no-report"]
        return [*EXE, "evolve", "--config", str(self.config), "--seed", str(self.seed), "--run-dir",
                str(self.run_dir), "--quiet", "--no-report"]


def default_dir(study: Study) -> Path:
    return STUDIES / study.name


def run_dir(directory: Path, condition: str, seed: int) -> Path:
    return directory / "runs" / f"{condition}_seed{seed}"


def _state(path: Path) -> str:
    if not (path / "config.toml").is_file():
        return "start"
    if runsmod.is_running(path):
        raise DseError(f"{path} is in use by another dse evolve (another dse study?); wait for it to end, or stop it")
    return "finished" if runsmod.info(path).status == "finished" else "resume"


def plan(study: Study, directory: Path, resume: bool) -> list[Job]:
    """Every condition x seed (seed by seed, so that a stopped study is balanced), and what each needs.
    Refuses a directory that holds a study unless `resume`, and a resume whose conditions changed."""
    directory = Path(directory)
    if (directory / "study.toml").exists() and not resume:
        raise DseError(f"{directory} holds a study already; continue it with --resume, analyse it with "
                       f"dse study --analyse {directory}, or choose another --dir")
    if directory.exists() and not directory.is_dir():
        raise DseError(f"--dir {directory} is a file, not a folder; choose another --dir")
    for c in study.conditions:
        path = directory / "conditions" / f"{c.name}.toml"
        if path.is_file() and reading.read_text(path, "condition") != cfgmod.to_toml(c.cfg):
            raise DseError(f"{study.path}: condition '{c.name}' differs from the one the study in {directory} began "
                           f"with ({path}); its finished runs would mix two settings: restore it, or start a new "
                           "study with another --dir (adding seeds or conditions is fine)")
    jobs = []
    for seed in study.seeds:
        for c in study.conditions:
            rd = run_dir(directory, c.name, seed)
            jobs.append(Job(c.name, seed, rd, directory / "conditions" / f"{c.name}.toml", _state(rd)))
    return jobs


def describe(jobs: list[Job]) -> list[str]:
    """The plan as lines: each run, what will happen to it, and its command."""
    out = []
    for j in jobs:
        what = "finished: skipped" if j.state == "finished" else j.state
        out.append(f"{j.name}: {what}" + ("" if j.state == "finished" else f"\n  {shlex.join(j.cmd())}"))
    todo = sum(j.state != "finished" for j in jobs)
    out.append(f"{len(jobs)} runs: {todo} to run, {len(jobs) - todo} finished")
    return out


def write_setup(study: Study, directory: Path) -> None:
    atomic_write_text(directory / "study.toml", study.text)
    for c in study.conditions:
        atomic_write_text(directory / "conditions" / f"{c.name}.toml", cfgmod.to_toml(c.cfg))


Launcher = Callable[[Job], None]


def execute(study: Study, directory: Path, jobs: list[Job], parallel: int = 1, backend: str = "local",
            echo: Callable[[str], None] = print, launcher: Launcher | None = None,
            orphans: bool = False) -> None:
    """Run the jobs that are not finished, up to `parallel` at once as `dse evolve` processes (local,
    through runrepeat: logs/ and logs/summary.json), as Ray tasks (backend ray), or one by one through
    `launcher` (in this process: tests); then make sure every finished run is post-evaluated."""
    from . import runrepeat

    directory = Path(directory)
    write_setup(study, directory)
    todo = [j for j in jobs if j.state != "finished"]
    try:
        if launcher is not None:
            for j in todo:
                launcher(j)
        elif backend == "ray" and todo:
            from .onray import run_on_ray

            run_on_ray(todo, directory / "logs", study.conditions[0].cfg.ray_address,
                       max(c.cfg.num_worlds for c in study.conditions), echo)
        elif todo:
            spec = runrepeat.Spec(study.path, time_poll_procs=0.2, time_sleep_runs=0.0, time_wait_cmd=0.0,
                                  time_wait_kill=10.0, wildcards={}, runs=[])
            runs = [runrepeat.Run(i, j.name, [j.cmd()]) for i, j in enumerate(todo)]
            runrepeat.run_all(spec, runs, directory / "logs", force=True, parallel=parallel, echo=echo,
                              orphans=orphans)
    except KeyboardInterrupt:
        raise Interrupted(f"interrupted; the finished runs are kept, the stopped ones resume: dse study "
                          f"{study.path} --dir {directory} --resume") from None
    for j in jobs:
        if j.run_dir.is_dir() and (j.run_dir / "config.toml").is_file() and \
                runsmod.info(j.run_dir).status == "finished":
            post_evaluate(j.run_dir)


def post_evaluate(run: Path) -> None:
    """The run's post-evaluation as its config.toml asks (num_post_eval, post_eval_physics), for what
    dse evolve did not finish (post_eval.json keeps what is done: nothing is evaluated twice)."""
    from ..run import posteval
    from ..storage import lock_run_dir

    cfg = cfgmod.from_mapping(cfgmod.read_toml(run / "config.toml"), str(run / "config.toml"))
    if cfg.num_post_eval < 1 or not posteval.read_hall_of_fame(run)["individuals"]:
        return
    physics = posteval.physics_list(cfg, None)
    store = posteval.Store(run)
    hof = posteval.read_hall_of_fame(run)["individuals"]
    if all(len(store.results(ph, cfg.seed, e["uid"])) >= cfg.num_post_eval for ph in physics for e in hof):
        return
    lock = lock_run_dir(run)
    try:
        posteval.on_worlds(run, cfg, physics, cfg.num_post_eval)
    finally:
        lock.close()


def load_saved(directory: Path) -> Study:
    """The study of a study directory (its study.toml), for --analyse."""
    from .spec import load

    path = Path(directory) / "study.toml"
    if not path.is_file():
        raise DseError(f"{directory}: no study.toml; --analyse needs a directory written by dse study")
    return load(path)


def jobs_of(study: Study, directory: Path) -> list[Job]:
    """Every condition x seed of the study with its state, for the analysis (nothing is checked)."""
    return [Job(c.name, s, rd, directory / "conditions" / f"{c.name}.toml",
                "finished" if (rd / "config.toml").is_file() and runsmod.info(rd).status == "finished" else "missing")
            for s in study.seeds for c in study.conditions for rd in [run_dir(directory, c.name, s)]]
