"""`dse world show` and `dse world check`: any world (dse TOML, Gazebo SDF, ROS map) from above, and
its problems."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from .app import (
    ConfigOpt,
    MapUnknownOpt,
    MapWallHeightOpt,
    ModelsPathOpt,
    StrictOpt,
    WorldsDirOpt,
    app,
    join_models_path,
    out,
    user_errors,
)

world_app = typer.Typer(no_args_is_help=True, help="Look at a world: draw it from above, check it.")
app.add_typer(world_app, name="world")

WorldArg = Annotated[str, typer.Argument(help="a world name (see worlds/), a world .toml, a Gazebo .world/.sdf "
                                         "or a ROS map .yaml")]


SpawnFileOpt = Annotated[Optional[Path], typer.Option(
    "--spawn-file", help="a YAML file of spawn poses (a list of [x, y, yaw], or {x, y, yaw} mappings as launch "
    "files pass them) to show or check instead of the world's")]


def _spec(world: str, config: Optional[Path], **flags: Any) -> Any:
    import dataclasses

    from .. import config as cfgmod
    from ..sim.placement import read_pose_file
    from ..sim.worldspec import ImportOptions, load_world

    join_models_path(flags)
    if flags.get("spawn_file") is not None:
        flags["spawn_file"] = str(flags["spawn_file"])
    cfg = cfgmod.load(config, {"world": world, **flags})
    spec = load_world(cfg.world, cfg.worlds_dir or None, ImportOptions.of(cfg))
    if cfg.spawn_file:
        spec = dataclasses.replace(spec, spawn=read_pose_file(Path(cfg.spawn_file), "--spawn-file"))
    return spec


def describe(spec: Any) -> list[str]:
    """The lines `dse world show` prints: bounds, obstacle counts, spawn poses, gate, sources."""
    kinds = [s.kind for s in spec.static]
    (cx, cy), (sx, sy) = spec.center_m, spec.size_m
    lines = [f"world {spec.name} ({spec.path}){': ' + spec.description if spec.description else ''}",
             f"bounds x {cx - sx / 2:.3f} .. {cx + sx / 2:.3f} m, y {cy - sy / 2:.3f} .. {cy + sy / 2:.3f} m "
             f"({sx:.3f} x {sy:.3f} m)",
             f"obstacles {len(spec.static) + len(spec.meshes) + len(spec.moving)}: {kinds.count('box')} box(es), "
             f"{kinds.count('cylinder')} cylinder(s), {kinds.count('sphere')} sphere(s), {len(spec.meshes)} "
             f"mesh(es) of {sum(len(m.faces) for m in spec.meshes)} triangle(s), {len(spec.moving)} moving"]
    lines += [f"spawn {i}  ({x:.3f}, {y:.3f}, {th:.3f})" for i, (x, y, th) in enumerate(spec.spawn)]
    if spec.gate is not None:
        (ax, ay), (bx, by) = spec.gate
        lines.append(f"gate    ({ax:.3f}, {ay:.3f}) - ({bx:.3f}, {by:.3f})")
    lines += [f"from    {p}" for p in spec.parts]
    lines += [f"note    {n}" for n in spec.notes]
    lines += [f"warning {w}" for w in spec.warnings]
    return lines


@world_app.command("show")
@user_errors
def show(world: WorldArg, output: Annotated[Optional[Path], typer.Option(
        "--output", "-o", help="also draw it from above (.png, .svg, .pdf)")] = None,
         config: ConfigOpt = None, worlds_dir: WorldsDirOpt = None, models_path: ModelsPathOpt = None,
         map_wall_height_m: MapWallHeightOpt = None, map_unknown: MapUnknownOpt = None,
         strict: StrictOpt = None, spawn_file: SpawnFileOpt = None) -> None:
    """Print a world's bounds, obstacles, spawn poses and where each part came from; -o draws it."""
    spec = _spec(world, config, worlds_dir=worlds_dir, models_path=models_path,
                 map_wall_height_m=map_wall_height_m, map_unknown=map_unknown, strict=strict, spawn_file=spawn_file)
    for line in describe(spec):
        out.print(line, markup=False)
    if output is not None:
        from ..pictures.world_plot import plot_world

        out.print(f"wrote {plot_world(spec, output)}", markup=False)


@world_app.command("check")
@user_errors
def check(world: WorldArg, config: ConfigOpt = None, worlds_dir: WorldsDirOpt = None,
          models_path: ModelsPathOpt = None, map_wall_height_m: MapWallHeightOpt = None,
          map_unknown: MapUnknownOpt = None, strict: StrictOpt = None, spawn_file: SpawnFileOpt = None) -> None:
    """Report a world's problems: skipped elements and dropped plugins, spawn poses outside the
    arena or in obstacles, an arena that is not closed. Exit code 1 when it finds any. Notes (a
    <state> that moved models, simulator plugins not run) are printed too, and are no problem."""
    from ..backends.corecache import ensure_compiled
    from ..sim.worldcheck import check_world

    spec = _spec(world, config, worlds_dir=worlds_dir, models_path=models_path,
                 map_wall_height_m=map_wall_height_m, map_unknown=map_unknown, strict=strict, spawn_file=spawn_file)
    ensure_compiled()  # the check casts rays with the compiled caster
    problems = check_world(spec)
    for n in spec.notes:
        out.print(f"note: {n}", markup=False)
    for p in problems:
        out.print(f"problem: {p}", markup=False)
    if problems:
        out.print(f"{len(problems)} problem(s) in {spec.path}", markup=False)
        raise typer.Exit(1)
    out.print(f"ok: {spec.path}: {len(spec.spawn)} spawn pose(s) clear, the arena is closed", markup=False)
