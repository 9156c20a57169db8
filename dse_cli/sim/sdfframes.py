"""SDF's XML, numbers and frames: a safe XML reader (no DTD, no entities, a size limit), the
`<pose>` forms (euler_rpy, degrees, quat_xyzw, relative_to), and the frames of a model's scope
(links, nested models, frames and includes by name, ``::``-scoped names as SDF scopes them)."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import WorldError, shorten

MAX_DEPTH = 32  # models, includes and relative_to chains nested deeper than this are refused (real: 2-4)
MAX_XML_BYTES = 64 * 2**20  # an SDF, model.config or Collada file larger than this is refused


def read_xml(path: Path, what: str = "SDF") -> Any:
    """The root element of an XML file; malformed XML and any DTD or entity are one-line errors."""
    import xml.etree.ElementTree as ET

    import defusedxml
    import defusedxml.ElementTree as SafeET

    from ..reading import read_bytes

    raw = read_bytes(path, f"{what} file", MAX_XML_BYTES, WorldError)  # regular, bounded, never blocking
    try:
        root = SafeET.fromstring(raw, forbid_dtd=True)
    except defusedxml.DefusedXmlException:
        raise WorldError(f"{path}: the {what} file declares a DTD or entities, which dse never reads; "
                         "remove the <!DOCTYPE …> / <!ENTITY …> lines") from None
    except ET.ParseError as exc:
        raise WorldError(f"{path}: not valid XML: {exc}") from None
    return root, hashlib.sha256(raw).hexdigest()


def floats(text: str | None, n: int, where: str) -> list[float]:
    try:
        vals = [float(x) for x in (text or "").split()]
    except ValueError:
        vals = []
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise WorldError(f"{where}: expected {n} numbers, got {text!r}")
    return vals


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def pose_of(el: Any, where: str) -> tuple[np.ndarray, str | None]:
    """The 4 x 4 transform of a <pose> child of `el` (identity when absent) and its relative_to."""
    pe = el.find("pose") if el is not None else None
    T = np.eye(4)
    if pe is None:
        return T, None
    where = f"{where} <pose>"
    if (pe.get("rotation_format") or "euler_rpy") == "quat_xyzw":
        x, y, z, qx, qy, qz, qw = floats(pe.text, 7, where)
        n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw) or 1.0
        qx, qy, qz, qw = qx / n, qy / n, qz / n, qw / n
        T[:3, :3] = [[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
                     [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
                     [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)]]
    else:
        x, y, z, r, p, yw = floats(pe.text, 6, where)
        if (pe.get("degrees") or "").strip().lower() == "true":
            r, p, yw = math.radians(r), math.radians(p), math.radians(yw)
        T[:3, :3] = rpy_matrix(r, p, yw)
    T[:3, 3] = (x, y, z)
    return T, (pe.get("relative_to") or pe.get("frame") or None)


class Scope:
    """The frames of one model (or the world): its own frame __model__ and its named children."""

    def __init__(self, el: Any, T: np.ndarray, where: str):
        self.T, self.where = T, where
        self.items = {c.get("name"): c for c in el if c.tag in ("link", "model", "frame", "include")
                      and c.get("name")}
        for c in el:  # an include's name may be given inside it
            if c.tag == "include" and c.find("name") is not None:
                self.items[(c.findtext("name") or "").strip()] = c
        self.cache: dict[str, np.ndarray] = {"__model__": T}
        if where == "world":
            self.cache["world"] = T

    def frame(self, name: str, stack: tuple[str, ...] = ()) -> np.ndarray:
        if name in self.cache:
            return self.cache[name]
        if name in stack:
            raise WorldError(f"{self.where}: relative_to frames form a cycle: {' -> '.join(stack + (name,))}")
        if len(stack) > MAX_DEPTH:
            raise WorldError(f"{self.where}: relative_to frames chain deeper than {MAX_DEPTH}: "
                             f"{shorten(' -> '.join(stack))}")
        head, rest = name, ""
        if name not in self.items:  # a scoped name: the longest prefix that names a child here, then inside it
            cuts = [i for i in range(len(name)) if name.startswith("::", i)]
            for i in reversed(cuts):
                if name[:i] in self.items:
                    head, rest = name[:i], name[i + 2:]
                    break
        el = self.items.get(head)
        if el is None:
            raise WorldError(f"{self.where}: relative_to '{name}' names no link, model or frame here; "
                             f"known: {', '.join(sorted(self.items)) or '(none)'}")
        T, rel = pose_of(el, f"{self.where} {el.tag} '{head}'")
        rel = rel or (el.get("attached_to") if el.tag == "frame" else None) or "__model__"
        T = self.frame(rel, stack + (name,)) @ T
        if rest:
            if el.tag != "model":
                raise WorldError(f"{self.where}: relative_to '{name}': '{head}' is not a nested model")
            return Scope(el, T, f"{self.where}::{head}").frame(rest, stack + (name,))
        self.cache[name] = T
        return T
