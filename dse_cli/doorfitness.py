"""The built-in fitness ``door``: gate, plus credit for getting to the gate.

arena_door's gate has a sliding door (closed 5 s, sliding 6 s, open 5 s, sliding 6 s). With ``gate``
(distance − t_collision + gate_bonus) nothing on the way to the door earns anything until a robot is
through it, and a robot that is at the door while it is closed must wait there (``forward``'s
obstacle stop holds it 0.25 m short of the door), earning no distance, while a shuttle anywhere else
earns ~7 at once: at the default budget no seed of five evolved a passer (issue 29). ``door`` adds
the approach the task needs, as a shaping term (incremental shaping of a deceptive task, Nolfi &
Floreano, *Evolutionary Robotics*, MIT Press 2000, ch. 6; as progress towards a goal, the
"potential" of Ng, Harada & Russell, ICML 1999):

    f = distance − t_collision + gate_bonus + val_door_approach · (1 − d_min / d_start)

d is the distance from the robot's axle centre to the gate segment (the doorway), d_start its value
at the start pose and d_min the least of it sampled every ``time_door_sample`` (0.25 s) so far; a
robot that crosses the doorway has d_min = 0 and the whole credit. Both are ``[fitness_params]``
(``val_door_approach`` 8: waiting at the closed door, d_min ≈ 0.35 m from spawn 0's 1.22 m, earns
~5.7, so a robot that drives there and waits scores about what a shuttle does, and going through is
~8 more). The compiled cycle runs gate; the approach samples run in Python (episode.py's post), as
coverage's do. Without a gate in the world the credit is 0 and ``door`` is ``gate``.
"""

from __future__ import annotations

import math
from typing import Any

from .config import Config


def segment_distance(x: float, y: float, a: tuple[float, float], b: tuple[float, float]) -> float:
    """Distance from (x, y) to the segment a–b (m)."""
    (ax, ay), (bx, by) = a, b
    dx, dy = bx - ax, by - ay
    length2 = dx * dx + dy * dy
    u = 0.0 if length2 == 0 else max(0.0, min(1.0, ((x - ax) * dx + (y - ay) * dy) / length2))
    return math.hypot(x - (ax + u * dx), y - (ay + u * dy))


class Approach:
    """The approach part of fitness.Door (class Door(Approach, Gate) there, so that this module does
    not import fitness.py): the samples and the credit. Everything else is Gate's."""

    cfg: Config
    params: dict[str, Any]
    fitness: float
    distance: float
    t_collision: float
    gate_bonus: float
    time_s: float
    pose: tuple[float, float, float]
    world: Any

    def __init__(self, name: str = "door", cfg: Config | None = None) -> None:
        self.d_start = self.d_min = math.inf
        super().__init__(name, cfg)  # type: ignore[call-arg]  # Gate's (the next class of Door)
        declare = self.declare_parameter  # type: ignore[attr-defined]
        val, every = declare("val_door_approach", 8.0).value, declare("time_door_sample", 0.25).value
        from .errors import ConfigError

        if not val >= 0:
            raise ConfigError(f"fitness_params.val_door_approach: expected a credit >= 0, got {val}")
        steps = every / self.cfg.time_cycle
        if round(steps) < 1 or abs(steps - round(steps)) > 1e-6:
            raise ConfigError(f"fitness_params.time_door_sample: {every} s is not a whole multiple of the "
                              f"control cycle time_cycle {self.cfg.time_cycle} s")
        self.params["val_door_approach"], self.params["time_door_sample"] = val, every
        self.sample_every = round(steps)  # control cycles between two approach samples

    def _gate_distance(self, x: float, y: float) -> float:
        gate = None if self.world is None else self.world.gate
        return math.inf if gate is None else segment_distance(x, y, gate[0], gate[1])

    def reset(self) -> None:
        super().reset()  # type: ignore[misc]
        self.d_start = self.d_min = self._gate_distance(*self.pose[:2])  # dse sets pose and world first

    def visit(self, x: float, y: float) -> None:
        """An approach sample: the robot's axle centre is at (x, y) (m, arena frame)."""
        self.d_min = min(self.d_min, self._gate_distance(x, y))

    @property
    def approach(self) -> float:
        if not math.isfinite(self.d_start) or self.d_start <= 0:
            return 0.0
        return float(self.params["val_door_approach"]) * max(0.0, 1.0 - self.d_min / self.d_start)

    def score(self) -> float:
        return self.distance - self.t_collision + self.gate_bonus + self.approach

    def fitness_updater(self) -> None:  # run in Python (a ros2 target, a plug-in derived from this class)
        super().fitness_updater()  # type: ignore[misc]
        if round(self.time_s / self.cfg.time_cycle) % self.sample_every == 0:
            self.visit(self.pose[0], self.pose[1])
        self.fitness = self.score()

    def components(self) -> dict[str, float]:
        comps = super().components()  # type: ignore[misc]
        return {**comps, "fitness": self.fitness, "approach": self.approach}
