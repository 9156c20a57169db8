"""A world's ``<state>``: the poses and scales its models had when the world was saved.

A world saved from the Gazebo GUI keeps its models as first written and a ``<world><state>`` block
with where they were at the save. Gazebo classic's ``World::Load`` applies the first ``<state>``
after loading the models (gazebo/physics/World.cc), through ``Model::SetState``
(gazebo/physics/Model.cc): the model's world pose (``<pose>``, 0 when absent), its ``<scale>``
(1 1 1 when absent), then each ``<link>``'s world pose, then each nested ``<model>``'s state in turn.
The scale scales the links' collision shapes, not their offsets: a box's size by (x, y, z), a
cylinder's radius by max(x, y) and its length by z, a sphere's radius by max(x, y, z), a mesh's
vertices by (x, y, z) (BoxShape, CylinderShape, SphereShape, MeshShape::SetScale).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..errors import WorldError

PoseFn = Callable[[Any, str], "tuple[np.ndarray, str | None]"]


@dataclass
class ModelState:
    T: np.ndarray  # world pose of the model
    scale: tuple[float, float, float]
    links: dict[str, np.ndarray] = field(default_factory=dict)  # link name -> world pose
    models: dict[str, "ModelState"] = field(default_factory=dict)  # nested model name -> its state
    used: bool = False

    def link(self, name: str) -> np.ndarray | None:
        """The state of a link by its name, or by its last `::` part (Gazebo 7 scoped names)."""
        if name in self.links:
            return self.links[name]
        short = name.rsplit("::", 1)[-1]
        for k, T in self.links.items():
            if k.rsplit("::", 1)[-1] == short:
                return T
        return None


def _scale(el: Any, where: str) -> tuple[float, float, float]:
    text = el.findtext("scale")
    if text is None:
        return (1.0, 1.0, 1.0)
    try:
        vals = [float(v) for v in text.split()]
    except ValueError:
        vals = []
    if len(vals) != 3 or not all(math.isfinite(v) and v > 0 for v in vals):
        raise WorldError(f"{where} <scale>: expected 3 numbers > 0, got {text!r}")
    return (vals[0], vals[1], vals[2])


def _model_state(el: Any, where: str, pose: PoseFn, depth: int) -> ModelState:
    if depth > 64:
        raise WorldError(f"{where}: <state> models nest deeper than 64")
    name = el.get("name", "")
    where = f"{where} <model name=\"{name}\">"
    st = ModelState(pose(el, where)[0], _scale(el, where))
    for link in el.findall("link"):
        if link.find("pose") is not None:
            st.links[link.get("name", "")] = pose(link, f"{where} <link name=\"{link.get('name', '')}\">")[0]
    for sub in el.findall("model"):
        st.models[sub.get("name", "")] = _model_state(sub, where, pose, depth + 1)
    return st


def read_state(world: Any, path: Any, pose: PoseFn) -> tuple[dict[str, ModelState], list[str]]:
    """The model states of the world's first <state> (Gazebo loads only that one), and what it skips."""
    state = world.find("state")
    if state is None:
        return {}, []
    where = f"{path}: <state world_name=\"{state.get('world_name', '')}\">"
    models = {m.get("name", ""): _model_state(m, where, pose, 0) for m in state.findall("model")}
    skipped = [f"{where}: <{tag}> is not applied (dse reads the models as the world file lists them)"
               for tag in ("insertions", "deletions") if state.find(tag) is not None]
    return models, skipped


def scaled(kind: str, dims: list[float], s: tuple[float, float, float]) -> list[float]:
    """A primitive's sizes under a model state's scale, as Gazebo classic's shapes scale."""
    if s == (1.0, 1.0, 1.0):
        return dims
    if kind == "box":
        return [dims[0] * s[0], dims[1] * s[1], dims[2] * s[2]]
    if kind in ("cylinder", "capsule"):
        return [dims[0] * max(s[0], s[1]), dims[1] * s[2]]
    if kind == "sphere":
        return [dims[0] * max(s)]
    return [d * k for d, k in zip(dims, s)]  # ellipsoid radii (gz-sim only; scaled per axis)


def moved(name: str, T0: np.ndarray, T1: np.ndarray, scale: tuple[float, float, float]) -> str | None:
    """A line saying how the state moved (or scaled) a model; None when it left it as it was."""
    d = float(np.linalg.norm(T1[:3, 3] - T0[:3, 3]))
    yaw0, yaw1 = math.atan2(T0[1, 0], T0[0, 0]), math.atan2(T1[1, 0], T1[0, 0])
    dyaw = abs(math.remainder(yaw1 - yaw0, math.tau))
    same_rot = np.allclose(T0[:3, :3], T1[:3, :3], atol=1e-9)
    if d < 1e-9 and same_rot and scale == (1.0, 1.0, 1.0):
        return None
    how = [f"moved {d:.3f} m to ({T1[0, 3]:.3f}, {T1[1, 3]:.3f}, {T1[2, 3]:.3f}), yaw {yaw1:.3f}"
           + (f" (turned {dyaw:.3f} rad)" if dyaw > 1e-9 else "")] if d >= 1e-9 or not same_rot else []
    if scale != (1.0, 1.0, 1.0):
        how.append(f"scaled by {scale[0]:g} {scale[1]:g} {scale[2]:g}")
    return f"model '{name}': the world's <state> {' and '.join(how)}"
