"""The compiled control cycle (dse_cli/episodes/cycle.py, dse_cli/sim/kinematic.py) against the Python it
replaced: the guard language, CPython's hypot, the built-in fitnesses' Python classes (a plug-in
that subclasses them runs the Python path), the noise stream in any chunks, and the configuration
each evaluation is given."""

from __future__ import annotations

import math
import random
from pathlib import Path

import numpy as np
import pytest

from dse_cli import config as cfgmod
from dse_cli.episodes import cycle
from dse_cli.episodes.controller import INDEX
from dse_cli.episodes.episode import Batch, run_on_world
from dse_cli.genome import genome_to_dict, load_genome
from dse_cli.genome.expr import compile_guard, guard_program, parse
from dse_cli.genome.operators import create, mutate
from dse_cli.records import EvalRequest
from dse_cli.resources import template
from dse_cli.run.evaluate import derive_seed, prepare
from dse_cli.sim import kinematic
from dse_cli.sim.world import World

GUARDS = ["front < 0.5", "not (left >= 1.2)", "front < 0.5 and time_state > 2.0",
          "(back <= 0.3 or right > 1.0) and not min < 0.2", "not (front < 1 or left < 1) or time_state >= 0.5"]


@pytest.mark.parametrize("text", GUARDS)
def test_guard_programs_agree_with_the_guard_language(text):
    expr = parse(text, INDEX, long_bool=True)
    prog = np.array(guard_program(expr, INDEX), dtype=float)
    closure = compile_guard(expr, INDEX)
    rng = np.random.default_rng(7)
    stack = np.zeros(len(prog) + 1, dtype=np.int64)
    outcomes = set()
    for _ in range(300):
        x = np.round(rng.uniform(0.0, 3.0, 6), 1)  # on the thresholds too
        got = cycle.guard(prog[None], 0, 0, len(prog), x[None], stack)
        assert got == closure(x.tolist()), (text, x)
        outcomes.add(got)
    assert outcomes == {True, False}


def test_hypot_is_cpythons_bit_for_bit():
    rng = np.random.default_rng(3)
    a = rng.normal(size=20000) * rng.choice([1e-4, 1e-2, 1.0, 10.0], 20000)
    b = rng.normal(size=20000) * rng.choice([1e-4, 1e-2, 1.0, 10.0], 20000)
    assert all(kinematic.hypot(x, y) == math.hypot(x, y) for x, y in zip(a.tolist(), b.tolist()))
    assert kinematic.hypot(0.0, 0.0) == 0.0 and kinematic.hypot(-3.0, 4.0) == 5.0


def ea_genomes(spec, n: int) -> list[dict]:
    rng = random.Random(5)
    return [genome_to_dict(mutate(create(spec, rng, 4), spec, rng)) for _ in range(n)]


def results(tmp_path: Path, world: str, plugin: bool, n: int = 4, **flags):
    if plugin:  # the same fitness as a plug-in: every cycle through Python and the ROS-shaped messages
        base = "Gate" if world == "arena_gate" else "Driver"
        (tmp_path / "same.py").write_text(f"from dse_cli.fitness import {base}\n\nclass Same({base}):\n    pass\n")
        flags |= {"file_fitness": str(tmp_path / "same.py"), "fitness": "Same"}
    cfg = cfgmod.load(None, {"world": world, "num_bots": 2, "seed": 1, "time_eval": 20.0, **flags},
                      cwd=Path("/nonexistent"))
    prep = prepare(cfg)
    gs = ea_genomes(prep.template.spec, n - 1) + [genome_to_dict(load_genome(template("example_genome.json"),
                                                                              prep.template.spec))]
    w = World(prep.world, 2, "isolated", cfg.time_cycle, "analytic")
    try:
        return run_on_world(w, prep.setup, [EvalRequest(i, g, derive_seed(1, i, 0), 0) for i, g in enumerate(gs)])
    finally:
        w.close()


@pytest.mark.sim
@pytest.mark.parametrize("world,distance", [
    ("arena_empty", {}), ("arena_gate", {}),
    ("arena_gate", {"time_move_max": 16.0}),  # the longest window: 32 samples, the ring of 33 wraps
    ("arena_gate", {"dist_min_move": 0.0}),  # every sample counts
    ("arena_gate", {"time_distance_sample": 0.0, "dist_min_move": 0.0}),  # the original's every-cycle path
    ("arena_gate", {"time_distance_sample": 0.01, "time_move_max": 0.3, "dist_min_move": 0.05}),
])
def test_compiled_fitness_equals_its_python_class(tmp_path, world, distance):
    fast, slow = results(tmp_path, world, False, **distance), results(tmp_path, world, True, **distance)
    assert [r.status for r in fast] == ["DONE"] * 4
    assert [(r.fitness, r.components) for r in fast] == [(r.fitness, r.components) for r in slow]
    assert len({r.fitness for r in fast}) > 1


@pytest.mark.sim
def test_noise_drawn_in_chunks_is_the_same_stream(tmp_path, monkeypatch):
    whole = results(tmp_path, "arena_empty", False, n=2)
    monkeypatch.setattr(Batch, "NOISE_ROWS", 7)
    chunked = results(tmp_path, "arena_empty", False, n=2)
    assert [r.fitness for r in whole] == [r.fitness for r in chunked]


@pytest.mark.sim
def test_the_builtin_fitness_uses_the_configuration_it_was_given():
    prep = prepare(cfgmod.load(None, {"seed": 1, "dist_collision": 0.35, "time_eval": 1.0}, cwd=Path("/nonexistent")))
    world = World(prep.world, 1)
    try:
        from dse_cli.episodes.episode import Runner

        runner = Runner(world, prep.setup)
        runner.start(0, EvalRequest(0, genome_to_dict(load_genome(template("example_genome.json"),
                                                                  prep.template.spec)), 1, 0))
        ep = runner.active[0]
        assert ep.ff.params["dist_collision"] == 0.35
        assert runner.batch.ef[0, cycle.DIST_COLLISION] == 0.35
    finally:
        world.close()


@pytest.mark.sim
def test_precompile_compiles_what_a_world_process_runs():
    """make setup's step (python -m dse_cli.backends.worldproc) in a fresh process: afterwards the control
    cycle, the Python drive and the contact have their compiled (or cached) machine code."""
    import subprocess
    import sys

    code = ("from dse_cli.backends import corecache\nfrom dse_cli.episodes import cycle\n"
            "from dse_cli.sim import contact, kinematic\n"
            "corecache.precompile()\n"
            "print(*(len(f.signatures) for f in (cycle.advance, kinematic.drive_run, contact.clearance)))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert all(int(n) >= 1 for n in out.stdout.split()), out.stdout


@pytest.mark.sim
@pytest.mark.xdist_group("cold-compile")
def test_the_compiled_core_agrees_with_its_python_with_bounds_checks_on(tmp_path, cold_compile):
    """The agreement tests above again, in a process whose Numba checks every index (NUMBA_BOUNDSCHECK=1,
    compiled afresh into a cache of its own: conftest's cold_compile, whose world process compiled it with
    the checks on): a column or width typed wrong raises IndexError there instead of writing past a row unseen."""
    import os
    import subprocess
    import sys

    from dse_cli.backends import corecache

    env = {k: v for k, v in os.environ.items() if k != corecache.NOTE_ENV}
    env |= {"NUMBA_BOUNDSCHECK": "1", corecache.ENV: str(cold_compile.cache)}
    probe = ("import numba, numpy as np\n@numba.njit\ndef past(a):\n    return a[3]\n"
             "try:\n    past(np.zeros(2))\nexcept IndexError:\n    print('checked')\n")
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=300)
    assert out.stdout.strip() == "checked", out.stderr  # the bounds checks are on in such a process
    res = subprocess.run([sys.executable, "-m", "pytest", "-o", "addopts=--strict-markers", "-q", "-p",
                          "no:cacheprovider", __file__, "-k",
                          "guard_programs or hypot or arena_gate-distance2 or arena_gate-distance4"],
                         env=env, capture_output=True, text=True, timeout=1500, cwd=tmp_path)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]
    # 5 guards, hypot, and the compiled fitness where its sample ring wraps and where it samples every cycle
    # (the whole core is compiled with bounds checks for these; more settings add only their run time)
    assert "8 passed" in res.stdout, res.stdout[-500:]
