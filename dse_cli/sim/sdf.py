"""Gazebo SDF worlds (SDF 1.4 to 1.9) as dse worlds.

The XML is read with defusedxml over the standard library's parser: a DTD, and so any entity,
is rejected. A ``<world>`` (or a file holding one ``<model>``) is walked with its models, nested
models and ``<include>``s; ``model://NAME`` is looked up along ``models_path``, then
GAZEBO_MODEL_PATH and GZ_SIM_RESOURCE_PATH, then beside the file. Every ``<collision>`` becomes
geometry in the world frame (poses composed, ``relative_to`` resolved in the model's scope): upright
boxes, cylinders and spheres stay exact primitives, tilted ones and ``<mesh>``es become triangle
meshes, planes are the ground. An included ``turtlebot3_*`` model is a spawn pose, not an obstacle.
"""

from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import WorldError
from . import meshes
from .worldspec import ImportOptions, Mesh, Shape

ROBOT_PREFIX = "turtlebot3"
BUILTIN_MODELS = ("ground_plane", "sun")  # Gazebo's own: the floor and a light
SUPPORTED_VERSIONS = ("1.4", "1.5", "1.6", "1.7", "1.8", "1.9")
UPRIGHT_TOL = 1e-9


@dataclass
class Imported:
    """What an SDF file (and everything it includes) holds, in the world frame."""

    shapes: list[Shape] = field(default_factory=list)
    meshes: list[Mesh] = field(default_factory=list)
    spawn: list[tuple[float, float, float]] = field(default_factory=list)
    parts: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    files: dict[str, str] = field(default_factory=dict)  # path -> sha256 of every file read


def read_xml(path: Path, what: str = "SDF") -> Any:
    """The root element of an XML file; malformed XML and any DTD or entity are one-line errors."""
    import xml.etree.ElementTree as ET

    import defusedxml
    import defusedxml.ElementTree as SafeET

    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise WorldError(f"{path}: cannot be read: {exc.strerror}") from None
    try:
        root = SafeET.fromstring(raw, forbid_dtd=True)
    except defusedxml.DefusedXmlException:
        raise WorldError(f"{path}: the {what} file declares a DTD or entities, which dse never reads; "
                         "remove the <!DOCTYPE …> / <!ENTITY …> lines") from None
    except ET.ParseError as exc:
        raise WorldError(f"{path}: not valid XML: {exc}") from None
    return root, hashlib.sha256(raw).hexdigest()


def _floats(text: str | None, n: int, where: str) -> list[float]:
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


def _pose(el: Any, where: str) -> tuple[np.ndarray, str | None]:
    """The 4 x 4 transform of a <pose> child of `el` (identity when absent) and its relative_to."""
    pe = el.find("pose") if el is not None else None
    T = np.eye(4)
    if pe is None:
        return T, None
    where = f"{where} <pose>"
    if (pe.get("rotation_format") or "euler_rpy") == "quat_xyzw":
        x, y, z, qx, qy, qz, qw = _floats(pe.text, 7, where)
        n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw) or 1.0
        qx, qy, qz, qw = qx / n, qy / n, qz / n, qw / n
        T[:3, :3] = [[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
                     [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
                     [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)]]
    else:
        x, y, z, r, p, yw = _floats(pe.text, 6, where)
        if (pe.get("degrees") or "").strip().lower() == "true":
            r, p, yw = math.radians(r), math.radians(p), math.radians(yw)
        T[:3, :3] = rpy_matrix(r, p, yw)
    T[:3, 3] = (x, y, z)
    return T, (pe.get("relative_to") or pe.get("frame") or None)


class _Scope:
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
        head, _, rest = name.partition("::")
        el = self.items.get(head)
        if el is None:
            raise WorldError(f"{self.where}: relative_to '{name}' names no link, model or frame here; "
                             f"known: {', '.join(sorted(self.items)) or '(none)'}")
        T, rel = _pose(el, f"{self.where} {el.tag} '{head}'")
        rel = rel or (el.get("attached_to") if el.tag == "frame" else None) or "__model__"
        T = self.frame(rel, stack + (name,)) @ T
        if rest:
            if el.tag != "model":
                raise WorldError(f"{self.where}: relative_to '{name}': '{head}' is not a nested model")
            return _Scope(el, T, f"{self.where}::{head}").frame(rest, stack + (name,))
        self.cache[name] = T
        return T


@dataclass
class _Reader:
    opts: ImportOptions
    out: Imported

    def skip(self, msg: str) -> None:
        """An element dse cannot use: an error under strict, else a warning."""
        if self.opts.strict:
            raise WorldError(f"{msg} (strict: remove it, or run without --strict to skip it)")
        self.out.warnings.append(f"{msg}; skipped")

    # --- files and URIs ------------------------------------------------------------------------
    def search_paths(self, beside: Path) -> list[Path]:
        env = [os.environ.get(k, "") for k in ("GAZEBO_MODEL_PATH", "GZ_SIM_RESOURCE_PATH")]
        dirs = list(self.opts.models_path) + [d for e in env for d in e.split(os.pathsep)]
        return [Path(d) for d in dirs if d] + [beside, beside / "models"]

    def resolve(self, uri: str, beside: Path, where: str) -> Path | None:
        """The file or folder a URI names; None for model://NAME not found (the caller decides)."""
        uri = uri.strip()
        if uri.startswith("model://"):
            name, _, rest = uri[len("model://"):].partition("/")
            paths = self.search_paths(beside)
            for d in paths:
                if (d / name).is_dir():
                    return d / name / rest if rest else d / name
            return None
        if uri.startswith(("http://", "https://")):
            raise WorldError(f"{where}: {uri}: dse does not download models; fetch it once and name its folder "
                             "with --models-path DIR")
        path = Path(uri[len("file://"):] if uri.startswith("file://") else uri)
        return path if path.is_absolute() else beside / path

    def not_found(self, uri: str, beside: Path, where: str) -> WorldError:
        paths = ", ".join(str(p) for p in self.search_paths(beside))
        return WorldError(f"{where}: {uri} not found; searched {paths} (add the folder that holds it with "
                          "--models-path DIR or GAZEBO_MODEL_PATH)")

    def model_file(self, folder: Path, where: str) -> Path:
        """The SDF file of a model folder: the one its model.config names (the newest version), else model.sdf."""
        if folder.is_file():
            return folder
        cfg = folder / "model.config"
        if cfg.is_file():
            root, digest = read_xml(cfg, "model.config")
            self.out.files[str(cfg)] = digest
            entries = [(e.get("version") or "0", (e.text or "").strip()) for e in root.iter("sdf") if e.text]
            if entries:
                return folder / max(entries, key=lambda e: [int(x) for x in e[0].split(".") if x.isdigit()])[1]
        if (folder / "model.sdf").is_file():
            return folder / "model.sdf"
        raise WorldError(f"{where}: {folder} holds no model.config naming an SDF file, and no model.sdf")

    # --- walking ------------------------------------------------------------------------------
    def read_file(self, path: Path) -> None:
        root, digest = read_xml(path)
        self.out.files[str(path)] = digest
        if root.tag != "sdf":
            raise WorldError(f"{path}: the root element is <{root.tag}>; an SDF file starts with <sdf version=…>")
        version = (root.get("version") or "").strip()
        if version not in SUPPORTED_VERSIONS:
            self.skip(f"{path}: <sdf version=\"{version}\">: dse reads SDF 1.4 to 1.9; the file is read as 1.9")
        world = root.find("world")
        scope_el = world if world is not None else root
        if world is None and root.find("model") is None:
            raise WorldError(f"{path}: holds neither a <world> nor a <model>")
        scope = _Scope(scope_el, np.eye(4), "world")
        for el in scope_el:
            self.child(el, scope, path, "", static=False)
        for tag in ("actor", "population", "road"):
            for el in scope_el.iter(tag):
                self.skip(f"{path}: <{tag} name=\"{el.get('name', '')}\"> is not supported")

    def child(self, el: Any, scope: _Scope, path: Path, prefix: str, static: bool) -> None:
        if el.tag == "model":
            T, rel = _pose(el, f"{path}: model '{prefix}{el.get('name')}'")
            self.model(el, scope.frame(rel or "__model__") @ T, path, prefix, static)
        elif el.tag == "include":
            self.include(el, scope, path, prefix, static)

    def include(self, el: Any, scope: _Scope, path: Path, prefix: str, static: bool) -> None:
        uri = (el.findtext("uri") or "").strip()
        name = (el.findtext("name") or "").strip()
        where = f"{path}: <include> {uri or '(no uri)'}"
        if not uri:
            raise WorldError(f"{where}: an <include> needs a <uri>")
        model_name = uri.rstrip("/").rsplit("/", 1)[-1]
        T_inc, rel = _pose(el, where)
        has_pose = el.find("pose") is not None
        if model_name.startswith(ROBOT_PREFIX) or name.startswith(ROBOT_PREFIX):
            T = scope.frame(rel or "__model__") @ T_inc
            self.spawn(T, f"{path}: include {uri}")
            return
        target = self.resolve(uri, path.parent, where)
        if target is None and model_name in BUILTIN_MODELS:
            self.out.parts.append(f"{path}: include {uri}: Gazebo's own {model_name}, nothing to collide with")
            return
        if target is None or not target.exists():
            raise self.not_found(uri, path.parent, where)
        sdf = self.model_file(target, where)
        root, digest = read_xml(sdf)
        self.out.files[str(sdf)] = digest
        model = root.find("model")
        if model is None:
            raise WorldError(f"{sdf}: included by {path} but holds no <model>")
        if not has_pose:
            T_inc, rel = _pose(model, f"{sdf}: model '{model.get('name')}'")
        st = (el.findtext("static") or "").strip().lower()
        model_static = st == "true" or (not st and (model.findtext("static") or "").strip().lower() == "true")
        self.model(model, scope.frame(rel or "__model__") @ T_inc, sdf, prefix, static or model_static,
                   name or model.get("name") or model_name, included_from=path)

    def spawn(self, T: np.ndarray, what: str) -> None:
        x, y = float(T[0, 3]), float(T[1, 3])
        yaw = math.atan2(T[1, 0], T[0, 0])
        self.out.spawn.append((x, y, yaw))
        self.out.parts.append(f"{what}: a TurtleBot3, spawn pose ({x:.3f}, {y:.3f}, {yaw:.3f})")

    def model(self, el: Any, T: np.ndarray, path: Path, prefix: str, static: bool, name: str | None = None,
              included_from: Path | None = None) -> None:
        name = name or el.get("name") or "(unnamed)"
        full = f"{prefix}{name}"
        if name.startswith(ROBOT_PREFIX):
            self.spawn(T, f"{path}: model '{full}'")
            return
        static = static or (el.findtext("static") or "").strip().lower() == "true"
        scope = _Scope(el, T, f"{path}: model '{full}'")
        before = len(self.out.shapes) + len(self.out.meshes)
        for link in el.findall("link"):
            lname = link.get("name", "")
            T_link = scope.frame(lname) if lname else T @ _pose(link, scope.where)[0]
            for col in link.findall("collision"):
                where = f"{path}: model '{full}' link '{lname}' collision '{col.get('name', '')}'"
                T_c, rel = _pose(col, where)
                self.geometry(col.find("geometry"), (scope.frame(rel) if rel else T_link) @ T_c, path, where)
        made = len(self.out.shapes) + len(self.out.meshes) - before
        for sub in el:
            self.child(sub, scope, path, f"{full}::", static)
        if made:
            self.out.parts.append(f"{path}: model '{full}': {made} collision part(s)"
                                  + (f" (included by {included_from.name})" if included_from else ""))
            if not static:
                self.out.parts.append(f"{path}: model '{full}' is not static: dse keeps it as an obstacle "
                                      "at its initial pose")

    def geometry(self, g: Any, T: np.ndarray, path: Path, where: str) -> None:
        if g is None or len(g) == 0:
            self.skip(f"{where}: no <geometry>")
            return
        kind, el = g[0].tag, g[0]
        if kind == "plane":
            n = _floats(el.findtext("normal") or "0 0 1", 3, f"{where} <plane><normal>")
            if abs(abs((T[:3, :3] @ np.asarray(n))[2]) - np.linalg.norm(n)) > 1e-6:
                self.skip(f"{where}: a <plane> that is not horizontal is not supported")
            return  # the ground
        if kind == "mesh":
            self.mesh(el, T, path, where)
            return
        dims_of = {"box": lambda: _floats(el.findtext("size"), 3, f"{where} <box><size>"),
                   "cylinder": lambda: [self.num(el, "radius", where), self.num(el, "length", where)],
                   "sphere": lambda: [self.num(el, "radius", where)],
                   "capsule": lambda: [self.num(el, "radius", where), self.num(el, "length", where)],
                   "ellipsoid": lambda: _floats(el.findtext("radii"), 3, f"{where} <ellipsoid><radii>")}
        if kind not in dims_of:
            self.skip(f"{where}: geometry <{kind}> is not supported")
            return
        dims = dims_of[kind]()
        if min(dims) <= 0:
            raise WorldError(f"{where}: <{kind}> sizes must be > 0, got {dims}")
        self.primitive(kind, dims, T, where)

    @staticmethod
    def num(el: Any, tag: str, where: str) -> float:
        return _floats(el.findtext(tag), 1, f"{where} <{el.tag}><{tag}>")[0]

    def primitive(self, kind: str, dims: list[float], T: np.ndarray, where: str) -> None:
        x, y, z = (float(v) for v in T[:3, 3])
        upright = abs(abs(T[2, 2]) - 1.0) < UPRIGHT_TOL
        if kind == "sphere":
            r = dims[0]
            shape = Shape("sphere", x, y, 0.0, 0.0, 0.0, r, z - r, z + r)
        elif kind == "box" and upright:
            yaw = math.atan2(T[1, 0], T[0, 0])
            shape = Shape("box", x, y, yaw, dims[0] / 2, dims[1] / 2, 0.0, z - dims[2] / 2, z + dims[2] / 2)
        elif kind == "cylinder" and upright:
            shape = Shape("cylinder", x, y, 0.0, 0.0, 0.0, dims[0], z - dims[1] / 2, z + dims[1] / 2)
        else:
            self.add_mesh(meshes.primitive_mesh(kind, dims, T, where), where)
            return
        if shape.z1 <= meshes.FLOOR_M:
            self.out.parts.append(f"{where}: at floor level, taken as the ground")
            return
        self.out.shapes.append(shape)

    def mesh(self, el: Any, T: np.ndarray, path: Path, where: str) -> None:
        uri = (el.findtext("uri") or "").strip()
        if not uri:
            raise WorldError(f"{where}: <mesh> needs a <uri>")
        if el.find("submesh") is not None:
            self.skip(f"{where}: <submesh> is not supported (the whole mesh is used)")
        target = self.resolve(uri, path.parent, where)
        if target is None or not target.is_file():
            raise self.not_found(uri, path.parent, where)
        scale = _floats(el.findtext("scale") or "1 1 1", 3, f"{where} <mesh><scale>")
        m = meshes.load_mesh_file(target, scale, T, where, where)
        self.out.files[str(target)] = hashlib.sha256(target.read_bytes()).hexdigest()
        self.add_mesh(m, where)

    def add_mesh(self, m: Mesh, where: str) -> None:
        kept = meshes.drop_floor(m)
        if kept is None:
            self.out.parts.append(f"{where}: at floor level, taken as the ground")
        else:
            self.out.meshes.append(kept)


def read_sdf(path: Path, opts: ImportOptions) -> Imported:
    out = Imported()
    _Reader(opts, out).read_file(path)
    return out
