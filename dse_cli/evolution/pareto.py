"""Pareto dominance and hypervolume, and the objectives of a multi-objective run.

Points are sequences of objective values in their own units; ``directions`` says per objective
whether it is maximised ("max") or minimised ("min"). ``hypervolume`` is moocore's (exact, and fast
in any dimension); ``hypervolume_exact`` is a plain pure-Python version of the same (the HSO slicing
recursion: slice along the last objective, recurse on the rest), kept as the tests' oracle.

The default hypervolume reference point (``default_reference``) is one unit worse than the worst
value an evaluation can give in each objective, so every feasible point strictly dominates it and
adds to the hypervolume: -1 for a maximised objective (they are counts and distances, >= 0:
distance, gate_passes), time_eval + 1 s for collision_time. A minimised objective of a plug-in has
no known worst value: give hv_reference.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass
from typing import Sequence

from ..config import Config, objective_names
from ..errors import ConfigError, PluginError, closest

DIRECTIONS = ("max", "min")


def _signs(directions: Sequence[str], d: int) -> list[float]:
    if len(directions) != d:
        raise ValueError(f"{len(directions)} direction(s) for {d} objective(s)")
    bad = [x for x in directions if x not in DIRECTIONS]
    if bad:
        raise ValueError(f"direction '{bad[0]}' is not max or min")
    return [1.0 if x == "max" else -1.0 for x in directions]


def dominates(a: Sequence[float], b: Sequence[float], directions: Sequence[str]) -> bool:
    """a is at least as good as b in every objective and better in one."""
    signs = _signs(directions, len(a))
    better = False
    for s, x, y in zip(signs, a, b):
        if s * x < s * y:
            return False
        better = better or s * x > s * y
    return better


def non_dominated(points: Sequence[Sequence[float]], directions: Sequence[str]) -> list[int]:
    """Indices (in input order) of the points no other point dominates; equal points are all kept."""
    return [i for i, p in enumerate(points)
            if not any(dominates(q, p, directions) for j, q in enumerate(points) if j != i)]


def hypervolume(points: Sequence[Sequence[float]], reference: Sequence[float],
                directions: Sequence[str] | None = None) -> float:
    """The volume dominated by the points and bounded by the reference point (all objectives maximised
    unless `directions` says otherwise), by moocore. Points not strictly better than the reference in
    every objective add nothing."""
    d = len(reference)
    signs = _signs(directions if directions is not None else ["max"] * d, d)
    _check_lengths(points, d)
    kept = [p for p in points if all(s * (x - r) > 0 for s, x, r in zip(signs, p, reference))]
    if not kept:
        return 0.0
    import moocore

    return float(moocore.hypervolume([list(map(float, p)) for p in kept], ref=[float(r) for r in reference],
                                     maximise=[s > 0 for s in signs]))


def _check_lengths(points: Sequence[Sequence[float]], d: int) -> None:
    for p in points:
        if len(p) != d:
            raise ValueError(f"point {list(p)} has {len(p)} values; the reference has {d}")


def hypervolume_exact(points: Sequence[Sequence[float]], reference: Sequence[float],
                      directions: Sequence[str] | None = None) -> float:
    """hypervolume in pure Python (the HSO recursion): the tests' oracle for moocore's."""
    if not points:
        return 0.0
    d = len(reference)
    signs = _signs(directions if directions is not None else ["max"] * d, d)
    _check_lengths(points, d)
    shifted = []
    for p in points:
        q = tuple(s * (x - r) for s, x, r in zip(signs, p, reference))
        if all(v > 0 for v in q):
            shifted.append(q)
    return _hso(shifted)


def _hso(points: list[tuple[float, ...]]) -> float:
    """Hypervolume of points (all coordinates > 0, maximised) against the origin."""
    if not points:
        return 0.0
    if len(points[0]) == 1:
        return max(p[0] for p in points)
    points = sorted(points, key=lambda p: p[-1], reverse=True)
    volume = 0.0
    for i, p in enumerate(points):
        below = points[i + 1][-1] if i + 1 < len(points) else 0.0
        if p[-1] > below:  # the slab below[-1] .. p[-1] is covered by the first i+1 points
            volume += (p[-1] - below) * _hso([q[:-1] for q in points[:i + 1]])
    return volume


@dataclass(frozen=True)
class Objectives:
    """The objectives of a multi-objective run: names, directions and hypervolume reference point."""

    names: tuple[str, ...]
    directions: tuple[str, ...]
    reference: tuple[float, ...]

    @property
    def signs(self) -> tuple[float, ...]:
        return tuple(1.0 if d == "max" else -1.0 for d in self.directions)


def default_reference(name: str, direction: str, cfg: Config) -> float:
    """One unit worse than the worst feasible value (see the module's rule): -1 for a max objective,
    time_eval + 1 for collision_time; another min objective needs hv_reference."""
    if direction == "max":
        return -1.0
    if name == "collision_time":
        return cfg.time_eval + 1.0
    raise ValueError(f"no default hypervolume reference for the min objective '{name}' (its worst value is "
                     "not known)")


def resolve_objectives(cfg: Config, declared: dict[str, str], source: str) -> Objectives | None:
    """cfg.objectives checked against the fitness's OBJECTIVES; None for a single-objective run."""
    names = objective_names(cfg)
    if not names:
        return None
    for name, direction in declared.items():
        if direction not in DIRECTIONS:
            raise PluginError(f"fitness {source}: OBJECTIVES['{name}'] is '{direction}', not max or min")
    for name in names:
        if name not in declared:
            known = ", ".join(declared) if declared else "none (it declares no OBJECTIVES)"
            raise ConfigError(f"objectives: '{name}' is not an objective of fitness {source}"
                              f"{closest(name, list(declared))}; known: {known}")
    directions = tuple(declared[n] for n in names)
    if cfg.hv_reference.strip():
        reference = tuple(float(x) for x in cfg.hv_reference.split(","))
    else:
        try:
            reference = tuple(default_reference(n, d, cfg) for n, d in zip(names, directions))
        except ValueError as exc:
            raise ConfigError(f"hv_reference: {exc}; set hv_reference to {len(names)} comma-separated "
                              f"numbers, one per objective ({', '.join(names)})") from None
    return Objectives(tuple(names), directions, reference)


def front_order_key(values: Sequence[float], signs: Sequence[float], uid: int) -> tuple[float | int, ...]:
    """Order of a front: best in the first objective first, then in the next ones, then the older (smaller uid)."""
    return (*(-s * v for s, v in zip(signs, values)), uid)


def front_indices(points: Sequence[Sequence[float]], directions: Sequence[str]) -> list[int]:
    """non_dominated, keeping only the first of equal points."""
    seen: set[tuple[float, ...]] = set()
    keep = []
    for k in non_dominated(points, directions):
        if tuple(points[k]) not in seen:
            seen.add(tuple(points[k]))
            keep.append(k)
    return keep


def objective_columns(means: Sequence[Sequence[float]], obj: Objectives) -> dict[str, float]:
    """stats.csv's extra columns: NAME_min, NAME_max, NAME_mean per objective, then hypervolume."""
    nan = math.nan
    extra: dict[str, float] = {}
    for k, name in enumerate(obj.names):
        col = [m[k] for m in means]
        extra.update({f"{name}_min": min(col) if col else nan, f"{name}_max": max(col) if col else nan,
                      f"{name}_mean": statistics.fmean(col) if col else nan})
    extra["hypervolume"] = hypervolume(means, obj.reference, obj.directions)
    return extra


def is_finite(values: Sequence[float]) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)
