"""`dse post-eval RUN_DIR`: the hall of fame of a finished (or stopped) run on fresh seeds."""

from __future__ import annotations

import math
import signal
from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from rich.table import Table

from .app import app, out, print_table, print_world_warnings, std_text, user_errors


@app.command("post-eval")
@user_errors
def post_eval_cmd(
    run_dir: Annotated[Optional[Path], typer.Argument(help="a run directory written by dse evolve "
                                                      "[default: the latest run]", show_default=False)] = None,
    physics: Annotated[Optional[str], typer.Option(help="also evaluate in this physics, kinematic or dynamic "
                                                   "(the reality gap) [default: the run's post_eval_physics]")]
    = None,
    repeats: Annotated[Optional[int], typer.Option(min=1, max=100000, help="fresh seeds per individual "
                                                   "[default: the run's num_post_eval, or 10]")] = None,
    seed: Annotated[Optional[int], typer.Option(min=0, help="seed of the fresh-seed stream (disjoint from the "
                                                "run's seeds whatever it is) [default: the run's seed]")] = None,
    num_worlds: Annotated[Optional[int], typer.Option(min=1, max=256, help="world processes "
                                                      "[default: the run's]")] = None,
    targets: Annotated[Optional[Path], typer.Option(help="eval_targets.json: also evaluate the hall of fame on "
                                                    "its ros2 robots, in real time (columns fitness_post_ros2_NAME "
                                                    "and gap_ros2_NAME: the reality gap on hardware)")] = None,
    target_repeats: Annotated[int, typer.Option(min=1, max=1000, help="evaluations of each individual on each "
                                                "ros2 robot (each lasts time_eval wall seconds)")] = 1,
    bag: Annotated[Optional[Path], typer.Option(help="with --targets: record the ros2 robots' scan, odom, cmd_vel "
                                                "and FSM state (dse_state) to this rosbag2 (MCAP) folder")] = None,
) -> None:
    """Post-evaluate a run's hall of fame on fresh seeds (post_eval.csv, hall_of_fame.json) with the
    run's own config.toml (world, fitness, plug-ins, ...), on world processes. What is already in
    post_eval.json is not evaluated again: a stopped post-eval resumes, a repeated one changes nothing."""
    from .. import config as cfgmod
    from ..episodes.assembly import prepare
    from ..errors import ConfigError, DseError, Interrupted
    from ..run import posteval, runs
    from ..storage import lock_run_dir
    from .evolve import raise_interrupt

    found = runs.resolve(run_dir, "post-eval")
    if found.how:
        out.print(f"post-eval: using {found.how}", markup=False)
    run_dir = found.run_dir or found.path
    if not (run_dir / "config.toml").is_file():
        raise DseError(f"{run_dir}: no config.toml; dse post-eval needs a run directory written by dse evolve")
    cfg = cfgmod.from_mapping(cfgmod.read_toml(run_dir / "config.toml"), str(run_dir / "config.toml"))
    if num_worlds is not None:
        cfg = cfg.replace(num_worlds=num_worlds)
    if physics is not None and physics not in ("kinematic", "dynamic"):
        raise ConfigError(f"--physics: '{physics}' is not one of kinematic, dynamic")
    phs = posteval.physics_list(cfg, physics)
    for ph in phs:  # everything checked before any world starts
        prep = prepare(cfg.replace(physics=ph))
    print_world_warnings(prep.world)
    k = repeats or cfg.num_post_eval or 10
    if bag is not None and targets is None:
        raise ConfigError("--bag records the ros2 robots of post-eval: give it with --targets")
    recording: dict[str, Any] = {}  # the bag's record(), once it is open
    opened: list[Any] = []  # the robots' evaluators, to tell afterwards whether one was lost
    robots = _robots(targets, cfg, recording, opened) if targets is not None else {}
    phs += list(robots)
    counts = {ph: target_repeats if ph in robots else k for ph in phs}
    from ..ros2.bag import check_free, open_bag

    check_free(bag)
    lock = lock_run_dir(run_dir)
    signal.signal(signal.SIGTERM, raise_interrupt)  # SIGTERM stops it as Ctrl-C does
    try:
        with open_bag(bag) as recording["record"]:
            rows = posteval.on_worlds(run_dir, cfg, phs, counts, seed, robots=robots)
    except KeyboardInterrupt:  # what ended DONE is kept in post_eval.json: the same command goes on from there
        given = [f"--physics {physics}" if physics else "", f"--repeats {repeats}" if repeats else "",
                 f"--seed {seed}" if seed is not None else "", f"--targets {targets}" if targets else ""]
        again = " ".join(["dse post-eval", str(run_dir), *filter(None, given)])
        raise Interrupted(f"post-eval interrupted; continue with: {again}") from None
    finally:
        lock.close()
    if bag is not None:
        out.print(f"bag written to {bag}")
    _print_rows(rows, phs)
    out.print(f"wrote {run_dir / 'post_eval.csv'}")
    lost = [robot.lost for robot in opened if robot.lost]
    if lost:  # said when it happened; the exit code of a FAIL (the README's table)
        from ..records import EXIT_CODES, FAIL

        raise typer.Exit(EXIT_CODES[FAIL])


def _print_rows(rows: list[dict[str, Any]], phs: list[str]) -> None:
    """post-eval's table: each hall-of-fame entry's in-run and fresh-seed fitness, one pair of columns
    (fitness, gap) per further physics or robot, and the best on fresh seeds."""
    from ..run import posteval

    table = Table(box=None, pad_edge=False)
    for col in ("rank", "uid", "in-run", "n", "fresh seeds", "std", "n", "failed"):
        table.add_column(col, justify="right")
    for ph in phs[1:]:
        table.add_column(ph, justify="right")
        table.add_column("gap", justify="right")

    def f(x: float) -> str:
        return "-" if isinstance(x, float) and math.isnan(x) else f"{x:.3f}"

    def failed(r: dict[str, Any]) -> str:  # the fresh-seed evaluations that did not end DONE, by status
        from ..records import RESULTS, Status

        return ", ".join(f"{st} {r[f'num_{st.lower()}_post']}" for st in RESULTS if st != Status.DONE
                         and r.get(f"num_{st.lower()}_post")) or "0"

    for r in rows:
        extra = [c for ph in phs[1:] for c in (f(r[f"fitness_post_{ph}"]), f(r[f"gap_{ph}"]))]
        table.add_row(str(r["rank"]), str(r["uid"]), f(r["fitness_run"]), str(r["num_evals_run"]),
                      f(r["fitness_post"]), std_text(r["std_post"], r["num_post"], f), str(r["num_post"]),
                      failed(r), *extra)
    print_table(table)
    top = posteval.best(rows)
    if top is not None:
        out.print(f"best on fresh seeds: uid {top['uid']} (rank {top['rank']}) {f(top['fitness_post'])} ± "
                  f"{std_text(top['std_post'], top['num_post'], f)} (n={top['num_post']})")


def _robots(targets: Path, cfg: object, recording: dict[str, Any], opened: list[Any]) -> dict[str, Any]:
    """The ros2 robots of an eval_targets.json as post-eval "physics" ros2_NAME -> opener of its evaluator
    (each evaluator it opens is appended to `opened`); its sim entries are left out (post-eval evaluates
    the run's own world)."""
    from ..errors import ConfigError
    from ..ros2.targets import load_targets
    from ..run.evaluate import prepare
    from .app import err

    entries = load_targets(targets)
    robots: dict[str, Any] = {}
    for t in entries:
        if "ros2" not in t:
            err.print(f"post-eval: target '{t['name']}' ({t['type']}) left out: post-eval --targets runs ros2 robots",
                      markup=False)
            continue
        key = f"ros2_{t['name']}"
        if key in robots or not t["name"].isidentifier():
            raise ConfigError(f"{targets}: target name '{t['name']}': ros2 targets need distinct names of letters, "
                              "digits and _ (they name post_eval.csv columns)")

        def opener(target: Any = t["ros2"]) -> Any:
            from ..ros2.target import RobotEvaluator

            opened.append(RobotEvaluator(prepare(cfg), target,  # type: ignore[arg-type]
                                         lambda line: err.print(line, markup=False), recording.get("record")))
            return opened[-1]

        robots[key] = opener
    if not robots:
        raise ConfigError(f"{targets}: no ros2 target to post-evaluate on")
    return robots
