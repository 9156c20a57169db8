#!/usr/bin/env python3
"""dse benchmarks: ratios and rates measured on this machine in one run.

    python tools/bench.py            # world: real-time factor for num_bots 1, 2, 4, 8, both layouts
    python tools/bench.py --quick    # fewer repeats
    python tools/bench.py imported   # only world's last part: imported SDF / map / mesh worlds vs arena_gate
    python tools/bench.py evolve     # a shortened default evolve run; projects the original's full run; its wall split
    python tools/bench.py ray        # the Ray backend against the local one, its start-up, the scheduler's limit
    python tools/bench.py physics    # kinematic vs dynamic: trajectory agreement and real-time factor of both
    python tools/bench.py gate       # the headline: 10 default runs in arena_gate, their bests on fresh seeds
    python tools/bench.py search     # how the EA searches arena_gate: gate-passing evaluations per run and setting
    python tools/bench.py study      # dse study, 2 conditions x 5 seeds, short budget; projects 2 x 20 at the default
    python tools/bench.py ros2       # scan -> cmd_vel latency over DDS on loopback (tools/bench_ros2.py)
    python tools/bench.py core       # the compiled core: CPU ms per evaluation, make evolve's wall split
    python tools/bench.py core --markdown docs/measurements.md   # also (re)writes that page's "core" section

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
from dse_cli.episodes.assembly import prepare  # noqa: E402
from dse_cli.episodes.episode import run_on_world  # noqa: E402
from dse_cli.genome import genome_to_dict, load_genome  # noqa: E402
from dse_cli.records import EvalRequest  # noqa: E402
from dse_cli.resources import template  # noqa: E402
from dse_cli.seeds import derive_seed  # noqa: E402
from dse_cli.sim.world import World  # noqa: E402


def world_rtf(world_name: str, num_bots: int, layout: str, lidar: str, time_eval: float, rounds: int,
              clock=time.perf_counter) -> float:
    """Median RTF over `rounds` runs of num_bots evaluations (one per slot) on one world; `clock`
    time.process_time gives it per CPU second (steadier on a shared machine)."""
    cfg = cfgmod.load(None, {"world": world_name, "num_bots": num_bots, "layout": layout, "lidar": lidar,
                             "time_eval": time_eval, "seed": 1}, cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    genome = genome_to_dict(load_genome(template("example_genome.json"), prep.template.spec))
    world = World(prep.world, num_bots, layout, cfg.time_cycle, lidar)
    rates = []
    try:
        for r in range(rounds):
            reqs = [EvalRequest(0, genome, derive_seed(1, r, i), i) for i in range(num_bots)]
            t0 = clock()
            results = run_on_world(world, prep.setup, reqs)
            wall = clock() - t0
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


def lab_layout(seed: int = 7) -> list[tuple[str, float, float, float, float, float]]:
    """A 12 m x 8 m lab: outer walls, two inner walls with doors, and ~300 small boxes and cylinders
    on a jittered grid, the middle kept clear for the spawn pose. (kind, x, y, yaw, a, b): a box's
    size a x b, a cylinder's radius a."""
    import numpy as np

    rng = np.random.default_rng(seed)
    items = [("box", 0.0, 4.05, 0.0, 12.2, 0.1), ("box", 0.0, -4.05, 0.0, 12.2, 0.1),
             ("box", 6.05, 0.0, 0.0, 0.1, 8.0), ("box", -6.05, 0.0, 0.0, 0.1, 8.0)]
    for x in (-2.0, 2.0):  # inner walls with a 1 m door in the middle
        items += [("box", x, 2.25, 0.0, 0.1, 3.5), ("box", x, -2.25, 0.0, 0.1, 3.5)]
    for gx in np.arange(-5.6, 5.7, 0.5):
        for gy in np.arange(-3.6, 3.7, 0.5):
            if abs(gx) < 1.2 and abs(gy) < 1.2 or min(abs(gx - 2.0), abs(gx + 2.0)) < 0.4 or rng.random() < 0.35:
                continue
            x, y = gx + rng.uniform(-0.1, 0.1), gy + rng.uniform(-0.1, 0.1)
            if rng.random() < 0.5:
                items.append(("box", x, y, rng.uniform(-1.5, 1.5), 0.2, 0.15))
            else:
                items.append(("cylinder", x, y, 0.0, 0.08, 0.0))
    return items


def imported_worlds(folder: Path) -> dict[str, str]:
    """The lab as a Gazebo SDF world of primitives, as a ROS map, and as that map extruded into one
    .stl mesh (the usual form of a lab's COLLADA world); returns name -> path."""
    import numpy as np
    import trimesh
    from PIL import Image

    from dse_cli.sim.rosmap import rectangles

    items = lab_layout()
    models = "".join(
        f'<model name="o{i}"><static>true</static><pose>{x} {y} 0.25 0 0 {yaw}</pose><link name="l">'
        f'<collision name="c"><geometry>' + (f"<box><size>{a} {b} 0.5</size></box>" if kind == "box" else
                                             f"<cylinder><radius>{a}</radius><length>0.5</length></cylinder>")
        + "</geometry></collision></link></model>" for i, (kind, x, y, yaw, a, b) in enumerate(items))
    robot = "<include><uri>model://turtlebot3_burger</uri><pose>0 0 0 0 0 0</pose></include>"
    (folder / "lab_primitives.world").write_text(f'<sdf version="1.6"><world name="lab">{models}{robot}</world></sdf>')
    res, w, h = 0.05, 260, 180  # 13 m x 9 m of cells, origin at (-6.5, -4.5)
    u, v = np.meshgrid((np.arange(w) + 0.5) * res - 6.5, (np.arange(h) + 0.5) * res - 4.5)
    occ = np.zeros((h, w), bool)
    for kind, x, y, yaw, a, b in items:
        lx = np.cos(yaw) * (u - x) + np.sin(yaw) * (v - y)
        ly = -np.sin(yaw) * (u - x) + np.cos(yaw) * (v - y)
        occ |= (np.abs(lx) <= a / 2) & (np.abs(ly) <= b / 2) if kind == "box" else lx ** 2 + ly ** 2 <= a * a
    Image.fromarray(np.where(occ, 0, 254).astype(np.uint8)[::-1].copy()).save(folder / "lab_map.pgm")
    (folder / "lab_map.yaml").write_text("image: lab_map.pgm\nresolution: 0.05\norigin: [-6.5, -4.5, 0.0]\n"
                                         "occupied_thresh: 0.65\nfree_thresh: 0.196\nnegate: 0\n")
    boxes = []
    for i0, j0, bw, bh in rectangles(occ):
        m = trimesh.creation.box(extents=[bw * res, bh * res, 0.5])
        m.apply_translation([-6.5 + (i0 + bw / 2) * res, -4.5 + (j0 + bh / 2) * res, 0.25])
        boxes.append(m)
    trimesh.util.concatenate(boxes).export(folder / "lab_mesh.stl")
    mesh = ('<model name="lab"><static>true</static><link name="l"><collision name="c"><geometry><mesh>'
            "<uri>lab_mesh.stl</uri></mesh></geometry></collision></link></model>")
    (folder / "lab_mesh.world").write_text(f'<sdf version="1.6"><world name="lab">{mesh}{robot}</world></sdf>')
    return {"lab_primitives": str(folder / "lab_primitives.world"), "lab_map": str(folder / "lab_map.yaml"),
            "lab_mesh": str(folder / "lab_mesh.world")}


def bench_imported(rounds: int) -> None:
    import tempfile

    from dse_cli.sim.worldspec import load_world

    print("# imported worlds (the same 12 m x 8 m lab) against arena_gate: one bot, isolated, analytic lidar;")
    print("# RTF per wall second and per CPU second of the world process (steadier when the machine is shared)")
    print(f"{'world':<15} {'what':<30} {'RTF wall':>8} {'of gate':>7} {'RTF CPU':>8} {'of gate':>7}")
    gate = (world_rtf("arena_gate", 1, "isolated", "analytic", 60.0, rounds),
            world_rtf("arena_gate", 1, "isolated", "analytic", 60.0, rounds, time.process_time))
    print(f"{'arena_gate':<15} {'6 boxes':<30} {gate[0]:>8.0f} {1:>7.2f} {gate[1]:>8.0f} {1:>7.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        for name, path in imported_worlds(Path(tmp)).items():
            spec = load_world(path)
            what = (f"{len(spec.static)} primitives" if not spec.meshes else
                    f"1 mesh of {sum(len(m.faces) for m in spec.meshes)} triangles")
            wall = world_rtf(path, 1, "isolated", "analytic", 60.0, rounds)
            cpu = world_rtf(path, 1, "isolated", "analytic", 60.0, rounds, time.process_time)
            print(f"{name:<15} {what:<30} {wall:>8.0f} {wall / gate[0]:>7.2f} {cpu:>8.0f} {cpu / gate[1]:>7.2f}")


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
    bench_imported(rounds)


FULL_EVALS = 30 + 100 * (15 + 3)  # the original's default run: 1,830 evaluations of 60 s


def peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def evolve_once(num_worlds: int, num_bots: int, generations: int, world: str, **flags: object) -> dict[str, float]:
    import resource
    import tempfile

    from dse_cli.backends.coordinator import Coordinator
    from dse_cli.run import evolve as run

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
    from bench_core import full_run, print_full_run  # beside this file

    print_full_run(full_run(gens, world="arena_gate"), f"the same run as dse evolve does it ({gens} generations, "
                   "arena_gate, 2 worlds x 4 bots")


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


def physics_rtf(physics: str, num_bots: int, time_eval: float, rounds: int) -> float:
    """Median RTF of one world evaluating the example genome in arena_gate, one evaluation per slot."""
    from dse_cli.sim.physics import build_world

    cfg = cfgmod.load(None, {"world": "arena_gate", "num_bots": num_bots, "time_eval": time_eval, "seed": 1,
                             "physics": physics}, cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    genome = genome_to_dict(load_genome(template("example_genome.json"), prep.template.spec))
    world = build_world(prep.world, cfg)
    rates = []
    try:
        for r in range(rounds):
            reqs = [EvalRequest(0, genome, derive_seed(1, r, i), i) for i in range(num_bots)]
            t0 = time.perf_counter()
            assert all(x.status == "DONE" for x in run_on_world(world, prep.setup, reqs))
            rates.append(num_bots * time_eval / (time.perf_counter() - t0))
    finally:
        world.close()
    return statistics.median(rates)


def dynamic_step_split(layout: str, num_bots: int = 4, cycles: int = 300) -> tuple[float, float, int]:
    """Wall seconds of `cycles` control cycles of `num_bots` dynamic robots driving arcs in arena_empty,
    and the part of it spent in stepSimulation (how many calls): one client per robot (isolated) or all
    robots in one client stepped once per physics step (shared; it also checks robot-robot contact)."""
    from dse_cli.sim.dynamic import DynamicWorld
    from dse_cli.sim.worldspec import load_world

    world = DynamicWorld(load_world("arena_empty").without_noise(), num_bots, layout, 0.01)
    stepping = [0.0, 0]
    for g in world.groups:
        def timed(step=g.client.stepSimulation) -> None:
            t = time.perf_counter()
            step()
            stepping[0] += time.perf_counter() - t
            stepping[1] += 1
        g.client.__dict__["stepSimulation"] = timed  # BulletClient looks methods up in __getattr__
    try:
        for i in range(num_bots):
            world.reset_slot(i, -1.5 + 1.0 * i, -1.0 + 2.0 * (i % 2), 0.3 * i)
        t0 = time.perf_counter()
        for k in range(cycles):
            for i in range(num_bots):
                world.drive(i, 0.1 if (k // 100) % 2 == 0 else -0.1, 0.3)
        return time.perf_counter() - t0, stepping[0], int(stepping[1])
    finally:
        world.close()


def bench_physics(quick: bool) -> None:
    import math

    from dse_cli.sim import fidelity

    spec = fidelity.free_space()
    seeds = range(1, 4 if quick else 11)
    print("# kinematic vs dynamic physics: the same open-loop commands in free space, 20 s (tests/test_physics.py)")
    print(f"{'commands':<10} {'n':>3} " + " ".join(f"{f'at {t} s':>17}" for t in (5, 10, 20))
          + "   (worst position error, worst heading error)")
    for kind in ("scripted", "chatter", "random"):
        worst = [(0.0, 0.0)] * 3
        for seed in (seeds if kind == "random" else [0]):
            err = fidelity.errors(*fidelity.both_models(spec, fidelity.commands(kind, 2000, seed), 500, seed))
            worst = [(max(a, e[0]), max(b, e[1])) for (a, b), e in zip(worst, (err[0], err[1], err[3]))]
        print(f"{kind:<10} {len(seeds) if kind == 'random' else 1:>3} "
              + " ".join(f"{d * 100:>7.1f} cm {math.degrees(h):>5.1f} deg" for d, h in worst))
    rounds = 2 if quick else 3
    print("# real-time factor of one world process, example genome in arena_gate, 360-ray lidar at 5 Hz")
    print(f"{'physics':<10} {'bots':>4} {'RTF':>8}")
    rtf = {}
    for physics, bots in (("kinematic", 1), ("dynamic", 1), ("dynamic", 4)):
        rtf[physics, bots] = physics_rtf(physics, bots, 20.0 if physics == "dynamic" else 60.0, rounds)
        print(f"{physics:<10} {bots:>4} {rtf[physics, bots]:>7.0f}x")
    dyn = max(rtf["dynamic", 1], rtf["dynamic", 4])
    full_min = FULL_EVALS * 60 / (2 * dyn) / 60
    print(f"dynamic / kinematic cost: {rtf['kinematic', 1] / rtf['dynamic', 1]:.1f}x; the original's full run "
          f"({FULL_EVALS} evaluations of 60 s) in dynamic physics on 2 worlds: ~{full_min:.0f} min")
    print("# the dynamic model's physics alone, 4 robots, 3 s: one client each vs one client stepped once for all")
    for layout in ("isolated", "shared"):
        wall, step, calls = dynamic_step_split(layout)
        print(f"{layout:<9} {4 * 3.0 / wall:6.1f} robot-s per wall s; stepSimulation {step / wall:4.0%} of it "
              f"({calls} calls, {1e6 * step / calls:.0f} us each), the rest {wall - step:.3f} s")


def behaviour_of(run_dir: Path, rank: int, seed: int = 1) -> tuple[float, float]:
    """State switches per second and the share of cycles in contact of hall-of-fame entry `rank`, from a
    trace of one evaluation with the run's own configuration (what `dse test-eval --trace` writes)."""
    import csv
    import tempfile

    from dse_cli.run.evaluate import evaluate_genome, load_genome_file

    cfg = cfgmod.from_mapping(cfgmod.read_toml(run_dir / "config.toml"), "run").replace(num_bots=1, seed=seed)
    prep = prepare(cfg)
    genome = load_genome_file(run_dir / "hall_of_fame.json", prep.template, rank)
    with tempfile.TemporaryDirectory() as tmp:
        evaluate_genome(prep, genome, seed, trace_path=Path(tmp) / "t.csv")
        rows = list(csv.DictReader((Path(tmp) / "t.csv").open()))
    switches = sum(a["state"] != b["state"] for a, b in zip(rows, rows[1:]))
    return switches / cfg.time_eval, sum(int(r["contact"]) for r in rows) / len(rows)


def _children_cpu() -> float:
    """CPU seconds (user + system) of the finished child processes: a run's, whatever the machine's load."""
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def bench_gate(quick: bool, seeds: int, out: Path, extra: list[str], physics: str, seed_start: int = 1) -> None:
    """`dse evolve --num-worlds 2 --world arena_gate` (its fitness: gate) with the default budget for
    each seed; each run's best post-evaluated on 10 fresh seeds (the run's own post-evaluation), also in
    `physics` when given. A run passes when its best passes the gate at least once per evaluation on
    average (gate_passes_post >= 1)."""
    import csv
    import subprocess

    dse = str(Path(sys.executable).parent / "dse")
    n = 2 if quick else seeds
    run_seeds = list(range(seed_start, seed_start + n))
    print(f"# dse evolve --num-worlds 2 --world arena_gate {' '.join(extra)} for seeds {seed_start}.."
          f"{seed_start + n - 1}; best of each on "
          f"10 fresh seeds{' and in ' + physics + ' physics' if physics else ''}; runs in {out}")
    print(f"{'seed':>4} {'uid':>6} {'in-run':>8} {'n':>3} {'fresh':>8} {'std':>7} {'passes':>6} "
          f"{'dyn':>8} {'dyn pass':>8} {'switch/s':>8} {'contact':>7} {'wall':>7} {'CPU':>7}")
    passed, passed_dyn, fresh, bests = 0, 0, [], []
    for seed in run_seeds:
        run_dir = out / f"gate_seed{seed}"
        args = [dse, "evolve", "--quiet", "--no-report", "--num-worlds", "2", "--world", "arena_gate",
                "--seed", str(seed), *extra]
        if physics:
            args += ["--post-eval-physics", physics]
        t0, c0 = time.perf_counter(), _children_cpu()
        if (run_dir / "post_eval.csv").exists():
            subprocess.run([dse, "post-eval", str(run_dir)] + (["--physics", physics] if physics else []),
                           check=True, capture_output=True)
        else:
            subprocess.run(args + ["--run-dir", str(run_dir)], check=True, capture_output=True)
        wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
        rows = list(csv.DictReader((run_dir / "post_eval.csv").open()))
        best = max(rows, key=lambda r: (float(r["fitness_post"]), -int(r["rank"])))
        passes = float(best.get("gate_passes_post", 0.0))
        passed += passes >= 1.0
        fresh.append(float(best["fitness_post"]))
        dyn, dyn_pass = best.get(f"fitness_post_{physics}", ""), best.get(f"gate_passes_post_{physics}", "")
        passed_dyn += bool(dyn_pass) and float(dyn_pass) >= 1.0
        switch_hz, contact = behaviour_of(run_dir, int(best["rank"]))
        bests.append((run_dir, int(best["rank"])))
        print(f"{seed:>4} {best['uid']:>6} {float(best['fitness_run']):>8.2f} {best['num_evals_run']:>3} "
              f"{float(best['fitness_post']):>8.2f} {float(best['std_post']):>7.2f} {passes:>6.2f} "
              f"{(f'{float(dyn):.2f}' if dyn else '-'):>8} {(f'{float(dyn_pass):.2f}' if dyn_pass else '-'):>8} "
              f"{switch_hz:>8.1f} {contact:>7.0%} {wall:>6.0f}s {cpu:>6.0f}s", flush=True)
    print(f"passing the gate at least once per evaluation on average: {passed} of {n} runs"
          + (f" ({passed_dyn} of {n} in {physics} physics)" if physics else "")
          + f"; fresh-seed fitness of the bests: mean {statistics.fmean(fresh):.2f}, "
            f"median {statistics.median(fresh):.2f}")
    print(f"curves: dse plot-stats {out}/gate_seed* --aggregate -o {out}/gate.png")
    import bench_gate  # beside this file

    repeats = 10 if quick else 100
    print(f"# robustness of each best: {repeats} evaluations on fresh seeds per condition; p10 = 10th percentile "
          f"of fitness / of gate passes; 'no pass': share of evaluations without one; written to {out}/robust.csv")
    print(bench_gate.HEADER)
    rows = []
    for seed, (run_dir, rank) in zip(run_seeds, bests):
        rows.append(bench_gate.robustness(run_dir, rank, repeats))
        print(bench_gate.row(seed, rows[-1]), flush=True)
    print(bench_gate.summary(rows))
    bench_gate.write_csv(out / "robust.csv", run_seeds, rows)


STUDY = """[study]
name = "bench"
seeds = {{ start = 1, count = {seeds} }}
post_eval = {{ repeats = {repeats}, physics = ["kinematic"] }}
[base]
world = "arena_gate"
num_worlds = 1
num_generations = {gens}
num_population = {pop}
time_eval = {time_eval}
[[conditions]]
name = "gate"
fitness = "gate"
[[conditions]]
name = "driver"
fitness = "driver"
"""


def bench_study(quick: bool, seeds: int, out: Path, parallel: int) -> None:
    """A 2-condition study with a short budget, through `dse study`: its wall time, the simulated
    seconds it evaluated per wall second, and the projected wall time of a 2 x 20 study at the
    default budget (1,830 evaluations of 60 s per run, and 10 x 10 post-evaluations of 60 s)."""
    import csv
    import subprocess

    gens, pop, time_eval, repeats = (2, 6, 5.0, 3) if quick else (5, 10, 10.0, 5)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "study.toml"
    path.write_text(STUDY.format(seeds=seeds, repeats=repeats, gens=gens, pop=pop, time_eval=time_eval))
    cmd = [sys.executable, "-m", "dse_cli.cli", "study", str(path), "--dir", str(out / "study"), "--parallel",
           str(parallel)]
    print(f"# {' '.join(cmd)}")
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    with (out / "study" / "results.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    evals = sum(int(r["num_evaluations"]) for r in rows)
    hof = min(10, pop)  # size_hall_of_fame (10) of the default config
    post = len(rows) * hof * repeats
    sim_s = (evals + post) * time_eval
    run_wall = [float(r["wall_s"]) for r in rows]
    per_run_overhead = max(0.0, wall * parallel / len(rows) - statistics.fmean(run_wall))
    default_sim = 40 * (FULL_EVALS + 10 * 10) * 60.0
    rate = sim_s / (sum(run_wall) / parallel)  # simulated s per wall s, with `parallel` runs at once
    projected = default_sim / rate + 40 * per_run_overhead / parallel
    print(f"2 x {seeds} study, {gens} generations, population {pop}, time_eval {time_eval:g} s, "
          f"{repeats} fresh seeds: {len(rows)} runs, {evals} evaluations + {post} post-evaluations "
          f"({sim_s:.0f} simulated s)")
    print(f"wall time {wall:.1f} s ({parallel} runs at once); inside the runs {statistics.fmean(run_wall):.1f} s "
          f"per run, so {rate:.0f} simulated s per wall s; {per_run_overhead:.1f} s per run outside them "
          "(process start, analysis)")
    print(f"projected 2 x 20 study at the default budget ({40 * (FULL_EVALS + 100)} evaluations of 60 s): "
          f"{projected / 3600:.1f} h with --parallel {parallel} and num_worlds 1 on this machine")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", nargs="?", default="world",
                    choices=["world", "imported", "evolve", "ray", "physics", "gate", "study", "ros2", "core",
                             "search"])
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    ap.add_argument("--seeds", type=int, default=10, help="gate, search: runs (seeds START..START+N-1)")
    ap.add_argument("--seed-start", type=int, default=1, help="gate: the first seed (held-out seeds: one never "
                    "used before)")
    ap.add_argument("--out", type=Path, default=Path("runs/bench_gate"), help="gate: where the runs go (a run "
                    "already there is only post-evaluated again)")
    ap.add_argument("--physics", default="dynamic", help="gate: also post-evaluate in this physics ('' for none)")
    ap.add_argument("--parallel", type=int, default=2, help="study: runs at once")
    ap.add_argument("--markdown", type=Path, help="also write what this prints as the section of this "
                    "benchmark in that Markdown page (docs/measurements.md), with the command, date and machine")
    args, extra = ap.parse_known_args()
    if args.markdown is None:
        run(ap, args, extra)
        return
    from bench_page import Tee, write_section  # beside this file

    tee, started = Tee(sys.stdout), time.time()
    sys.stdout = tee
    try:
        run(ap, args, extra)
    finally:
        sys.stdout = tee.out
    write_section(args.markdown, args.what, sys.argv[1:], tee.text(), started)
    print(f"wrote the {args.what!r} section of {args.markdown}")


def run(ap: argparse.ArgumentParser, args: argparse.Namespace, extra: list[str]) -> None:
    if args.what == "study":
        bench_study(args.quick, 5 if args.seeds == 10 else args.seeds, Path("runs/bench_study")
                    if args.out == Path("runs/bench_gate") else args.out, args.parallel)
        return
    if args.what == "gate":
        bench_gate(args.quick, args.seeds, args.out, extra, args.physics, args.seed_start)
        return
    if args.what == "search":
        from bench_search import bench_search

        bench_search(2 if args.quick else args.seeds, extra)
        return
    if extra:
        ap.error(f"unrecognized arguments: {' '.join(extra)}")
    if args.what == "ros2":
        from bench_ros2 import bench_ros2  # beside this file (the ros2 extra)

        bench_ros2(args.quick)
        return
    if args.what == "core":
        from bench_core import bench_core

        bench_core(args.quick)
        return
    if args.what == "imported":  # only the imported worlds' part of `world`
        bench_imported(3 if args.quick else 5)
        return
    {"world": bench_world, "evolve": bench_evolve, "ray": bench_ray, "physics": bench_physics}[args.what](args.quick)


if __name__ == "__main__":
    main()
