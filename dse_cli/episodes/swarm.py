"""Homogeneous swarm evaluation: one genome drives every bot of a shared arena at once, and the
swarm's fitness is an aggregate (mean, min or sum) of the bots' values."""

from __future__ import annotations

import math
import statistics
from typing import Sequence

from ..errors import ConfigError
from ..records import DONE, EvalRequest, EvalResult
from ..sim import robot

AGGREGATES = ("mean", "min", "sum")


def aggregate(values: Sequence[float], mode: str) -> float:
    """The swarm's value from the bots' values; NaN when any bot's is NaN."""
    if mode not in AGGREGATES:
        raise ConfigError(f"swarm_aggregate: '{mode}' is not one of {', '.join(AGGREGATES)}")
    if not values or any(math.isnan(v) for v in values):
        return math.nan
    if mode == "mean":
        return statistics.fmean(values)
    return min(values) if mode == "min" else math.fsum(values)


def parse_spawn(text: str, source: str = "spawn") -> tuple[tuple[float, float, float], ...]:
    """`x,y,yaw; x,y,yaw; …` (m, m, rad) as spawn poses."""
    poses = []
    for i, part in enumerate(p for p in text.split(";") if p.strip()):
        try:
            x, y, yaw = (float(v) for v in part.split(","))
        except ValueError:
            raise ConfigError(f"{source}: pose {i + 1} '{part.strip()}': expected x,y,yaw (m, m, rad), poses "
                              "separated by ';'") from None
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            raise ConfigError(f"{source}: pose {i + 1}: expected finite numbers")
        poses.append((x, y, yaw))
    if not poses:
        raise ConfigError(f"{source}: expected at least one pose x,y,yaw")
    return tuple(poses)


def check_overlap(poses: Sequence[tuple[float, float, float]], n: int, source: str) -> None:
    """The first n poses must keep the robots' bodies apart (their bounding circles may not meet)."""
    for i in range(n):
        for j in range(i):
            d = math.dist(poses[i][:2], poses[j][:2])
            if d < 2 * robot.BOUND_RADIUS_M:
                raise ConfigError(f"{source}: spawn poses {j + 1} and {i + 1} are {d:.3f} m apart; robots need "
                                  f"{2 * robot.BOUND_RADIUS_M:.3f} m so that they do not overlap")


def bot_seed(seed: int, bot: int) -> int:
    """The seed of one bot of a swarm evaluation with `seed`."""
    import numpy as np

    return int(np.random.SeedSequence([seed, bot]).generate_state(1, np.uint64)[0] >> 1)


def combine(request: EvalRequest, results: Sequence[EvalResult], mode: str) -> EvalResult:
    """One result of a swarm evaluation from its bots': the first failed bot's status (FAIL, TIMEOUT
    or CRASH) and reason if any bot failed, else every value aggregated over the bots, and each bot's
    own fitness as fitness_bot<i>."""
    failed = [r for r in results if r.status != DONE]
    wall, sim = max(r.wall_s for r in results), max(r.time_sim_s for r in results)
    if failed:
        return EvalResult(request.uid, request.index, failed[0].status, math.nan, time_sim_s=sim, wall_s=wall,
                          message=failed[0].message, traceback=failed[0].traceback)
    comps = {k: aggregate([r.components[k] for r in results], mode) for k in results[0].components}
    comps |= {f"fitness_bot{i}": r.fitness for i, r in enumerate(results)}
    objectives = {k: aggregate([r.objectives[k] for r in results], mode) for k in results[0].objectives}
    return EvalResult(request.uid, request.index, DONE, aggregate([r.fitness for r in results], mode), comps,
                      sim, wall, objectives=objectives, end_xy_m=tuple(v for r in results for v in r.end_xy_m))
