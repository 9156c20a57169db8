"""Where the files an SDF world names are: ``model://NAME/…`` along the model search path, Gazebo
Fuel URIs in Fuel's local cache, and plain or ``file://`` paths.

The search order for ``model://NAME`` (the first folder that holds NAME wins):

1. every ``models_path`` folder (``--models-path``, in the order given);
2. ``GAZEBO_MODEL_PATH``, then ``GZ_SIM_RESOURCE_PATH``, then ``IGN_GAZEBO_RESOURCE_PATH``
   (Gazebo classic's, gz-sim's and Ignition's variables, each a ``:``-separated list);
3. the folder of the file that names it, its ``models/`` subfolder, and the ``models/`` folder
   beside it (a ROS package keeps ``models/`` next to ``worlds/``);
4. the same three for the world file itself, and every folder an earlier model:// was found in
   (a model's own meshes, ``model://turtlebot3_world/meshes/…``, are found where the model was).

A ``model://`` URI never leaves the folder it was found in: ``model://../x`` and a file part that
climbs out with ``..`` are refused.

A Fuel URI (``https://fuel.gazebosim.org/1.0/OWNER/models/NAME[/VERSION]``): Gazebo's own ``Ground
Plane`` and ``Sun`` are known offline (a floor and a light: nothing to collide with); any other model
is looked up, as gz-fuel-tools stores it, in ``~/.gz/fuel/HOST/OWNER/models/NAME/VERSION`` and
``~/.ignition/fuel/…`` (owner and name matched without regard to case, the newest version unless
the URI names one), then by NAME along the model search path above.
"""

from __future__ import annotations

import os
from pathlib import Path
from urllib.parse import unquote, urlparse

from ..errors import WorldError

ENV_PATHS = ("GAZEBO_MODEL_PATH", "GZ_SIM_RESOURCE_PATH", "IGN_GAZEBO_RESOURCE_PATH")
FUEL_CACHES = (".gz/fuel", ".ignition/fuel")  # under $HOME: gz-fuel-tools' cache (Garden on), then Ignition's
BUILTIN_FUEL = {"groundplane": "ground_plane", "sun": "sun"}  # Gazebo's own models, by folded name


def fold(name: str) -> str:
    """A model name without case, spaces or underscores: 'Ground Plane' and 'ground_plane' are one."""
    return "".join(c for c in name.lower() if c not in " _")


def search_paths(models_path: tuple[str, ...], beside: Path, extra: tuple[Path, ...] = ()) -> list[Path]:
    """The folders searched for model://NAME, in order (`extra`: the world file's own, and those
    earlier models were found in, searched after `beside`'s), without repeats."""
    env = [os.environ.get(k, "") for k in ENV_PATHS]
    dirs = [Path(d) for d in list(models_path) + [d for e in env for d in e.split(os.pathsep)] if d]
    dirs += [beside, beside / "models", beside.parent / "models", *extra]
    seen: set[Path] = set()
    return [d for d in dirs if not (d in seen or seen.add(d))]  # type: ignore[func-returns-value]


def inside(path: Path, root: Path, uri: str, where: str) -> Path:
    if not path.resolve().is_relative_to(root.resolve()):
        raise WorldError(f"{where}: {uri} leaves the folder {root} it was found in; a model:// URI names a "
                         "model folder and a file inside it (no '..')")
    return path


def find_model(uri: str, models_path: tuple[str, ...], beside: Path, where: str,
               extra: tuple[Path, ...] = ()) -> tuple[Path, Path] | None:
    """The folder (or the file inside it) that model://NAME[/FILE] names, and the search folder that
    holds NAME; None when no folder holds NAME."""
    name, _, rest = uri[len("model://"):].partition("/")
    if not name or name in (".", "..") or "\\" in name:
        raise WorldError(f"{where}: {uri}: a model:// URI starts with the name of a model folder "
                         "(no '.', '..' or '\\')")
    for d in search_paths(models_path, beside, extra):
        if (d / name).is_dir():
            return (inside(d / name / rest, d / name, uri, where) if rest else d / name), d
    return None


def fuel_parts(uri: str) -> tuple[str, str, str, str | None]:
    """(host, owner, model name, version or None) of a Fuel model URI."""
    u = urlparse(uri)
    parts = [unquote(p) for p in u.path.split("/") if p]
    if "models" not in parts or parts.index("models") < 1 or parts.index("models") + 1 >= len(parts):
        return u.netloc, "", unquote(uri.rstrip("/").rsplit("/", 1)[-1]), None
    k = parts.index("models")
    version = parts[k + 2] if len(parts) > k + 2 and parts[k + 2].isdigit() else None
    return u.netloc, parts[k - 1], parts[k + 1], version


def fuel_file(uri: str) -> str:
    """The file part of a Fuel file URI (…/models/NAME/VERSION|tip/files/REST): REST, or '' for a model."""
    parts = [unquote(p) for p in urlparse(uri).path.split("/") if p]
    if "models" in parts:
        k = parts.index("models")
        if len(parts) > k + 4 and parts[k + 3] == "files":
            return "/".join(parts[k + 4:])
    return ""


def _child(folder: Path, name: str) -> Path | None:
    """The entry of `folder` whose name is `name` without regard to case."""
    if (folder / name).exists():
        return folder / name
    if folder.is_dir():
        for p in folder.iterdir():
            if p.name.lower() == name.lower():
                return p
    return None


def fuel_places(uri: str, models_path: tuple[str, ...], beside: Path, extra: tuple[Path, ...] = ()) -> list[Path]:
    """Where a Fuel model may lie on this machine, in the order searched."""
    host, owner, name, _ = fuel_parts(uri)
    home = Path.home()
    caches = [home / c / host / owner / "models" / name for c in FUEL_CACHES]
    return caches + [d / name for d in search_paths(models_path, beside, extra)]


def find_fuel(uri: str, models_path: tuple[str, ...], beside: Path, extra: tuple[Path, ...] = ()) -> Path | None:
    """The local folder of a Fuel model: its newest (or named) version in a Fuel cache, else a folder
    named like the model along the model search path; None when there is none."""
    host, owner, name, version = fuel_parts(uri)
    for cache in FUEL_CACHES:
        folder = Path.home() / cache
        for part in (host, owner, "models", name):
            found = _child(folder, part)
            if found is None:
                break
            folder = found
        else:
            versions = sorted((p for p in folder.iterdir() if p.is_dir() and p.name.isdigit()),
                              key=lambda p: int(p.name))
            if version is not None:
                versions = [p for p in versions if p.name == version]
            if versions:
                return versions[-1]
            if (folder / "model.sdf").is_file() or (folder / "model.config").is_file():
                return folder
    for d in search_paths(models_path, beside, extra):
        for candidate in (name, name.replace(" ", "_"), name.lower().replace(" ", "_")):
            if (d / candidate).is_dir():
                return d / candidate
    return None


def fuel_not_found(uri: str, models_path: tuple[str, ...], beside: Path, where: str,
                   extra: tuple[Path, ...] = ()) -> WorldError:
    """The one-line error for a Fuel model found nowhere; `where` names the file, not the URI (it is
    given once, in the fix)."""
    _, owner, name, _ = fuel_parts(uri)
    places = ", ".join(str(p) for p in fuel_places(uri, models_path, beside, extra))
    head, sep, tail = uri.partition("/models/")
    model_uri = f"{head}{sep}{tail.split('/', 1)[0]}" if sep else uri  # a file's model: what gz fuel downloads
    return WorldError(f"{where}: Fuel model '{name}'{f' by {owner}' if owner else ''}: not on this "
                      f"machine (dse never downloads); searched {places}; fix: download it once with "
                      f"`gz fuel download -u \"{model_uri}\"` (it lands in ~/.gz/fuel), or put its folder, named "
                      f"'{name}', in a folder you give with --models-path DIR")


def plain_path(uri: str, beside: Path) -> Path:
    path = Path(uri[len("file://"):] if uri.startswith("file://") else uri)
    return path if path.is_absolute() else beside / path
