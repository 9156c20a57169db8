"""Gazebo SDF worlds (SDF 1.4 to 1.9) as dse worlds, where Gazebo puts their models.

The XML is read with defusedxml over the standard library's parser: a DTD, and so any entity,
is rejected. A ``<world>`` (or a file holding one ``<model>``) is walked with its models, nested
models and ``<include>``s (``model://``, Fuel and file URIs: sdfpaths.py, which lists the search
order); includes and nesting are bounded (a cycle, or nesting deeper than MAX_DEPTH, is one line).
Every ``<collision>`` becomes geometry in the world frame (poses composed, ``relative_to`` resolved
in the model's scope, ``::``-scoped names as SDF scopes them): upright boxes, cylinders and spheres
stay exact primitives, tilted ones and ``<mesh>``es become triangle meshes (meshes.py applies a
Collada file's ``<unit>``), planes are the ground. The world's ``<state>`` (a GUI-saved world's
poses and scales) is applied as Gazebo classic's ``World::Load`` applies it (sdfstate.py).

Robots become spawn poses, not obstacles: a model named ``turtlebot3_burger``, ``turtlebot3_waffle``
or ``turtlebot3_waffle_pi`` (or included from a folder of that name), and any model that is a robot
by its content (a wheel joint, or a differential-drive plugin). Every other model keeps its geometry,
whatever its name (ROBOTIS name their environments ``turtlebot3_world``, ``turtlebot3_house``, …).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import WorldError, shorten
from . import meshes, sdfpaths
from .sdfframes import MAX_DEPTH, Scope, floats, pose_of, read_xml
from .sdfstate import ModelState, moved, read_state, scaled
from .worldmodel import ImportOptions, Mesh, Shape

ROBOT_NAMES = ("turtlebot3_burger", "turtlebot3_waffle", "turtlebot3_waffle_pi")
BUILTIN_MODELS = ("ground_plane", "sun")  # Gazebo's own: the floor and a light
SUPPORTED_VERSIONS = ("1.4", "1.5", "1.6", "1.7", "1.8", "1.9")
UPRIGHT_TOL = 1e-9
NO_SCALE = (1.0, 1.0, 1.0)
# plugins of the simulator itself (physics, GUI, sensors, ROS bridges): dse does their work its own way
SYSTEM_PLUGINS = ("physics", "user-commands", "usercommands", "scene-broadcaster", "scenebroadcaster", "sensors",
                  "imu", "contact", "gazebo_ros_init", "gazebo_ros_factory", "gazebo_ros_state",
                  "gazebo_ros_properties", "forcetorque", "navsat", "magnetometer", "altimeter")


def sdf_bool(text: str | None) -> bool | None:
    """An SDF boolean: true/1 or false/0 (as sdformat reads them); None when absent or not a boolean."""
    t = (text or "").strip().lower()
    return True if t in ("true", "1") else False if t in ("false", "0") else None


def is_robot(el: Any, name: str) -> bool:
    """Whether a <model> is a robot: a TurtleBot3 by name, or a model with a wheel joint or a
    differential-drive plugin."""
    if name in ROBOT_NAMES:
        return True
    for plugin in el.findall("plugin"):  # its own, not a nested model's: a lab holding a robot stays a lab
        what = f"{plugin.get('filename', '')} {plugin.get('name', '')}".lower()
        if "diff_drive" in what or "diffdrive" in what or "diff-drive" in what:
            return True
    for joint in el.findall("joint"):
        if (joint.get("type") or "").lower() in ("revolute", "continuous") and "wheel" in (
                f"{joint.get('name', '')} {joint.findtext('child') or ''}".lower()):
            return True
    return False


@dataclass
class Imported:
    """What an SDF file (and everything it includes) holds, in the world frame."""

    shapes: list[Shape] = field(default_factory=list)
    meshes: list[Mesh] = field(default_factory=list)
    spawn: list[tuple[float, float, float]] = field(default_factory=list)
    parts: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # what changed or was left out, and is no problem
    files: dict[str, str] = field(default_factory=dict)  # path -> sha256 of every file read


@dataclass
class _Reader:
    opts: ImportOptions
    out: Imported
    stack: list[Path] = field(default_factory=list)  # the files being read, outermost first
    extra: list[Path] = field(default_factory=list)  # more folders for model://: the world file's, where models were

    def more(self) -> tuple[Path, ...]:
        return tuple(self.extra)

    def skip(self, msg: str) -> None:
        """An element dse cannot use: an error under strict, else a warning."""
        if self.opts.strict:
            raise WorldError(f"{msg} (strict: remove it, or run without --strict to skip it)")
        self.out.warnings.append(f"{msg}; skipped")

    # --- files and URIs ------------------------------------------------------------------------
    def resolve(self, uri: str, beside: Path, where: str) -> Path | None:
        """The file or folder a model:// or file URI names; None for model://NAME not found."""
        uri = uri.strip()
        if uri.startswith("model://"):
            found = sdfpaths.find_model(uri, self.opts.models_path, beside, where, self.more())
            if found is None:
                return None
            if found[1] not in self.extra:
                self.extra.append(found[1])
            return found[0]
        if uri.startswith(("http://", "https://")):  # a file of a Fuel model, e.g. its mesh: from the cache
            rest = sdfpaths.fuel_file(uri)
            folder = sdfpaths.find_fuel(uri, self.opts.models_path, beside, self.more()) if rest else None
            if folder is None:
                raise sdfpaths.fuel_not_found(uri, self.opts.models_path, beside, where, self.more())
            return sdfpaths.inside(folder / rest, folder, uri, where)
        return sdfpaths.plain_path(uri, beside)

    def not_found(self, uri: str, beside: Path, where: str) -> WorldError:
        paths = ", ".join(str(p) for p in sdfpaths.search_paths(self.opts.models_path, beside, self.more()))
        return WorldError(f"{where} not found; searched {paths} (add the folder that holds it with "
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
                best = max(entries, key=lambda e: [int(x) for x in e[0].split(".") if x.isdigit()])[1]
                if Path(best).is_absolute() or ".." in Path(best).parts:
                    raise WorldError(f"{cfg}: <sdf>{best}</sdf> leaves the model folder; name a file inside it")
                return folder / best
        if (folder / "model.sdf").is_file():
            return folder / "model.sdf"
        raise WorldError(f"{where}: {folder} holds no model.config naming an SDF file, and no model.sdf")

    # --- walking ------------------------------------------------------------------------------
    # complexity over 10: SDF reading: one branch per element kind Gazebo accepts
    def read_file(self, path: Path) -> None:  # noqa: C901
        root, digest = read_xml(path)
        self.out.files[str(path)] = digest
        self.stack.append(path.resolve())
        self.extra += [path.parent, path.parent / "models", path.parent.parent / "models"]
        if root.tag != "sdf":
            raise WorldError(f"{path}: the root element is <{root.tag}>; an SDF file starts with <sdf version=…>")
        version = (root.get("version") or "").strip()
        if version not in SUPPORTED_VERSIONS:
            self.skip(f"{path}: <sdf version=\"{version}\">: dse reads SDF 1.4 to 1.9; the file is read as 1.9")
        world = root.find("world")
        scope_el = world if world is not None else root
        if world is None and root.find("model") is None:
            raise WorldError(f"{path}: holds neither a <world> nor a <model>")
        states: dict[str, ModelState] = {}
        if world is not None:
            states, skipped = read_state(world, path, pose_of)
            for msg in skipped:
                self.skip(msg)
            for plugin in world.findall("plugin"):
                self.plugin(plugin, f"{path}: world", world_level=True)
        scope = Scope(scope_el, np.eye(4), "world")
        for el in scope_el:
            self.child(el, scope, path, "", False, states, 1)
        for name, st in states.items():
            if not st.used:
                self.out.warnings.append(f"{path}: <state> names model '{name}', which the world does not hold "
                                         "(Gazebo ignores it too)")
        for tag in ("actor", "population", "road"):
            for el in scope_el.iter(tag):
                self.skip(f"{path}: <{tag} name=\"{el.get('name', '')}\"> is not supported")

    def plugin(self, el: Any, where: str, world_level: bool = False) -> None:
        """One line for a <plugin> dse does not run: a note for the simulator's own, else a warning."""
        what = f"<plugin name=\"{el.get('name', '')}\" filename=\"{el.get('filename', '')}\">"
        text = f"{el.get('filename', '')} {el.get('name', '')}".lower()
        if world_level and any(k in text for k in SYSTEM_PLUGINS):
            self.out.notes.append(f"{where} {what} not run: dse simulates physics and sensors itself")
        else:
            self.out.warnings.append(f"{where} {what} dropped: moving obstacles driven by this plugin stand "
                                     "still; model them as [[moving]] in a world .toml over this one")

    def child(self, el: Any, scope: Scope, path: Path, prefix: str, static: bool,
              states: dict[str, ModelState], depth: int) -> None:
        if el.tag not in ("model", "include"):
            return
        if depth > MAX_DEPTH:
            raise WorldError(f"{path}: models and includes nest deeper than {MAX_DEPTH} levels at "
                             f"'{shorten(prefix)}'; flatten the world")
        if el.tag == "model":
            T, rel = pose_of(el, f"{path}: model '{prefix}{el.get('name')}'")
            self.model(el, scope.frame(rel or "__model__") @ T, path, prefix, static, depth,
                       state=states.get(el.get("name", "")))
        else:
            self.include(el, scope, path, prefix, static, states, depth)

    # complexity over 10: an <include>: Gazebo's resolution rules, one branch each
    def include(self, el: Any, scope: Scope, path: Path, prefix: str, static: bool,  # noqa: C901
                states: dict[str, ModelState], depth: int) -> None:
        uri = (el.findtext("uri") or "").strip()
        name = (el.findtext("name") or "").strip()
        where = f"{path}: <include> {uri or '(no uri)'}"
        if not uri:
            raise WorldError(f"{where}: an <include> needs a <uri>")
        fuel = uri.startswith(("http://", "https://"))
        model_name = sdfpaths.fuel_parts(uri)[2] if fuel else uri.rstrip("/").rsplit("/", 1)[-1]
        T_inc, rel = pose_of(el, where)
        has_pose = el.find("pose") is not None
        if model_name in ROBOT_NAMES or name in ROBOT_NAMES:  # no need to find the robot's files
            st = states.get(name or model_name)
            T = st.T if st is not None else scope.frame(rel or "__model__") @ T_inc
            if st is not None:
                st.used = True
            self.spawn(T, f"{path}: include {uri}")
            return
        if fuel:
            builtin = sdfpaths.BUILTIN_FUEL.get(sdfpaths.fold(model_name))
            target = None if builtin else sdfpaths.find_fuel(uri, self.opts.models_path, path.parent, self.more())
            if builtin:
                self.out.parts.append(f"{path}: include of Fuel model '{model_name}': Gazebo's own "
                                      f"{builtin}, known offline, nothing to collide with")
                return
            if target is None:
                raise sdfpaths.fuel_not_found(uri, self.opts.models_path, path.parent, f"{path}: <include>",
                                              self.more())
        else:
            target = self.resolve(uri, path.parent, where)
        if target is None and sdfpaths.fold(model_name) in (sdfpaths.fold(b) for b in BUILTIN_MODELS):
            self.out.parts.append(f"{path}: include {uri}: Gazebo's own {model_name}, nothing to collide with")
            return
        if target is None or not target.exists():
            raise self.not_found(uri, path.parent, where)
        sdf = self.model_file(target, where)
        if sdf.resolve() in self.stack:
            chain = " -> ".join(p.name for p in self.stack[self.stack.index(sdf.resolve()):])
            raise WorldError(f"{where}: includes form a cycle ({chain} -> {sdf.name}); remove the include "
                             "that leads back")
        root, digest = read_xml(sdf)
        self.out.files[str(sdf)] = digest
        model = root.find("model")
        if model is None:
            raise WorldError(f"{sdf}: included by {path} but holds no <model>")
        if not has_pose:
            T_inc, rel = pose_of(model, f"{sdf}: model '{model.get('name')}'")
        model_static = sdf_bool(el.findtext("static"))
        if model_static is None:
            model_static = bool(sdf_bool(model.findtext("static")))
        full_name = name or model.get("name") or model_name
        robot = is_robot(model, full_name)
        if not robot:
            for plugin in el.findall("plugin"):
                self.plugin(plugin, f"{path}: <include> of model '{prefix}{full_name}'")
        self.stack.append(sdf.resolve())
        try:
            self.model(model, scope.frame(rel or "__model__") @ T_inc, sdf, prefix, static or model_static,
                       depth, full_name, included_from=path, state=states.get(full_name), robot=robot)
        finally:
            self.stack.pop()

    def spawn(self, T: np.ndarray, what: str) -> None:
        x, y = float(T[0, 3]), float(T[1, 3])
        yaw = math.atan2(T[1, 0], T[0, 0])
        self.out.spawn.append((x, y, yaw))
        self.out.parts.append(f"{what}: a robot, spawn pose ({x:.3f}, {y:.3f}, {yaw:.3f})")

    # complexity over 10: a <model>: one branch per child element kind
    def model(self, el: Any, T: np.ndarray, path: Path, prefix: str, static: bool, depth: int,  # noqa: C901
              name: str | None = None, included_from: Path | None = None, state: ModelState | None = None,
              robot: bool | None = None) -> None:
        name = name or el.get("name") or "(unnamed)"
        full = f"{prefix}{name}"
        scale = NO_SCALE
        if state is not None:
            state.used = True
            line = moved(full, T, state.T, state.scale)
            if line:
                self.out.notes.append(f"{path}: {line}")
            T, scale = state.T, state.scale
        if robot if robot is not None else is_robot(el, name):
            self.spawn(T, f"{path}: model '{full}'")
            return
        static = static or bool(sdf_bool(el.findtext("static")))
        for plugin in el.findall("plugin"):
            self.plugin(plugin, f"{path}: model '{full}'")
        scope = Scope(el, T, f"{path}: model '{full}'")
        before = len(self.out.shapes) + len(self.out.meshes)
        for link in el.findall("link"):
            lname = link.get("name", "")
            T_link = state.link(lname) if state is not None else None
            if T_link is None:
                T_link = scope.frame(lname) if lname else T @ pose_of(link, scope.where)[0]
            for col in link.findall("collision"):
                where = f"{path}: model '{full}' link '{lname}' collision '{col.get('name', '')}'"
                T_c, rel = pose_of(col, where)
                self.geometry(col.find("geometry"), (scope.frame(rel) if rel else T_link) @ T_c, path, where, scale)
        if state is not None:
            have = {link.get("name", "") for link in el.findall("link")}
            for lname in state.links:
                if lname not in have and lname.rsplit("::", 1)[-1] not in {h.rsplit("::", 1)[-1] for h in have}:
                    self.out.warnings.append(f"{path}: <state> gives link '{lname}' of model '{full}', which has "
                                             "no such link (Gazebo ignores it too)")
        made = len(self.out.shapes) + len(self.out.meshes) - before
        for sub in el:
            self.child(sub, scope, path, f"{full}::", static, state.models if state else {}, depth + 1)
        if made:
            self.out.parts.append(f"{path}: model '{full}': {made} collision part(s)"
                                  + (f" (included by {included_from.name})" if included_from else ""))
            if not static:
                self.out.parts.append(f"{path}: model '{full}' is not static: dse keeps it as an obstacle "
                                      "at its initial pose")

    def geometry(self, g: Any, T: np.ndarray, path: Path, where: str, scale: tuple[float, float, float]) -> None:
        if g is None or len(g) == 0:
            self.skip(f"{where}: no <geometry>")
            return
        kind, el = g[0].tag, g[0]
        if kind == "plane":
            n = floats(el.findtext("normal") or "0 0 1", 3, f"{where} <plane><normal>")
            if abs(abs((T[:3, :3] @ np.asarray(n))[2]) - np.linalg.norm(n)) > 1e-6:
                self.skip(f"{where}: a <plane> that is not horizontal is not supported")
            return  # the ground
        if kind == "mesh":
            self.mesh(el, T, path, where, scale)
            return
        dims_of = {"box": lambda: floats(el.findtext("size"), 3, f"{where} <box><size>"),
                   "cylinder": lambda: [self.num(el, "radius", where), self.num(el, "length", where)],
                   "sphere": lambda: [self.num(el, "radius", where)],
                   "capsule": lambda: [self.num(el, "radius", where), self.num(el, "length", where)],
                   "ellipsoid": lambda: floats(el.findtext("radii"), 3, f"{where} <ellipsoid><radii>")}
        if kind not in dims_of:
            self.skip(f"{where}: geometry <{kind}> is not supported")
            return
        dims = dims_of[kind]()
        if min(dims) <= 0:
            raise WorldError(f"{where}: <{kind}> sizes must be > 0, got {dims}")
        self.primitive(kind, scaled(kind, dims, scale), T, where)

    @staticmethod
    def num(el: Any, tag: str, where: str) -> float:
        return floats(el.findtext(tag), 1, f"{where} <{el.tag}><{tag}>")[0]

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

    def mesh(self, el: Any, T: np.ndarray, path: Path, where: str, scale: tuple[float, float, float]) -> None:
        uri = (el.findtext("uri") or "").strip()
        if not uri:
            raise WorldError(f"{where}: <mesh> needs a <uri>")
        if el.find("submesh") is not None:
            self.skip(f"{where}: <submesh> is not supported (the whole mesh is used)")
        target = self.resolve(uri, path.parent, f"{where} <mesh> {uri}")
        if target is None or not target.is_file():
            raise self.not_found(uri, path.parent, f"{where} <mesh> {uri}")
        own = floats(el.findtext("scale") or "1 1 1", 3, f"{where} <mesh><scale>")
        m, notes = meshes.load_mesh_file(target, [a * b for a, b in zip(own, scale)], T, where, where)
        self.out.files[str(target)] = hashlib.sha256(target.read_bytes()).hexdigest()
        self.out.parts.extend(notes)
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
