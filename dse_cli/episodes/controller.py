"""The FSM runtime: a genome compiled for execution, and the fsm_vars its guards read.

Guard variables, computed every control cycle (sector minima from the latest lidar scan; a
too-close reading counts as range_min, no return as range_max, so each lies in [0.12, 3.5] m):

| name        | unit | meaning                                                        |
|-------------|------|----------------------------------------------------------------|
| front       | m    | nearest return within ±45° of straight ahead                   |
| left        | m    | nearest return from 45° to 135° (counter-clockwise from ahead) |
| back        | m    | nearest return from 135° to 225°                               |
| right       | m    | nearest return from 225° to 315°                               |
| min         | m    | nearest return overall                                         |
| time_state  | s    | time spent in the current state                                |

Each cycle the transitions of the current state are checked in order and the first true guard
fires; the new state's behaviour then runs in the same cycle.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from ..behaviours import BehaviourSet
from ..genome import Genome, compile_guard
from ..genome.expr import guard_program

VARIABLES = ("front", "back", "left", "right", "min", "time_state")
# the columns of a trace (`--trace`), per control cycle of a bot
TRACE_HEADER = ["bot", "time_s", "x_m", "y_m", "yaw_rad", "state", "behaviour", *VARIABLES, "contact", "fitness"]
UNITS = {"front": "m", "back": "m", "left": "m", "right": "m", "min": "m", "time_state": "s"}
INDEX = {name: i for i, name in enumerate(VARIABLES)}
TIME_STATE = INDEX["time_state"]


def sector_bounds(num_rays: int) -> tuple[int, np.ndarray]:
    """Roll and split points so that the rolled scan splits into front, left, back, right."""
    q = num_rays // 8
    return q, np.array([0, 2 * q, 4 * q, 6 * q])


class Controller:
    """A genome ready to run: states as indices, each with its compiled, ordered transitions."""

    def __init__(self, genome: Genome, behaviours: BehaviourSet):
        names = [s.name for s in genome.states]
        index = {n: i for i, n in enumerate(names)}
        self.state_names = names
        self.behaviour_names = [s.behaviour for s in genome.states]
        self.behaviour_of = [behaviours.names.index(s.behaviour) for s in genome.states]
        self.start = index[genome.start]
        trans: list[list[tuple[Callable[[Sequence[float]], bool], int]]] = [[] for _ in names]
        progs: list[list[tuple[list[tuple[int, int, float]], int]]] = [[] for _ in names]
        for t in genome.transitions:
            trans[index[t.src]].append((compile_guard(t.guard, INDEX), index[t.dst]))
            progs[index[t.src]].append((guard_program(t.guard, INDEX), index[t.dst]))
        self.transitions = [tuple(ts) for ts in trans]
        # the same, as the compiled cycle runs them: per state, its transitions' (postfix guard, target)
        self.programs = progs

    def step(self, state: int, x: Sequence[float]) -> int:
        """The FSM's step of one control cycle as the ros2 target runs it (the compiled cycle's,
        episodes/cycle.py, in Python): the first of `state`'s transitions whose guard holds for the guard
        variables x (time_state counted from the cycle the state was entered) gives the next state, which
        then starts at time_state 0; -1 when none holds. tests/test_fsm_agreement.py replays the compiled
        cycle's traces through it."""
        for guard, dst in self.transitions[state]:
            if guard(x):
                return dst
        return -1
