"""The layers of dse_cli, as tests/test_lint.py holds the other house rules: every module has a layer,
no module imports (at the top or inside a function) a module of a higher layer, nothing below the
EA (evolution/ea.py) imports pybullet, and importing dse_cli.evolution.ea loads no physics."""

from __future__ import annotations

import ast
import dataclasses
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "dse_cli"

# lowest first; a module may import its own layer and those before it. The layers are the data path of
# ARCHITECTURE.md: the EA never reaches a world; a backend (local processes, Ray actors, ROS 2 robots) sits
# below the coordinator that schedules over it; the targets' loader is ros2/'s
LAYERS: list[tuple[str, set[str]]] = [
    ("base", {"errors", "records", "resources", "storage", "reading", "proctree", "evolution.ranking", "seeds",
              "version", "limits", "ros2", "ros2.messages", "evolution", "episodes", "backends", "run", "pictures"}),
    ("configuration", {"config"}),
    ("models", {"genome", "genome.expr", "genome.fsm", "genome.canonical", "genome.operators", "behaviours",
                "fitness", "swarmfitness", "evolution.pareto", "plugins", "episodes.controller", "template",
                "run.runs", "study.runrepeat", "cli.scaffold", "pictures.picture", "study", "study.stats",
                "sim.robot"}),
    ("evolution", {"evolution.selection", "evolution.ea", "run.outputs"}),
    ("world model and files", {"sim", "sim.worldmodel", "sim.sdfframes", "sim.sdfpaths",
                               "sim.sdfstate", "sim.meshes", "sim.bodies", "sim.rosmap", "sim.sdf", "sim.importers",
                               "sim.placement", "sim.worldspec"}),
    ("physics", {"sim.kinematic", "sim.contact", "sim.lidar", "sim.world", "sim.dynamic", "sim.physics",
                 "sim.fidelity", "sim.worldcheck"}),
    ("episodes", {"episodes.setup", "episodes.cycle", "episodes.spawn", "episodes.swarm", "episodes.episode",
                  "episodes.assembly"}),
    ("world processes", {"backends.corecache", "backends.worldproc"}),
    ("coordinator backends", {"backends.local", "backends.ray", "ros2.targets", "ros2.transport", "ros2.reset",
                              "ros2.target", "ros2.robotproc", "ros2.bag"}),
    ("coordinator", {"backends.coordinator"}),
    ("runs", {"run.evaluate", "run.posteval", "run.evolve", "ros2.serve"}),
    ("pictures", {"pictures.plots", "pictures.curves", "pictures.behaviour_plot", "pictures.behaviour_anim",
                  "pictures.world_plot", "pictures.representative", "pictures.report"}),
    ("studies", {"study.jobs", "study.onray", "study.report", "study.results", "study.spec"}),
    ("commands", {"", "cli", "cli.__main__", "cli.app", "cli.evaluate", "cli.evolve", "cli.export", "cli.posteval",
                  "cli.runs", "cli.tools", "cli.world", "cli.study", "cli.ros2"}),
]
LAYER = {m: k for k, (_, mods) in enumerate(LAYERS) for m in mods}


def _name(path: Path) -> str:
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, in_functions: bool = True) -> tuple[set[str], set[str]]:
    """(dse_cli modules, third-party top-level packages) that `path` imports anywhere in it (with
    `in_functions` False: only at module level, `if TYPE_CHECKING:` blocks included)."""
    name = _name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    ours, theirs = set(), set()
    known = {_name(p) for p in PACKAGE.rglob("*.py")}
    for node in _import_nodes(ast.parse(path.read_text()), in_functions):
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


def _import_nodes(tree: ast.AST, in_functions: bool) -> list[ast.Import | ast.ImportFrom]:
    found: list[ast.Import | ast.ImportFrom] = []

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                found.append(child)
            elif in_functions or not isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                visit(child)

    visit(tree)
    return found


MODULES = {_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _graph(in_functions: bool) -> dict[str, set[str]]:
    return {name: {d for d in _imports(path, in_functions)[0] if d in MODULES} for name, path in MODULES.items()}


def _reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    """Every module `start` imports, directly or through others (itself only if a circle leads back)."""
    seen: set[str] = set()
    todo = list(graph[start])
    while todo:
        v = todo.pop()
        if v not in seen:
            seen.add(v)
            todo.extend(graph[v])
    return seen


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles of `graph`: its strongly connected components of more than one module (the
    modules that reach each other)."""
    reach = {v: _reachable(graph, v) for v in graph}
    circles = {frozenset({v} | {w for w in reach[v] if v in reach[w]}) for v in graph if v in reach[v]}
    return sorted(sorted(c) for c in circles)


def test_no_import_circles():
    """Zero circles among dse_cli's modules, counting module-level imports (with TYPE_CHECKING ones) and,
    separately, every import (those inside functions too, which only hide a circle: it is still one)."""
    assert _cycles(_graph(in_functions=False)) == []
    assert _cycles(_graph(in_functions=True)) == []
    # the finder finds one: a back edge from the bottom to the top closes a circle through every layer between
    looped = {**_graph(True), "errors": {"cli"}}
    assert any({"errors", "cli", "config"} <= set(c) for c in _cycles(looped))


def test_nothing_is_handed_upward(tmp_path, monkeypatch):
    """No module sets the coordinator's state from outside (run.py once flipped coordinator.use_robots), and
    run.execute hands the CLI's on_end a function that simulates on the run's worlds, not the live coordinator."""
    flipped = [f"{name}:{node.lineno}" for name, path in MODULES.items() if name != "coordinator"
               for node in ast.walk(ast.parse(path.read_text())) if isinstance(node, (ast.Assign, ast.AugAssign))
               for t in (node.targets if isinstance(node, ast.Assign) else [node.target])
               if isinstance(t, ast.Attribute) and isinstance(t.value, ast.Name) and t.value.id == "coordinator"]
    assert flipped == []

    from dse_cli import config as cfgmod
    from dse_cli.backends import coordinator
    from dse_cli.records import DONE, EvalResult
    from dse_cli.run import evolve as run

    class Worlds(coordinator.Coordinator):  # the real class's methods, with evaluations made up (no processes)
        def __init__(self, cfg, **_):
            self.cfg, self.counters, self.calls = cfg, {"retries": 0, "restarts": 0, "timeouts": 0}, []

        def _evaluate(self, requests):
            self.calls.append(self._use_robots)
            return [EvalResult(r.uid, r.index, DONE, 1.0) for r in requests]

        def describe(self):
            return {"backend": "test"}

        def close(self, drain=False):
            pass

    monkeypatch.setattr(coordinator, "Coordinator", Worlds)
    cfg = cfgmod.load(None, {"seed": 3, "num_population": 4, "num_generations": 0, "num_post_eval": 0},
                      cwd=Path("/nonexistent"))
    given = []
    run.execute(run.plan(cfg, tmp_path / "run"), on_end=given.append)
    [evaluate] = given
    assert not isinstance(evaluate, coordinator.Coordinator) and callable(evaluate)
    assert getattr(evaluate, "__self__", None).__class__ is coordinator.Simulated
    evaluate([])  # the report's simulations: on the PyBullet worlds only
    assert evaluate.__self__._coordinator.calls[-1] is False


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
    code = ("import sys, dse_cli.evolution.ea\n"
            "print([m for m in ('pybullet', 'dse_cli.episodes.episode', 'dse_cli.sim.world') if m in sys.modules])\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0 and res.stdout.strip() == "[]", res.stdout + res.stderr


def test_the_coordinator_side_of_a_run_imports_no_numba():
    """`dse evolve`'s own process prepares, schedules, writes and reports but never steps a world: in dse's
    own worlds it does without Numba's import (0.3 s of CPU per run; the report records the best on the
    run's worlds; an imported world's open-arena probe needs the compiled caster)."""
    code = ("import sys, dse_cli.cli.evolve, dse_cli.run.evolve, dse_cli.run.evaluate, dse_cli.pictures.report, "
            "dse_cli.backends.coordinator, dse_cli.episodes.assembly, dse_cli.pictures.behaviour_plot\n"
            "from pathlib import Path\n"
            "from dse_cli import config\n"
            "from dse_cli.cli.app import print_world_warnings\n"
            "cfg = config.load(None, {'world': 'arena_gate'}, cwd=Path('/nonexistent'))\n"
            "prep = dse_cli.episodes.assembly.prepare(cfg)\n"
            "print_world_warnings(prep.world)\n"
            "print([m for m in ('numba', 'dse_cli.episodes.episode', 'dse_cli.sim.kinematic') if m in sys.modules])\n")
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


def test_no_module_imports_another_modules_private_names():
    """A name with a leading underscore is its module's own (issue 28: `from ..run import _lock` and the
    like made private helpers an interface nobody owned); `from .bodies import quat as _quat` is fine."""
    found = []
    for name, path in MODULES.items():
        for node in _import_nodes(ast.parse(path.read_text()), True):
            ours = isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("dse_cli"))
            if ours:
                found += [f"{name}: from {'.' * node.level}{node.module or ''} import {a.name}"
                          for a in node.names if a.name.startswith("_") and a.name != "__version__"]
    assert not found, found
