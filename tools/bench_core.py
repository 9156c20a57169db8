"""`python tools/bench.py core`: the compiled simulation core (issue 14), measured.

- CPU ms per 60-s evaluation in one world process (4 bots, isolated, arena_empty, the default
  noise): genomes as the EA makes them (create + mutate), the example genome, and the same through
  the Python path of a fitness plug-in; simulated robot-seconds per CPU second and per wall second.
- The dynamic model's real-time factor (one world, one bot).
- The full default run (`make evolve`: dse evolve --num-worlds 2 --num-bots 4, 100 generations,
  population 30, 60-s evaluations, its post-evaluation and report), in this process as `dse evolve`
  runs it, its wall time split into start-up / evaluations / post-evaluation / report, and the
  coordinator's own CPU time.
- The coordinator's scheduling limit: the same run with evaluations of ~5 ms (a few simulated
  seconds each).

CPU time (time.process_time) is the steady figure on a shared machine; wall times are what a user
waits, and grow with whatever else runs.
"""

from __future__ import annotations

import json
import random
import resource
import tempfile
import time
from datetime import datetime
from pathlib import Path

from dse_cli import config as cfgmod
from dse_cli.episode import run_on_world
from dse_cli.evaluate import derive_seed, prepare
from dse_cli.genome import genome_to_dict, load_genome
from dse_cli.genome.operators import create, mutate
from dse_cli.records import EvalRequest
from dse_cli.resources import template
from dse_cli.sim.world import World

PLUGIN = "from dse_cli.fitness import Driver\n\nclass Same(Driver):\n    pass\n"  # a plug-in: the Python path


def cpu_per_eval(genomes: str, rounds: int, n: int = 40, fitness_file: str = "") -> tuple[float, float]:
    """(min over rounds of CPU ms per 60-s evaluation, wall ms per evaluation) on one world, 4 bots."""
    flags = {"file_fitness": fitness_file, "fitness": "Same"} if fitness_file else {}
    cfg = cfgmod.load(None, {"num_bots": 4, "seed": 1, **flags}, cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    spec = prep.template.spec
    if genomes == "example":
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


def full_run(generations: int = 100, **flags: object) -> dict[str, float]:
    """The default evolve run as run.execute does it (world start-up, generations, post-evaluation),
    then its report; wall seconds of each part (start-up: until every world said it is ready, from
    events.jsonl) and the coordinator's CPU seconds."""
    from dse_cli import run
    from dse_cli.report import write_report

    cfg = cfgmod.load(None, {"num_worlds": 2, "num_bots": 4, "seed": 1, "num_generations": generations, **flags},
                      cwd=Path("/nonexistent"))
    marks: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        cpu0 = resource.getrusage(resource.RUSAGE_SELF)
        p = run.plan(cfg, Path(tmp) / "run")
        evals = [0]

        def on_generation(row, evo) -> None:
            marks.setdefault("first", time.perf_counter())
            evals[0] += row.evaluations

        def on_start() -> None:
            marks["ready"] = time.perf_counter()

        def on_post_eval(done: int, total: int) -> None:
            marks.setdefault("post", time.perf_counter())

        epoch0 = time.time() - (time.perf_counter() - t0)
        run.execute(p, on_generation=on_generation, on_start=on_start, on_post_eval=on_post_eval)
        t_end = time.perf_counter()
        events = [json.loads(line) for line in (p.run_dir / "events.jsonl").read_text().splitlines()]
        ready_at = [datetime.fromisoformat(e["time"]).timestamp() - epoch0
                    for e in events if e["event"] == "world_start"]
        marks["ready"] = t0 + max(ready_at, default=marks.get("ready", t0) - t0)  # every world ready
        cpu1 = resource.getrusage(resource.RUSAGE_SELF)
        write_report(p.run_dir)
        t_report = time.perf_counter() - t_end
    ready = marks.get("ready", t0)
    post = marks.get("post", t_end)
    return {"start": ready - t0, "evals": post - ready, "post": t_end - post, "report": t_report,
            "total": t_end - t0 + t_report, "n": evals[0],
            "coord_cpu": (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)}


def bench_core(quick: bool) -> None:
    rounds = 2 if quick else 3
    print("# one 60-s evaluation in one world process (4 bots, isolated, arena_empty, 360-ray lidar at 5 Hz, noise)")
    print(f"{'genomes':<22} {'CPU ms/eval':>11} {'wall ms/eval':>12} {'robot-s per CPU s':>18}")
    for label, genomes, plugin in (("EA (create+mutate)", "ea", False), ("example genome", "example", False),
                                   ("EA, fitness plug-in", "ea", True)):
        with tempfile.TemporaryDirectory() as tmp:
            path = ""
            if plugin:
                path = str(Path(tmp) / "fitness.py")
                Path(path).write_text(PLUGIN)
            cpu, wall = cpu_per_eval(genomes, rounds, fitness_file=path)
        print(f"{label:<22} {cpu:>11.2f} {wall:>12.2f} {60_000 / cpu:>18.0f}")
    import bench

    print(f"# dynamic model, one world, 1 bot, example genome in arena_gate: real-time factor "
          f"{bench.physics_rtf('dynamic', 1, 20.0, rounds):.0f}x")
    r = full_run(10 if quick else 100)
    print(f"# the full default run (make evolve: 2 worlds x 4 bots, {r['n']} evaluations of 60 s, "
          "post-evaluation, report)")
    print(f"wall {r['total']:.1f} s = start-up {r['start']:.1f} s + evaluations {r['evals']:.1f} s "
          f"+ post-evaluation {r['post']:.1f} s + report {r['report']:.1f} s; coordinator CPU {r['coord_cpu']:.1f} s; "
          f"{r['n'] * 60 / max(r['evals'], 1e-9):.0f} simulated robot-s per wall s in the evaluations")
    s = full_run(10 if quick else 30, time_eval=30.0, num_population=60, num_post_eval=0)
    print(f"# the coordinator's limit: evaluations of 30 s simulated time (~5 ms), population 60, 2 worlds x 4 bots: "
          f"{s['n'] / max(s['evals'], 1e-9):.0f} evaluations/s, coordinator CPU {s['coord_cpu']:.1f} s "
          f"of {s['evals']:.1f} s")
