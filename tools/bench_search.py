"""`python tools/bench.py search`: how well the EA searches arena_gate (issue 10), per EA setting.

For each setting and seed it runs the EA exactly as `dse evolve --world arena_gate --seed S` does
(the same Evolution, the same evaluations and seeds: the stats and hall of fame are the run's), in
this process on one 4-bot world, and prints what the run's own evaluations saw:

- passers: evaluations (of any individual, in the run) in which the robot passed the gate;
- first: the generation of the first one;
- best passer: the highest fitness of one of those evaluations;
- best: the run's best (hall of fame rank 1: mean, samples).

The settings: the original's EA (fitness survival, the original's four altering mutations), each
of the two search changes of dse 0.4 alone and together, and the default (niches and start states).
Extra `--key value` flags after the command set config keys for every setting (e.g.
`--num-generations 300`).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from dse_cli import config as cfgmod
from dse_cli.episodes.episode import run_on_world
from dse_cli.evolution.ea import Evolution
from dse_cli.records import EvalRequest, EvalResult
from dse_cli.run.evaluate import prepare
from dse_cli.sim.world import World

SETTINGS: dict[str, dict[str, Any]] = {
    "original": {"mode_survival": "fitness", "enable_start_mutation": False},
    "novelty": {"mode_survival": "novelty", "enable_start_mutation": False},
    "start-states": {"mode_survival": "fitness"},
    "both": {"mode_survival": "novelty", "enable_start_mutation": True},
    "niches (default)": {},
}


class _Watcher:
    """An in-process evaluator that counts the evaluations passing the gate."""

    counters = {"retries": 0, "restarts": 0, "timeouts": 0}

    def __init__(self, world: World, setup: Any) -> None:
        self.world, self.setup = world, setup
        self.passers, self.generation, self.first, self.best = 0, 0, -1, float("-inf")

    def evaluate(self, requests: list[EvalRequest]) -> list[EvalResult]:
        results = run_on_world(self.world, self.setup, requests)
        passing = [r.fitness for r in results if r.components.get("gate_passes", 0.0) >= 1.0]
        if passing and self.first < 0:
            self.first = self.generation
        self.passers += len(passing)
        self.best = max([self.best, *passing])
        self.generation += 1
        return results


def _flags(extra: list[str]) -> dict[str, Any]:
    """`--num-generations 300 --mode-survival fitness` → {"num_generations": 300, "mode_survival": "fitness"}:
    a value is read as a TOML scalar (numbers, true/false), else kept as text."""
    import tomllib

    if len(extra) % 2 or not all(f.startswith("--") for f in extra[::2]):
        raise SystemExit(f"search: expected --key value pairs after the command, got: {' '.join(extra)}")
    out: dict[str, Any] = {}
    for flag, value in zip(extra[::2], extra[1::2]):
        try:
            parsed: Any = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            parsed = value
        out[flag.removeprefix("--").replace("-", "_")] = parsed
    return out


def bench_search(seeds: int, extra: list[str]) -> None:
    over = _flags(extra)
    print(f"# the EA on arena_gate (its fitness: gate), seeds 1..{seeds}, in-process, 1 world x 4 bots"
          f"{', ' + json.dumps(over) if over else ''}")
    print(f"{'setting':<15} {'seed':>4} {'passers':>7} {'first':>5} {'best passer':>11} {'best':>7} {'n':>3} "
          f"{'wall':>6}")
    for name, setting in SETTINGS.items():
        found = 0
        for seed in range(1, seeds + 1):
            cfg = cfgmod.load(None, {"seed": seed, "world": "arena_gate", "num_bots": 4, **setting, **over},
                              cwd=Path("/nonexistent"))
            prep = prepare(cfg)
            world = World(prep.world, 4, "isolated", prep.cfg.time_cycle, prep.cfg.lidar)
            try:
                watch, t0 = _Watcher(world, prep.setup), time.perf_counter()
                evo = Evolution(prep.cfg, prep.template, fitness=(prep.setup.make_fitness, prep.fitness_source))
                while not evo.done:
                    evo.step(watch)
            finally:
                world.close()
            best = evo.hall_of_fame[0]
            found += watch.passers > 0
            first = str(watch.first) if watch.first >= 0 else "-"
            best_pass = f"{watch.best:.2f}" if watch.passers else "-"
            print(f"{name:<15} {seed:>4} {watch.passers:>7} {first:>5} {best_pass:>11} {best.fitness:>7.2f} "
                  f"{len(best.samples):>3} {time.perf_counter() - t0:>5.0f}s", flush=True)
        print(f"{name}: runs in which some evaluation passed the gate: {found} of {seeds}")
