"""The world of a configuration in its physics model: kinematic (sim/world.py) or dynamic (sim/dynamic.py).
Above both, so that neither imports the other to choose."""

from __future__ import annotations

from typing import Any

from .dynamic import DynamicWorld
from .world import World
from .worldspec import WorldSpec


def build_world(spec: WorldSpec, cfg: Any, gui: bool = False) -> World:
    """The world of a configuration: its bots, layout, control cycle, lidar and physics model."""
    if cfg.physics == "dynamic":
        return DynamicWorld(spec, cfg.num_bots, cfg.layout, cfg.time_cycle, cfg.lidar, gui)
    return World(spec, cfg.num_bots, cfg.layout, cfg.time_cycle, cfg.lidar, gui)
