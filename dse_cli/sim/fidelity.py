"""How far apart the kinematic and the dynamic physics drive the same commands.

Both the fidelity tests and `tools/bench.py physics` use these: seeded command sequences (scripted,
random holds of 0.01-1 s, and a forward/backward reversal every control cycle), driven open-loop
through `World.drive` in free space, and the position and heading error between the two models at
given times. Both models get the same command timing: a motor-clock phase and every command's
delivery delay (up to the world's motor.delay_max_s), drawn from the sequence's seed.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from .world import World
from .worldspec import WorldSpec, load_world

Command = tuple[float, float]  # (linear m/s, angular rad/s)
# the basic_4 behaviours and two arcs: what an FSM over them can command
COMMANDS: tuple[Command, ...] = ((0.2, 0.0), (-0.2, 0.0), (0.0, 0.4), (0.0, -0.4), (0.2, 0.4), (0.1, -1.0),
                                 (0.0, 0.0))


def free_space(spec: WorldSpec | None = None) -> WorldSpec:
    """A world with nothing within reach (one box 100 m away) and no noise."""
    spec = spec or load_world("arena_empty")
    return dataclasses.replace(spec.without_noise(), static=(dataclasses.replace(spec.static[0], x=100.0, y=100.0),),
                               moving=())


def commands(kind: str, n: int, seed: int = 0, time_cycle: float = 0.01) -> list[Command]:
    """n control cycles of commands: "scripted" (straight, turn on the spot, arc, back and turn),
    "random" (a random command held for 0.01-1 s, then the next) or "chatter" (forward and backward
    in turn, every cycle)."""
    if kind == "chatter":
        return [(0.2, 0.0) if k % 2 == 0 else (-0.2, 0.0) for k in range(n)]
    if kind == "scripted":
        phases = ((3.0, (0.2, 0.0)), (5.0, (0.0, 0.4)), (8.0, (0.2, 0.4)), (math.inf, (-0.2, -0.4)))
        return [next(c for end, c in phases if k * time_cycle < end) for k in range(n)]
    if kind != "random":
        raise ValueError(f"unknown command sequence {kind!r}")
    rng = np.random.default_rng(seed)
    out: list[Command] = []
    while len(out) < n:
        out += [COMMANDS[int(rng.integers(len(COMMANDS)))]] * int(rng.integers(1, round(1.0 / time_cycle) + 1))
    return out[:n]


def timing(world: World, n: int, seed: int) -> tuple[float, np.ndarray]:
    """A motor-clock phase and n commands' delivery delays (s), from `seed`."""
    rng = np.random.default_rng([seed, 1])
    return float(rng.random()), rng.uniform(0.0, world.spec.motor.delay_s(world.dt * world.n_sub), n)


def trajectory(world: World, cmds: Sequence[Command], every: int, seed: int = 0) -> list[tuple[float, float, float]]:
    """Drive slot 0 from the origin through `cmds` with the command timing of `seed`; its pose after
    every `every` cycles."""
    phase, delays = timing(world, len(cmds), seed)
    world.reset_slot(0, 0.0, 0.0, 0.0, phase)
    poses = []
    for k, (v, w) in enumerate(cmds, 1):
        world.drive(0, v, w, None, float(delays[k - 1]))
        if k % every == 0:
            poses.append(world.pose(0))
    return poses


def errors(a: Sequence[tuple[float, float, float]], b: Sequence[tuple[float, float, float]]
           ) -> list[tuple[float, float]]:
    """(position error m, heading error rad) between two trajectories, pose by pose."""
    return [(math.hypot(p[0] - q[0], p[1] - q[1]), abs((p[2] - q[2] + math.pi) % (2 * math.pi) - math.pi))
            for p, q in zip(a, b)]


def both_models(spec: WorldSpec, cmds: Sequence[Command], every: int, seed: int = 0
                ) -> list[list[tuple[float, float, float]]]:
    """The trajectories of `cmds` (pose every `every` cycles, command timing from `seed`) in the
    kinematic and the dynamic model."""
    from .dynamic import DynamicWorld

    out = []
    for cls in (World, DynamicWorld):
        world = cls(spec, 1)
        try:
            out.append(trajectory(world, cmds, every, seed))
        finally:
            world.close()
    return out
