#!/usr/bin/env python3
"""dse benchmarks: ratios and rates measured on this machine in one run.

    python tools/bench.py            # world: real-time factor for num_bots 1, 2, 4, 8, both layouts
    python tools/bench.py --quick    # fewer repeats
    python tools/bench.py evolve     # a shortened default evolve run; projects the original's full run
    python tools/bench.py ray        # the Ray backend against the local one, its start-up, the scheduler's limit
    python tools/bench.py gate       # the headline: 10 default runs in arena_gate, their bests on fresh seeds

Prints the real-time factor (simulated robot-seconds per wall second) of one world process
evaluating the example genome with the full 360-ray lidar at 5 Hz, the same with PyBullet's
rayTestBatch lidar for comparison, and the cost of resetting a world between evaluations.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from dse_cli import config as cfgmod  # noqa: E402
from dse_cli.episode import run_on_world  # noqa: E402
from dse_cli.evaluate import derive_seed, prepare  # noqa: E402
from dse_cli.genome import genome_to_dict, load_genome  # noqa: E402
from dse_cli.records import EvalRequest  # noqa: E402
from dse_cli.resources import template  # noqa: E402
from dse_cli.sim.world import World  # noqa: E402


def world_rtf(world_name: str, num_bots: int, layout: str, lidar: str, time_eval: float, rounds: int) -> float:
    """Median RTF over `rounds` runs of num_bots evaluations (one per slot) on one world."""
    cfg = cfgmod.load(None, {"world": world_name, "num_bots": num_bots, "layout": layout, "lidar": lidar,
                             "time_eval": time_eval, "seed": 1}, cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    genome = genome_to_dict(load_genome(template("example_genome.json"), prep.template.spec))
    world = World(prep.world, num_bots, layout, cfg.time_cycle, lidar)
    rates = []
    try:
        for r in range(rounds):
            reqs = [EvalRequest(0, genome, derive_seed(1, r, i), i) for i in range(num_bots)]
            t0 = time.perf_counter()
            results = run_on_world(world, prep.setup, reqs)
            wall = time.perf_counter() - t0
            assert all(x.status == "DONE" for x in results)
            rates.append(num_bots * time_eval / wall)
    finally:
        world.close()
    return statistics.median(rates)


def reset_cost(rounds: int = 2000) -> float:
    cfg = cfgmod.load(None, {"seed": 1}, cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    world = World(prep.world, 1)
    t0 = time.perf_counter()
    for _ in range(rounds):
        world.reset_slot(0, -1.0, 1.0, 0.0)
        world.drive(0, 0.0, 0.0)  # the first contact query after a reset
    dt = (time.perf_counter() - t0) / rounds
    world.close()
    return dt


def bench_world(quick: bool) -> None:
    rounds = 3 if quick else 5
    print("# one world process, example genome, 360-ray lidar at 5 Hz, 60 s evaluations")
    print(f"{'world':<12} {'layout':<9} {'lidar':<9} {'bots':>4} {'RTF (robot-s per wall-s)':>26}")
    for world_name in ("arena_empty", "arena_gate"):
        for layout in ("isolated", "shared"):
            for n in (1, 2, 4, 8):
                rtf = world_rtf(world_name, n, layout, "analytic", 60.0, rounds)
                print(f"{world_name:<12} {layout:<9} {'analytic':<9} {n:>4} {rtf:>26.0f}")
    ref = world_rtf("arena_gate", 1, "isolated", "pybullet", 60.0, rounds)
    fast = world_rtf("arena_gate", 1, "isolated", "analytic", 60.0, rounds)
    print(f"{'arena_gate':<12} {'isolated':<9} {'pybullet':<9} {1:>4} {ref:>26.0f}")
    print(f"analytic lidar speed-up over rayTestBatch (arena_gate, 1 bot): {fast / ref:.1f}x")
    print(f"world reset between evaluations: {reset_cost() * 1e3:.3f} ms "
          f"({reset_cost() / (60.0 / fast) * 100:.3f} % of a 60 s evaluation)")


FULL_EVALS = 30 + 100 * (15 + 3)  # the original's default run: 1,830 evaluations of 60 s


def peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def evolve_once(num_worlds: int, num_bots: int, generations: int, world: str, **flags: object) -> dict[str, float]:
    import resource
    import tempfile

    from dse_cli import run
    from dse_cli.coordinator import Coordinator

    cfg = cfgmod.load(None, {"world": world, "num_worlds": num_worlds, "num_bots": num_bots, "seed": 1,
                             "num_generations": generations, **flags}, cwd=Path("/nonexistent"))
    with tempfile.TemporaryDirectory() as tmp:
        p = run.plan(cfg, Path(tmp) / "run")
        evo = p.evolution
        t0 = time.perf_counter()
        with Coordinator(cfg) as co:
            co.wait_ready()
            t_start = time.perf_counter() - t0
            cpu0 = resource.getrusage(resource.RUSAGE_SELF)
            t1 = time.perf_counter()
            evals = 0
            while not evo.done:
                row = evo.step(co)
                run.write_outputs(p)
                evals += row.evaluations
            wall = time.perf_counter() - t1
            cpu1 = resource.getrusage(resource.RUSAGE_SELF)
            rss_worlds = [peak_rss_mb(pid) for pid in co.pids()]
    coord_cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    return {"evals": evals, "wall": wall, "start": t_start, "eps": evals / wall,
            "rtf_world": evals * cfg.time_eval / wall / num_worlds, "coord_share": coord_cpu / wall,
            "rss_world": max(rss_worlds), "rss_coord": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def bench_evolve(quick: bool) -> None:
    gens = 5 if quick else 15
    print(f"# dse evolve with the default settings in arena_gate (360-ray lidar, 60 s evaluations), "
          f"{gens} generations, projected to the original's full run ({FULL_EVALS} evaluations)")
    print(f"{'worlds':>6} {'bots':>4} {'evals/s':>8} {'RTF/world':>9} {'coord CPU':>9} {'full run':>9} "
          f"{'world RSS':>10} {'coord RSS':>10}")
    base = None
    for worlds, bots in ((1, 1), (2, 1), (2, 2), (2, 4)):
        r = evolve_once(worlds, bots, gens, "arena_gate")
        base = base or r["eps"]
        full = r["start"] + FULL_EVALS / r["eps"]
        print(f"{worlds:>6} {bots:>4} {r['eps']:>8.1f} {r['rtf_world']:>9.0f} {r['coord_share'] * 100:>8.2f}% "
              f"{full / 60:>7.2f} m {r['rss_world']:>8.0f} MB {r['rss_coord']:>8.0f} MB"
              f"   ({r['eps'] / base:.2f}x one world)")


def bench_ray(quick: bool) -> None:
    gens = 5 if quick else 15
    print(f"# the same run ({gens} default generations in arena_gate, 60 s evaluations) on both backends")
    print(f"{'backend':<8} {'worlds':>6} {'bots':>4} {'evals/s':>8} {'start-up':>9} {'vs local':>9}")
    for bots in (1, 4):
        local = evolve_once(2, bots, gens, "arena_gate")
        ray_ = evolve_once(2, bots, gens, "arena_gate", backend="ray")
        print(f"{'local':<8} {2:>6} {bots:>4} {local['eps']:>8.1f} {local['start']:>8.2f}s {1:>9.2f}")
        print(f"{'ray':<8} {2:>6} {bots:>4} {ray_['eps']:>8.1f} {ray_['start']:>8.2f}s "
              f"{ray_['eps'] / local['eps']:>9.2f}")
    print("# the scheduler's own limit: evaluations of 0.01 s simulated time (nearly free), 2 worlds x 8 bots")
    for backend in ("local", "ray"):
        r = evolve_once(2, 8, gens, "arena_empty", backend=backend, time_eval=0.01, num_population=60)
        print(f"{backend:<8} {r['eps']:>8.0f} evaluations/s scheduled")


def behaviour_of(run_dir: Path, rank: int, seed: int = 1) -> tuple[float, float]:
    """State switches per second and the share of cycles in contact of hall-of-fame entry `rank`, from a
    trace of one evaluation with the run's own configuration (what `dse test-eval --trace` writes)."""
    import csv
    import tempfile

    from dse_cli.evaluate import evaluate_genome, load_genome_file

    cfg = cfgmod.from_mapping(cfgmod.read_toml(run_dir / "config.toml"), "run").replace(num_bots=1, seed=seed)
    cfgmod.set_current(cfg)
    prep = prepare(cfg)
    genome = load_genome_file(run_dir / "hall_of_fame.json", prep.template, rank)
    with tempfile.TemporaryDirectory() as tmp:
        evaluate_genome(prep, genome, seed, trace_path=Path(tmp) / "t.csv")
        rows = list(csv.DictReader((Path(tmp) / "t.csv").open()))
    switches = sum(a["state"] != b["state"] for a, b in zip(rows, rows[1:]))
    return switches / cfg.time_eval, sum(int(r["contact"]) for r in rows) / len(rows)


def bench_gate(quick: bool, seeds: int, out: Path, extra: list[str], physics: str) -> None:
    """`dse evolve --num-worlds 2 --world arena_gate` (its fitness: gate) with the default budget for
    each seed; each run's best post-evaluated on 10 fresh seeds (the run's own post-evaluation), also in
    `physics` when given. A run passes when its best passes the gate at least once per evaluation on
    average (gate_passes_post >= 1)."""
    import csv
    import subprocess

    dse = str(Path(sys.executable).parent / "dse")
    n = 2 if quick else seeds
    print(f"# dse evolve --num-worlds 2 --world arena_gate {' '.join(extra)} for seeds 1..{n}; best of each on "
          f"10 fresh seeds{' and in ' + physics + ' physics' if physics else ''}; runs in {out}")
    print(f"{'seed':>4} {'uid':>6} {'in-run':>8} {'n':>3} {'fresh':>8} {'std':>7} {'passes':>6} "
          f"{'dyn':>8} {'dyn pass':>8} {'switch/s':>8} {'contact':>7} {'wall':>7}")
    passed, passed_dyn, fresh = 0, 0, []
    for seed in range(1, n + 1):
        run_dir = out / f"gate_seed{seed}"
        args = [dse, "evolve", "--quiet", "--no-report", "--num-worlds", "2", "--world", "arena_gate",
                "--seed", str(seed), *extra]
        if physics:
            args += ["--post-eval-physics", physics]
        t0 = time.perf_counter()
        if (run_dir / "post_eval.csv").exists():
            subprocess.run([dse, "post-eval", str(run_dir)] + (["--physics", physics] if physics else []),
                           check=True, capture_output=True)
        else:
            subprocess.run(args + ["--run-dir", str(run_dir)], check=True, capture_output=True)
        wall = time.perf_counter() - t0
        rows = list(csv.DictReader((run_dir / "post_eval.csv").open()))
        best = max(rows, key=lambda r: (float(r["fitness_post"]), -int(r["rank"])))
        passes = float(best.get("gate_passes_post", 0.0))
        passed += passes >= 1.0
        fresh.append(float(best["fitness_post"]))
        dyn, dyn_pass = best.get(f"fitness_post_{physics}", ""), best.get(f"gate_passes_post_{physics}", "")
        passed_dyn += bool(dyn_pass) and float(dyn_pass) >= 1.0
        switch_hz, contact = behaviour_of(run_dir, int(best["rank"]))
        print(f"{seed:>4} {best['uid']:>6} {float(best['fitness_run']):>8.2f} {best['num_evals_run']:>3} "
              f"{float(best['fitness_post']):>8.2f} {float(best['std_post']):>7.2f} {passes:>6.2f} "
              f"{(f'{float(dyn):.2f}' if dyn else '-'):>8} {(f'{float(dyn_pass):.2f}' if dyn_pass else '-'):>8} "
              f"{switch_hz:>8.1f} {contact:>7.0%} {wall:>6.0f}s", flush=True)
    print(f"passing the gate at least once per evaluation on average: {passed} of {n} runs"
          + (f" ({passed_dyn} of {n} in {physics} physics)" if physics else "")
          + f"; fresh-seed fitness of the bests: mean {statistics.fmean(fresh):.2f}, "
            f"median {statistics.median(fresh):.2f}")
    print(f"curves: dse plot-stats {out}/gate_seed* --aggregate -o {out}/gate.png")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", nargs="?", default="world", choices=["world", "evolve", "ray", "gate"])
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    ap.add_argument("--seeds", type=int, default=10, help="gate: runs (seeds 1..N)")
    ap.add_argument("--out", type=Path, default=Path("runs/bench_gate"), help="gate: where the runs go (a run "
                    "already there is only post-evaluated again)")
    ap.add_argument("--physics", default="dynamic", help="gate: also post-evaluate in this physics ('' for none)")
    args, extra = ap.parse_known_args()
    if args.what == "gate":
        bench_gate(args.quick, args.seeds, args.out, extra, args.physics)
        return
    if extra:
        ap.error(f"unrecognized arguments: {' '.join(extra)}")
    {"world": bench_world, "evolve": bench_evolve, "ray": bench_ray}[args.what](args.quick)


if __name__ == "__main__":
    main()
