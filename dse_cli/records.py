"""Plain frozen data that crosses a process or file boundary."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

# the original's evaluation status codes
WAIT, PROG, DONE, FAIL, REST = "WAIT", "PROG", "DONE", "FAIL", "REST"


@dataclass(frozen=True)
class EvalRequest:
    """One evaluation: a genome (as its JSON dict) run once with its own seed."""

    uid: int
    genome: dict[str, Any]
    seed: int
    index: int = 0  # which evaluation of this genome (0 = first, then re-evaluations)


@dataclass(frozen=True)
class EvalResult:
    uid: int
    index: int
    status: str  # DONE or FAIL
    fitness: float = math.nan
    components: dict[str, float] = field(default_factory=dict)
    time_sim_s: float = 0.0
    wall_s: float = 0.0
    message: str = ""
    traceback: str = ""
    history: tuple[tuple[float, dict[str, float]], ...] = ()  # (t, components) samples, when asked
