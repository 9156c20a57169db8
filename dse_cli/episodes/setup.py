"""What a world needs besides the request to run an evaluation: its own module, so that the coordinator
and the CLI, which prepare a Setup but never step a world, do not import the compiled core (Numba's
import is 0.3 s of every `dse evolve` process otherwise)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from ..behaviours import BehaviourSet
from ..config import Config
from ..fitness import Coverage, Driver, FitnessFunction, Gate
from .controller import Controller


@dataclass(frozen=True)
class Setup:
    """What a world needs besides the request to run an evaluation."""

    cfg: Config
    behaviours: BehaviourSet
    make_controller: Callable[[dict[str, Any]], Controller]
    make_fitness: Callable[[], FitnessFunction]

    def new_fitness(self) -> FitnessFunction:
        """A fresh fitness function: a built-in made for this configuration (its dist_collision,
        val_gate_bonus, …), a plug-in made as the user wrote it (it reads the documented config view)."""
        make: Any = self.make_fitness
        return make(cfg=self.cfg) if make in (Driver, Gate, Coverage) else make()
