"""Does the robot do the task? What the report, the study and the end-of-run summary show of a
post-evaluated individual: per world its task columns (gate passes per evaluation in a gate world,
distance and collision time everywhere), the one explanation of collision time, and the
representative fresh seed to draw (the post-evaluation whose fitness is the median).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

# (component, column heading): the task columns of a world, in this order; gate_passes only where
# the world has a gate
TASK = (("gate_passes", "gate passes / evaluation"), ("distance", "distance (m)"),
        ("t_collision", "t_collision (s)"))


def collision_note(dist_collision: float) -> str:
    """The one line that says what collision time counts."""
    return (f"t_collision: seconds in contact or with a lidar return ≤ {dist_collision:g} m (dist_collision); "
            "the behaviour plot shows the two apart")


def task_columns(gate: bool) -> list[tuple[str, str]]:
    return [(k, h) for k, h in TASK if gate or k != "gate_passes"]


def task_cells(components: dict[str, Any], gate: bool) -> list[str]:
    """The task columns' values (means over fresh seeds) of one post-evaluation's component means."""
    out = []
    for k, _ in task_columns(gate):
        v = components.get(k)
        out.append(f"{v:.2f}" if isinstance(v, (int, float)) else "")
    return out


def task_text(components: dict[str, Any], gate: bool) -> str:
    """'9.0 gate passes / evaluation · distance 12.30 m · t_collision 1.50 s' (fresh-seed means)."""
    parts = []
    for k, _ in task_columns(gate):
        v = components.get(k)
        if isinstance(v, (int, float)):
            parts.append(f"{v:.1f} gate passes / evaluation" if k == "gate_passes"
                         else f"distance {v:.2f} m" if k == "distance" else f"t_collision {v:.2f} s")
    return " · ".join(parts)


def median_seed(run_dir: Path, run_seed: int, entry: dict[str, Any],
                physics: str) -> tuple[int, int, float, int] | None:
    """(seed, k, fitness, n) of the entry's representative post-evaluation in `physics`: of its n DONE
    fresh-seed evaluations, the one with the median fitness (for even n the lower of the middle two,
    so that it is one that ran). None when it was not post-evaluated (post_eval.json)."""
    from ..errors import DseError
    from ..run.posteval import Store, fresh_seeds

    pe = entry.get("post_eval") if isinstance(entry.get("post_eval"), dict) else None
    if not pe or physics not in pe or not isinstance(pe.get("seed"), int):
        return None
    try:
        results = Store(run_dir).results(physics, pe["seed"], entry["uid"])
    except DseError:
        return None
    done = sorted((r[0], k) for k, r in enumerate(results) if r[0] is not None)
    if not done:
        return None
    fitness, k = done[(len(done) - 1) // 2]
    seeds = fresh_seeds(run_seed, pe["seed"], entry["uid"], entry["num_evals"], len(results))
    return seeds[k], k, float(fitness), len(done)
