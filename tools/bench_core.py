"""`python tools/bench.py core`: the compiled simulation core (issue 14), measured.

- The full default run (`make evolve`: dse evolve --num-worlds 2 --num-bots 4, 100 generations,
  population 30, 60-s evaluations, its post-evaluation and report), in this process as `dse evolve`
  runs it: its wall time split into start-up / generations (waiting for evaluations, writing each
  generation's files, the EA's own work) / post-evaluation / report, the world processes' and the
  coordinator's CPU seconds, simulated robot-seconds per wall second and evaluations per second.
- CPU ms per 60-s evaluation in one world process (4 bots, isolated, arena_empty, the default
  noise): genomes as the EA makes them (create + mutate), the example genome, that run's hall of
  fame (evolved genomes, which drive along walls), and the EA's through the Python path of a
  fitness plug-in; simulated robot-seconds per CPU second.
- The dynamic model's real-time factor (one world, 1 and 4 bots).
- The coordinator's scheduling limit: a run of short evaluations (30 s simulated), population 60.

CPU time (time.process_time, getrusage) is the steady figure on a shared machine; wall times are
what a user waits, and grow with whatever else runs (the load average is printed).
"""

from __future__ import annotations

import json
import os
import random
import resource
import tempfile
import time
from datetime import datetime
from pathlib import Path

from dse_cli import config as cfgmod
from dse_cli.episodes.episode import run_on_world
from dse_cli.genome import genome_to_dict, load_genome
from dse_cli.genome.operators import create, mutate
from dse_cli.records import EvalRequest
from dse_cli.resources import template
from dse_cli.run.evaluate import derive_seed, prepare
from dse_cli.sim.world import World

PLUGIN = "from dse_cli.fitness import Driver\n\nclass Same(Driver):\n    pass\n"  # a plug-in: the Python path


def cpu_per_eval(genomes: str | list, rounds: int, n: int = 40, fitness_file: str = "") -> tuple[float, float]:
    """(min over rounds of CPU ms per 60-s evaluation, wall ms per evaluation) on one world, 4 bots."""
    flags = {"file_fitness": fitness_file, "fitness": "Same"} if fitness_file else {}
    cfg = cfgmod.load(None, {"num_bots": 4, "seed": 1, **flags}, cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    spec = prep.template.spec
    if isinstance(genomes, list):
        gs = (genomes * n)[:n]
    elif genomes == "example":
        gs = [genome_to_dict(load_genome(template("example_genome.json"), spec))] * n
    else:
        rng = random.Random(3)
        gs = [genome_to_dict(mutate(create(spec, rng, 4), spec, rng)) for _ in range(n)]
    world = World(prep.world, 4, "isolated", cfg.time_cycle, "analytic")
    reqs = [EvalRequest(i, g, derive_seed(1, i, 0), 0) for i, g in enumerate(gs)]
    best_cpu = best_wall = float("inf")
    try:
        run_on_world(world, prep.setup, reqs[:4])  # warm up
        for _ in range(rounds):
            c0, w0 = time.process_time(), time.perf_counter()
            assert all(r.status == "DONE" for r in run_on_world(world, prep.setup, reqs))
            best_cpu = min(best_cpu, (time.process_time() - c0) / n * 1e3)
            best_wall = min(best_wall, (time.perf_counter() - w0) / n * 1e3)
    finally:
        world.close()
    return best_cpu, best_wall


def eval_split(n: int = 80, rounds: int = 3) -> dict[str, float]:
    """CPU ms per 60-s evaluation (EA genomes, one world of 4 bots, as cpu_per_eval) split into the
    compiled control cycles (Batch.advance), the lidar noise draws (Episode.draw_noise) and the rest
    (Python: the episode's set-up from the genome dict, wheel-slip draws, its result, the Runner)."""
    from dse_cli.episodes import episode

    cfg = cfgmod.load(None, {"num_bots": 4, "seed": 1}, cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    rng = random.Random(3)
    spec = prep.template.spec
    reqs = [EvalRequest(i, genome_to_dict(mutate(create(spec, rng, 4), spec, rng)), derive_seed(1, i, 0), 0)
            for i in range(n)]
    spent = {"cycles": 0.0, "noise": 0.0}
    advance, draw = episode.Batch.advance, episode.Episode.draw_noise

    def timed(key: str, fn):
        def wrapper(*args):
            t = time.process_time()
            try:
                return fn(*args)
            finally:
                spent[key] += time.process_time() - t
        return wrapper

    world = World(prep.world, 4, "isolated", cfg.time_cycle, "analytic")
    best: dict[str, float] = {}
    try:
        run_on_world(world, prep.setup, reqs[:4])
        episode.Batch.advance, episode.Episode.draw_noise = timed("cycles", advance), timed("noise", draw)
        for _ in range(rounds):
            spent["cycles"] = spent["noise"] = 0.0
            c0 = time.process_time()
            run_on_world(world, prep.setup, reqs)
            total = time.process_time() - c0
            got = {"total": total, **spent, "rest": total - spent["cycles"] - spent["noise"]}
            if not best or got["total"] < best["total"]:
                best = got
    finally:
        episode.Batch.advance, episode.Episode.draw_noise = advance, draw
        world.close()
    return {k: v / n * 1e3 for k, v in best.items()}


STARTUP = """
import sys, time, resource
t = time.perf_counter()
from dse_cli import config as cfgmod
from dse_cli.backends.coordinator import config_data
from dse_cli.backends.worldproc import open_world
from dse_cli.proctree import end_quickly
from pathlib import Path
runner = open_world(config_data(cfgmod.load(None, {"num_bots": 4}, cwd=Path("/nonexistent"))), "bench")
u = resource.getrusage(resource.RUSAGE_SELF)
print(u.ru_utime + u.ru_stime, time.perf_counter() - t, flush=True)
runner.world.close()
if sys.argv[1] == "quick":
    end_quickly()
"""


def startup_cost(rounds: int) -> tuple[float, float, float, float]:
    """(CPU s, wall s) of a world process's start: a fresh Python importing dse, Numba, PyBullet and
    loading the compiled core, then building the default world of 4 bots; and the CPU s of its end, as
    an interpreter's exit and as proctree.end_quickly's (best of rounds, each)."""
    import subprocess
    import sys

    def children_cpu() -> float:
        u = resource.getrusage(resource.RUSAGE_CHILDREN)
        return u.ru_utime + u.ru_stime

    def once(how: str) -> tuple[float, float, float]:
        before = children_cpu()
        out = subprocess.run([sys.executable, "-c", STARTUP, how], capture_output=True, text=True, check=True).stdout
        cpu, wall = (float(v) for v in out.split())
        return cpu, wall, children_cpu() - before - cpu  # the whole process's CPU, its end included

    slow = [once("exit") for _ in range(rounds)]
    quick = [once("quick") for _ in range(rounds)]
    both = slow + quick
    return (min(g[0] for g in both), min(g[1] for g in both), min(g[2] for g in slow), min(g[2] for g in quick))


def dynamic_rtf(num_bots: int, rounds: int, time_eval: float = 20.0) -> tuple[float, float]:
    """(simulated robot-s per CPU s, per wall s) of one dynamic-model world, example genome, arena_gate
    (best of rounds: the steadiest figure on a shared machine)."""
    from dse_cli.sim.physics import build_world

    cfg = cfgmod.load(None, {"world": "arena_gate", "num_bots": num_bots, "time_eval": time_eval, "seed": 1,
                             "physics": "dynamic"}, cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    genome = genome_to_dict(load_genome(template("example_genome.json"), prep.template.spec))
    world = build_world(prep.world, cfg)
    cpu = wall = 0.0
    try:
        for r in range(rounds):
            reqs = [EvalRequest(0, genome, derive_seed(1, r, i), i) for i in range(num_bots)]
            c0, w0 = time.process_time(), time.perf_counter()
            assert all(x.status == "DONE" for x in run_on_world(world, prep.setup, reqs))
            cpu = max(cpu, num_bots * time_eval / (time.process_time() - c0))
            wall = max(wall, num_bots * time_eval / (time.perf_counter() - w0))
    finally:
        world.close()
    return cpu, wall


def full_run(generations: int = 100, **flags: object) -> dict[str, float]:
    """The default evolve run as dse evolve does it (world start-up, generations, post-evaluation, its
    report while the worlds still run); wall seconds of each part (start-up: until every world said it is ready, from
    events.jsonl; within the generations: waiting for evaluations, writing the generation's files,
    and the rest, the EA's own work), the coordinator's CPU seconds and the world processes' CPU
    seconds (all of it: start-up, evaluations, the report's simulation, idling)."""
    from dse_cli.backends.coordinator import Coordinator
    from dse_cli.pictures.report import write_report
    from dse_cli.run import evolve as run
    from dse_cli.run.outputs import Writer

    cfg = cfgmod.load(None, {"num_worlds": 2, "num_bots": 4, "seed": 1, "num_generations": generations, **flags},
                      cwd=Path("/nonexistent"))
    marks: dict[str, float] = {}
    spent = {"evaluate": 0.0, "outputs": 0.0}

    def timed(key: str, fn):
        def wrapper(*args, **kw):
            t = time.perf_counter()
            marks.setdefault(f"first_{key}", t)
            try:
                return fn(*args, **kw)
            finally:
                spent[key] += time.perf_counter() - t
        return wrapper

    evaluate, output_files, wait = Coordinator.evaluate, run.output_files, Writer.wait
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        cpu0, kids0 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        p = run.plan(cfg, Path(tmp) / "run")
        evals = [0]

        def on_generation(row, evo) -> None:
            marks.setdefault("first", time.perf_counter())
            evals[0] += row.evaluations

        def on_start() -> None:
            marks["ready"] = time.perf_counter()

        def on_post_eval(done: int, total: int) -> None:
            if "post" not in marks:
                marks["post"], marks["eval_at_post"] = time.perf_counter(), spent["evaluate"]
            marks["n_post"] = total

        def on_end(coordinator) -> None:  # as dse evolve: the report, its best simulated on the run's worlds
            marks["post_end"] = time.perf_counter()
            write_report(p.run_dir, evaluate=coordinator.evaluate)
            marks["report_end"] = time.perf_counter()

        epoch0 = time.time() - (time.perf_counter() - t0)
        # writing outputs: encoding them, and waiting for the writer thread (its writes beside the breeding are hidden)
        Coordinator.evaluate, run.output_files = timed("evaluate", evaluate), timed("outputs", output_files)
        Writer.wait = timed("outputs", wait)
        try:
            run.execute(p, on_generation=on_generation, on_start=on_start, on_post_eval=on_post_eval, on_end=on_end)
        finally:
            Coordinator.evaluate, run.output_files, Writer.wait = evaluate, output_files, wait
        t_end = time.perf_counter()
        events = [json.loads(line) for line in (p.run_dir / "events.jsonl").read_text().splitlines()]
        ready_at = [datetime.fromisoformat(e["time"]).timestamp() - epoch0
                    for e in events if e["event"] == "world_start"]
        marks["ready"] = t0 + max(ready_at, default=marks.get("ready", t0) - t0)  # every world ready
        cpu1, kids1 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        t_report = marks["report_end"] - marks["post_end"]
        hof = [h["genome"] for h in json.loads((p.run_dir / "hall_of_fame.json").read_text())["individuals"]]
    ready = marks.get("ready", t0)
    post = marks.get("post", t_end)
    gens = post - ready
    # the first generation's wait includes the worlds' start-up
    wait = marks.get("eval_at_post", spent["evaluate"]) - max(0.0, ready - marks.get("first_evaluate", ready))
    return {"start": ready - t0, "evals": gens, "wait": wait, "outputs": spent["outputs"],
            "ea": gens - wait - spent["outputs"], "post": marks["post_end"] - post, "report": t_report,
            "total": t_end - t0, "n": evals[0], "n_post": int(marks.get("n_post", 0)),
            "coord_cpu": (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime),
            "world_cpu": (kids1.ru_utime - kids0.ru_utime) + (kids1.ru_stime - kids0.ru_stime), "hof": hof}


def print_full_run(r: dict[str, float], what: str) -> None:
    """full_run's breakdown: wall seconds of each part, CPU seconds, simulated robot-seconds per wall second."""
    n_all = r["n"] + r["n_post"]
    print(f"# {what}, {r['n']} evaluations of 60 s and {r['n_post']} of post-evaluation, report); load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"wall {r['total']:.1f} s = start-up {r['start']:.1f} s + generations {r['evals']:.1f} s "
          f"(waiting for evaluations {r['wait']:.1f} s, writing outputs {r['outputs']:.1f} s, EA {r['ea']:.1f} s) "
          f"+ post-evaluation {r['post']:.1f} s + report {r['report']:.1f} s")
    print(f"CPU: world processes {r['world_cpu']:.1f} s ({r['world_cpu'] / n_all * 1e3:.1f} ms per evaluation, "
          f"start-up and idling included), coordinator {r['coord_cpu']:.1f} s; "
          f"{n_all * 60 / max(r['evals'] + r['post'], 1e-9):.0f} simulated robot-s per wall s in the evaluations, "
          f"{n_all * 60 / r['total']:.0f} over the whole run, {r['n'] / max(r['evals'], 1e-9):.1f} evaluations/s")


class StandIn:
    """An evaluator without worlds for the coordinator's own work: a fitness from a hash of the genome and a
    seeded noise, and an end position (what the EA reads of a result)."""

    counters = {"retries": 0, "restarts": 0, "timeouts": 0}

    def __init__(self) -> None:
        self.spent = 0.0

    def evaluate(self, requests):
        import hashlib

        from dse_cli.records import DONE, EvalResult

        t = time.process_time()
        out = []
        for r in requests:
            h = int(hashlib.sha256(json.dumps(r.genome, sort_keys=True).encode()).hexdigest()[:8], 16)
            rng = random.Random(r.seed)
            out.append(EvalResult(r.uid, r.index, DONE, (h % 1000) / 100 + rng.gauss(0, 1),
                                  end_xy_m=(rng.random(), rng.random())))
        self.spent += time.process_time() - t
        return out


def coordinator_work(generations: int = 100, **flags: object) -> dict[str, float]:
    """CPU ms per generation of the coordinator's serial work in the default run (population 30), with a
    stand-in evaluator instead of worlds: the EA's step (breeding, survivors, hall of fame, stats row),
    encoding the generation's three files, and writing them (temp file, fsync, rename; the fsyncs' wait is
    not CPU: wall ms too)."""
    from dse_cli.run import evolve as run
    from dse_cli.storage import atomic_write_files

    cfg = cfgmod.load(None, {"num_worlds": 2, "num_bots": 4, "seed": 1, "num_generations": generations, **flags},
                      cwd=Path("/nonexistent"))
    got = {"ea": 0.0, "encode": 0.0, "write": 0.0, "write_wall": 0.0}
    with tempfile.TemporaryDirectory() as tmp:
        p = run.plan(cfg, Path(tmp) / "run")
        p.run_dir.mkdir()
        ev = StandIn()
        while not p.evolution.done:
            t = time.process_time()
            p.evolution.step(ev)
            t1 = time.process_time()
            files = run.output_files(p)
            t2, w2 = time.process_time(), time.perf_counter()
            atomic_write_files(files)
            got["ea"] += t1 - t
            got["encode"] += t2 - t1
            got["write"] += time.process_time() - t2
            got["write_wall"] += time.perf_counter() - w2
        got["ea"] -= ev.spent
        n = p.evolution.generation
    return {k: v / n * 1e3 for k, v in got.items()}


def bench_core(quick: bool) -> None:
    from dse_cli.backends.corecache import precompile

    rounds = 2 if quick else 3
    t = time.perf_counter()
    precompile()  # what make setup does: the world processes below load the compiled core, not compile it
    print(f"# make setup's precompile step (python -m dse_cli.backends.worldproc): {time.perf_counter() - t:.1f} s "
          "(compiles only when the core's sources changed since the last time)")
    r = full_run(10 if quick else 100)
    print_full_run(r, "the full default run (make evolve: 2 worlds x 4 bots")
    c = coordinator_work(20 if quick else 100)
    print(f"# the coordinator's serial work per generation (default run, stand-in evaluator): EA {c['ea']:.1f} ms "
          f"CPU, encoding the files {c['encode']:.1f} ms CPU, writing them {c['write']:.1f} ms CPU / "
          f"{c['write_wall']:.1f} ms wall (in dse evolve a thread writes them while the next generation breeds)")
    print("# one 60-s evaluation in one world process (4 bots, isolated, arena_empty, 360-ray lidar at 5 Hz, noise)")
    print(f"{'genomes':<30} {'CPU ms/eval':>11} {'wall ms/eval':>12} {'robot-s per CPU s':>18}")
    for label, genomes, plugin in (("EA (create+mutate)", "ea", False), ("example genome", "example", False),
                                   ("that run's hall of fame", r["hof"], False), ("EA, fitness plug-in", "ea", True)):
        with tempfile.TemporaryDirectory() as tmp:
            path = ""
            if plugin:
                path = str(Path(tmp) / "fitness.py")
                Path(path).write_text(PLUGIN)
            cpu, wall = cpu_per_eval(genomes, rounds, fitness_file=path)
        print(f"{label:<30} {cpu:>11.2f} {wall:>12.2f} {60_000 / cpu:>18.0f}")
    cpu, wall, end_exit, end_quick = startup_cost(rounds)
    print(f"# a world process's start-up (imports, the compiled core loaded, default world built): {cpu:.2f} s CPU, "
          f"{wall:.2f} s wall; its end: {end_exit:.3f} s CPU as an interpreter's exit, {end_quick:.3f} s as "
          "proctree.end_quickly's (what a world process without a fitness plug-in does)")
    sp = eval_split(rounds=rounds)
    print(f"# its split (EA genomes): {sp['total']:.2f} ms = compiled cycles {sp['cycles']:.2f} ms + lidar noise "
          f"draws {sp['noise']:.2f} ms + Python (set-up, result, runner) {sp['rest']:.2f} ms")
    for bots in (1, 4):
        per_cpu, per_wall = dynamic_rtf(bots, rounds)
        print(f"# dynamic model, one world, {bots} bot(s), example genome in arena_gate: {per_cpu:.0f} simulated "
              f"robot-s per CPU s, {per_wall:.0f} per wall s")
    s = full_run(10 if quick else 30, time_eval=30.0, num_population=60, num_post_eval=0)
    print(f"# load average {os.getloadavg()[0]:.1f} now")
    print(f"# the coordinator's limit: evaluations of 30 s simulated time, population 60, 2 worlds x 4 bots: "
          f"{s['n'] / max(s['evals'], 1e-9):.0f} evaluations/s, coordinator CPU {s['coord_cpu']:.1f} s "
          f"of {s['evals']:.1f} s ({s['n'] / max(s['coord_cpu'], 1e-9):.0f} evaluations per coordinator CPU s)")
