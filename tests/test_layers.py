"""The layers of dse_cli, as tests/test_lint.py holds the other house rules: every module has a layer,
no module imports (at the top or inside a function) a module of a higher layer, nothing below the
EA (evolution.py) imports pybullet, and importing dse_cli.evolution loads no physics."""

from __future__ import annotations

import ast
import dataclasses
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "dse_cli"

# lowest first; a module may import its own layer and those before it
LAYERS: list[tuple[str, set[str]]] = [
    ("base", {"errors", "records", "resources", "storage", "reading", "proctree", "ranking", "seeds",
              "ros2", "ros2.messages"}),
    ("configuration", {"config"}),
    ("models", {"genome", "genome.expr", "genome.fsm", "genome.canonical", "genome.operators", "behaviours",
                "fitness", "pareto", "plugins", "controller", "template", "runs", "runrepeat", "scaffold", "picture",
                "studystats"}),
    ("evolution", {"evolution", "selection", "outputs"}),
    ("worlds and physics", {"sim", "sim.worldspec", "sim.importers", "sim.sdf", "sim.sdfframes", "sim.sdfpaths",
                            "sim.sdfstate",
                            "sim.rosmap", "sim.meshes",
                            "sim.placement", "sim.robot", "sim.world", "sim.dynamic", "sim.bodies", "sim.lidar",
                            "sim.fidelity", "sim.worldcheck", "sim.kinematic", "sim.physics", "sim.contact",
                            "spawn", "swarm", "cycle",
                            "episode"}),
    ("assembly and worlds", {"assembly", "evaluate", "worldproc", "corecache", "raybackend", "coordinator",
                             "posteval", "run",
                             "ros2.targets", "ros2.transport", "ros2.target", "ros2.reset",
                             "ros2.serve", "ros2.bag", "ros2.robotproc"}),
    ("pictures", {"plots", "behaviour_plot", "world_plot", "report"}),
    ("studies", {"study", "studyray", "studyreport", "studyresults", "studyspec"}),
    ("commands", {"", "cli", "cli.__main__", "cli.app", "cli.evaluate", "cli.evolve", "cli.posteval", "cli.runs",
                  "cli.tools", "cli.world", "cli.study", "cli.ros2"}),
]
LAYER = {m: k for k, (_, mods) in enumerate(LAYERS) for m in mods}


def _name(path: Path) -> str:
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> tuple[set[str], set[str]]:
    """(dse_cli modules, third-party top-level packages) that `path` imports anywhere in it."""
    name = _name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    ours, theirs = set(), set()
    known = {_name(p) for p in PACKAGE.rglob("*.py")}
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = package.split(".") if package else []
            base = base[:len(base) - (node.level - 1)] if node.level > 1 else base
            target = ".".join([*base, *([node.module] if node.module else [])])
            for alias in node.names:  # `from . import swarm` imports a module; `from .x import y` a name of x
                full = f"{target}.{alias.name}".strip(".")
                ours.add(full if full in known else target)
        elif isinstance(node, ast.ImportFrom) and node.module:
            if node.module.startswith("dse_cli"):
                ours.add(node.module.removeprefix("dse_cli").strip("."))
            else:
                theirs.add(node.module.split(".")[0])
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("dse_cli"):
                    ours.add(alias.name.removeprefix("dse_cli").strip("."))
                else:
                    theirs.add(alias.name.split(".")[0])
    return ours - {name}, theirs


MODULES = {_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def test_every_module_has_a_layer():
    assert sorted(set(MODULES) - set(LAYER)) == [], "place new modules in LAYERS"
    assert sorted(set(LAYER) - set(MODULES)) == [], "LAYERS names modules that do not exist"


def test_no_module_imports_upward():
    upward = []
    for name, path in MODULES.items():
        for dep in _imports(path)[0]:
            if dep and LAYER.get(dep, -1) > LAYER[name]:  # ("" is the package: its __version__)
                upward.append(f"{name} ({LAYERS[LAYER[name]][0]}) imports {dep} ({LAYERS[LAYER[dep]][0]})")
    assert upward == []


def test_nothing_below_evolution_imports_pybullet():
    below = [m for m in MODULES if LAYER[m] <= LAYER["evolution"]]
    assert [m for m in below if "pybullet" in _imports(MODULES[m])[1]] == []
    # and the physics modules do (the test can fail)
    assert "pybullet" in _imports(MODULES["sim.world"])[1]


def test_importing_the_ea_loads_no_physics():
    code = ("import sys, dse_cli.evolution\n"
            "print([m for m in ('pybullet', 'dse_cli.episode', 'dse_cli.sim.world') if m in sys.modules])\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0 and res.stdout.strip() == "[]", res.stdout + res.stderr


def test_statuses_and_events_are_one_vocabulary():
    """Every event and status the code writes is a member of records.Event / records.Status (StrEnums
    whose values are what the files hold); no module spells one as a bare string."""
    import json
    import re

    from dse_cli.records import COUNTED, FAULT_COUNTERS, Event, StatsRow, Status

    words = "|".join([*(s.value for s in Status), *(e.value for e in Event)])
    literal = re.compile(rf"""["']event["']\s*:\s*["']|status\s*==\s*["']({words})["']"""
                         r"""|["']event["']\)\s*(==|in)\s*\(?["']""")
    spelled = [f"{name}:{n + 1}" for name, path in MODULES.items()
               for n, line in enumerate(path.read_text().splitlines()) if literal.search(line)]
    assert spelled == []
    # the original's codes, and the two ways a result can end that it counted as FAIL
    assert [s.value for s in Status] == ["WAIT", "PROG", "DONE", "FAIL", "TIMEOUT", "CRASH", "REST"]
    assert json.dumps({"event": Event.FAIL, "status": Status.DONE}) == '{"event": "fail", "status": "DONE"}'
    assert set(COUNTED.values()) <= {f.name for f in dataclasses.fields(StatsRow)}
    assert set(FAULT_COUNTERS) < set(COUNTED.values())
