"""Plug-ins and data files a user writes: fitness plug-ins, behaviour sets, the genome template."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from dse_cli import config as cfgmod
from dse_cli.behaviours import Behaviour, load_behaviour_set
from dse_cli.errors import ConfigError, PluginError
from dse_cli.fitness import BUILTINS, Driver, FitnessFunction, Gate, LaserScan
from dse_cli.plugins import discover, fitness_factory
from dse_cli.template import load_template

pytestmark = pytest.mark.usefixtures("in_tmp")

IMPORT = "from dse_cli.fitness import FitnessFunction\n"


@pytest.fixture
def tmpl():
    return load_template()


def factory(tmpl, **flags):
    """fitness_factory with a config loaded from flags (as the CLI does)."""
    return fitness_factory(cfgmod.load(None, flags), tmpl)


def plugin(tmp_path: Path, text: str, name: str = "plug.py") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def plugin_error(tmpl, path: Path, fitness: str | None = None) -> str:
    with pytest.raises(PluginError) as e:
        factory(tmpl, file_fitness=str(path), fitness=fitness)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def ranges(n: int = 360, fill: float = np.inf, **at: float) -> np.ndarray:
    r = np.full(n, fill)
    for k, v in at.items():
        r[int(k.removeprefix("at_"))] = v
    return r


# --- the shipped fitness template --------------------------------------------------------------------
def test_template_fitness_loads_via_factory(tmpl, templates_dir):
    path = templates_dir / "fitness.py"
    cls, source = factory(tmpl, file_fitness=str(path))
    assert cls.__name__ == "MyFitnessFunction"
    assert issubclass(cls.cls, FitnessFunction) and cls().cfg is not None
    assert source == f"MyFitnessFunction from {path}"


def test_template_fitness_loads_by_name(tmpl, templates_dir):
    cls, _ = factory(tmpl, file_fitness=str(templates_dir / "fitness.py"), fitness="MyFitnessFunction")
    assert cls.__name__ == "MyFitnessFunction"


def test_template_fitness_class_works(tmpl, templates_dir):
    cls, _ = factory(tmpl, file_fitness=str(templates_dir / "fitness.py"))
    ff = cls()
    assert ff.name == "my_fitness_function"
    assert ff.params["time_cycle"] == 0.1
    ff.reset()
    assert ff.fitness == 0.0 and ff.collision is False
    ff.running = True
    ff.fitness_updater()
    ff.fitness_updater()
    assert ff.fitness == 2
    ff.scan_handler(SimpleNamespace(ranges=[np.inf, 0.0, 0.5, 3.0]))  # 0.0 is "too close to measure"
    assert ff.collision is False
    ff.scan_handler(SimpleNamespace(ranges=[1.0, 0.15, np.inf]))
    assert ff.collision is True
    ff.fitness_updater()
    assert ff.fitness == 2  # no increment while colliding
    ff.reset()
    assert ff.fitness == 0.0 and ff.collision is False
    ff.fitness_updater()
    assert ff.fitness == 1


def test_template_fitness_ignores_scans_when_not_running(tmpl, templates_dir):
    cls, _ = factory(tmpl, file_fitness=str(templates_dir / "fitness.py"))
    ff = cls()
    ff.running = False
    ff.scan_handler(SimpleNamespace(ranges=[0.15]))
    assert ff.collision is False


def test_template_fitness_reads_fitness_params(tmpl, templates_dir):
    cls, _ = factory(tmpl, file_fitness=str(templates_dir / "fitness.py"), fitness_params={"time_cycle": 0.02})
    assert cls().params["time_cycle"] == 0.02


def test_default_plugin_is_cwd_fitness_py(tmpl, in_tmp, templates_dir):
    shutil.copy(templates_dir / "fitness.py", in_tmp / "fitness.py")
    cfg, found = discover(cfgmod.load(None, {"fitness": "MyFitnessFunction"}))
    cls, source = fitness_factory(cfg, tmpl)
    where = str((in_tmp / "fitness.py").resolve())
    assert cls.__name__ == "MyFitnessFunction" and source == f"MyFitnessFunction from {where}"
    assert found == {"file_fitness": "./fitness.py, found in the working directory"}


def test_one_rule_finds_both_plugins_in_the_working_directory(tmpl, in_tmp, templates_dir):
    """./evolver.py and ./fitness.py are used alike when their key is empty; a key naming another file
    wins, and so does a built-in fitness chosen by name; nothing is found where there is nothing."""
    assert discover(cfgmod.load(None, {})) == (cfgmod.load(None, {}), {})
    for name in ("evolver.py", "fitness.py"):
        shutil.copy(templates_dir / name, in_tmp / name)
    cfg, found = discover(cfgmod.load(None, {}))
    assert cfg.file_evolver == str(in_tmp.resolve() / "evolver.py")
    assert cfg.file_fitness == str(in_tmp.resolve() / "fitness.py")
    assert set(found) == {"file_evolver", "file_fitness"}
    assert fitness_factory(cfg, tmpl)[0].__name__ == "MyFitnessFunction"  # its one class, no name needed
    cfg, found = discover(cfgmod.load(None, {"fitness": "gate", "file_evolver": str(templates_dir / "evolver.py")}))
    assert found == {} and cfg.file_fitness == "" and cfg.file_evolver == str(templates_dir / "evolver.py")
    assert fitness_factory(cfg, tmpl)[0].cls is Gate


def test_the_evolve_header_names_every_plugin_and_its_origin(in_tmp):
    from typer.testing import CliRunner

    from dse_cli.cli import app

    assert CliRunner().invoke(app, ["init", "."]).exit_code == 0
    res = CliRunner().invoke(app, ["evolve", "--dry-run", "--file-start-genome", "test_candidate.json"])
    assert res.exit_code == 0, res.output
    text = " ".join(res.output.split())
    here = str(in_tmp.resolve())
    assert f"fitness MyFitnessFunction from {here}/fitness.py (./fitness.py, found in the working directory)" in text
    assert f"evolver Evolver from {here}/evolver.py (./evolver.py, found in the working directory)" in text
    assert f"template {here}/fsm_template.json (the config file)" in text
    assert f"start genome {here}/test_candidate.json (--file-start-genome)" in text


# --- built-ins -------------------------------------------------------------------------------------------
def test_builtin_fitness_by_default(tmpl):
    assert tmpl.fitness == "driver"
    cls, source = factory(tmpl)
    assert cls.cls is Driver and source == "built-in 'driver'"
    cls, source = factory(tmpl, fitness="gate")
    assert cls.cls is Gate and source == "built-in 'gate'"
    assert set(BUILTINS) == {"driver", "gate", "coverage"}


def test_unknown_fitness_without_plugin(tmpl):
    with pytest.raises(ConfigError) as e:
        factory(tmpl, fitness="drivr")
    msg = str(e.value)
    assert "'drivr' is not a built-in fitness" in msg and "did you mean 'driver'" in msg
    assert "--fitness-file" in msg


def test_driver_counts_collision_time():
    cfgmod.load(None, {"time_cycle": 0.01, "dist_collision": 0.2})
    d = Driver()
    d.running = True
    scan = LaserScan(ranges(at_5=0.15), 0.0, 6.27, 0.0175, 0.12, 3.5, 0.2)
    d.scan_handler(scan)
    assert d.lidar_collision
    d.fitness_updater()
    d.fitness_updater()
    assert d.t_collision == pytest.approx(0.02) and d.fitness == pytest.approx(-0.02)
    d.scan_handler(LaserScan(ranges(at_5=0.0), 0.0, 6.27, 0.0175, 0.12, 3.5, 0.2))  # too close: not valid
    assert not d.lidar_collision


# --- plug-in errors --------------------------------------------------------------------------------------
def test_missing_plugin_file(tmpl, tmp_path):
    msg = plugin_error(tmpl, tmp_path / "nothere.py")
    assert "fitness plug-in" in msg and "nothere.py not found" in msg


def test_syntax_error_has_file_and_line(tmpl, tmp_path):
    path = plugin(tmp_path, IMPORT + "\n\ndef broken(:\n    pass\n")
    msg = plugin_error(tmpl, path)
    assert f"{path}:4: syntax error" in msg


def test_exception_at_import_has_file_and_line(tmpl, tmp_path):
    path = plugin(tmp_path, IMPORT + "x = 1\nraise RuntimeError('boom')\n")
    msg = plugin_error(tmpl, path)
    assert f"{path}:3: RuntimeError while loading the fitness plug-in: boom" in msg


def test_exception_in_function_at_import_points_at_raising_line(tmpl, tmp_path):
    path = plugin(tmp_path, IMPORT + "def f():\n    return 1 / 0\n\n\nvalue = f()\n")
    msg = plugin_error(tmpl, path)
    assert f"{path}:3: ZeroDivisionError" in msg


def test_exception_at_import_relative_path_has_line(tmpl, in_tmp):
    plugin(in_tmp, IMPORT + "x = 1\nraise RuntimeError('boom')\n", name="rel_boom.py")
    msg = plugin_error(tmpl, Path("rel_boom.py"))
    assert "rel_boom.py:3: RuntimeError" in msg


def test_no_fitness_subclass(tmpl, tmp_path):
    path = plugin(tmp_path, IMPORT + "class NotAFitness:\n    pass\n")
    msg = plugin_error(tmpl, path)
    assert str(path) in msg and "no class derived from dse_cli.fitness.FitnessFunction" in msg
    assert "define one" in msg


def test_imported_base_class_does_not_count(tmpl, tmp_path):
    path = plugin(tmp_path, "from dse_cli.fitness import Driver, FitnessFunction\n")
    assert "no class derived from" in plugin_error(tmpl, path)


def test_two_subclasses_without_a_name(tmpl, tmp_path):
    path = plugin(tmp_path, IMPORT + "class A(FitnessFunction):\n    pass\n\n\nclass B(FitnessFunction):\n    pass\n")
    msg = plugin_error(tmpl, path)
    assert "2 classes (A, B)" in msg and "--fitness NAME" in msg


def test_two_subclasses_with_a_name(tmpl, tmp_path):
    path = plugin(tmp_path, IMPORT + "class A(FitnessFunction):\n    pass\n\n\nclass B(FitnessFunction):\n    pass\n")
    cls, _ = factory(tmpl, file_fitness=str(path), fitness="B")
    assert cls.__name__ == "B"


def test_subclass_of_builtin_is_found(tmpl, tmp_path):
    path = plugin(tmp_path, "from dse_cli.fitness import Driver\n\n\nclass MyDriver(Driver):\n    pass\n")
    cls, _ = factory(tmpl, file_fitness=str(path))
    assert cls.__name__ == "MyDriver" and issubclass(cls.cls, Driver)


def test_named_class_not_found_with_hint(tmpl, tmp_path):
    path = plugin(tmp_path, IMPORT + "class MyFitness(FitnessFunction):\n    pass\n")
    msg = plugin_error(tmpl, path, fitness="MyFitnes")
    assert "no class 'MyFitnes'" in msg and "did you mean 'MyFitness'" in msg
    assert "fitness classes here: MyFitness" in msg


def test_named_class_not_a_fitness_function(tmpl, tmp_path):
    path = plugin(tmp_path, IMPORT + "class Plain:\n    pass\n")
    msg = plugin_error(tmpl, path, fitness="Plain")
    assert "class Plain does not derive from dse_cli.fitness.FitnessFunction" in msg


def test_constructor_exception_is_a_plugin_error(tmpl, tmp_path):
    path = plugin(tmp_path, IMPORT + "class F(FitnessFunction):\n    def __init__(self):\n"
                  "        super().__init__()\n        raise ValueError('no')\n")
    assert "F() raised ValueError: no" in plugin_error(tmpl, path)


# --- declare_parameter ------------------------------------------------------------------------------------
PARAM_PLUGIN = IMPORT + (
    "class P(FitnessFunction):\n"
    "    def __init__(self):\n"
    "        super().__init__('p')\n"
    "        self.k = self.declare_parameter('k', 1.5).value\n"
    "        self.n = self.declare_parameter('n', 3).value\n"
    "        self.on = self.declare_parameter('on', False).value\n"
)


def test_declare_parameter_defaults(tmpl, tmp_path):
    cls, _ = factory(tmpl, file_fitness=str(plugin(tmp_path, PARAM_PLUGIN)))
    p = cls()
    assert (p.k, p.n, p.on) == (1.5, 3, False)


def test_declare_parameter_reads_fitness_params(tmpl, tmp_path):
    path = plugin(tmp_path, PARAM_PLUGIN)
    (tmp_path / "c.toml").write_text("[fitness_params]\nk = 2\nn = 7\non = true\n")
    cls, _ = fitness_factory(cfgmod.load(tmp_path / "c.toml", {"file_fitness": str(path)}), tmpl)
    p = cls()
    assert p.k == 2.0 and isinstance(p.k, float)  # an int for a float default is converted
    assert (p.n, p.on) == (7, True)


@pytest.mark.parametrize("params, bad", [({"k": "fast"}, "k"), ({"n": 2.5}, "n"), ({"on": 1}, "on"),
                                         ({"n": True}, "n")])
def test_declare_parameter_rejects_wrong_type(tmpl, tmp_path, params, bad):
    path = plugin(tmp_path, PARAM_PLUGIN)
    with pytest.raises(ConfigError) as e:
        factory(tmpl, file_fitness=str(path), fitness_params=params)
    assert f"fitness_params.{bad}: expected" in str(e.value)


def test_declare_parameter_directly():
    ff = FitnessFunction(cfg=cfgmod.load(None, {"fitness_params": {"alpha": 0.3}}))
    param = ff.declare_parameter("alpha", 0.1)
    assert (param.name, param.value) == ("alpha", 0.3)
    assert ff.declare_parameter("beta", "x").value == "x"


# --- behaviour sets ----------------------------------------------------------------------------------------
def test_basic_4_behaviours(templates_dir):
    bs = load_behaviour_set("basic_4")
    assert bs.name == "basic_4" and bs.path == templates_dir / "behaviours" / "basic_4.toml"
    assert bs.names == ("forward", "backward", "left", "right")
    want = {"forward": (0.2, 0.0, 0, 0.25), "backward": (-0.2, 0.0, 180, 0.25),
            "left": (0.0, 0.4, 0, 0.0), "right": (0.0, -0.4, 0, 0.0)}
    for name, (v, w, idx, dist) in want.items():
        b = bs.get(name)
        assert (b.vel_linear, b.vel_angular, b.index_obstacle, b.dist_obstacle) == (v, w, idx, dist), name
        assert b.num_obstacle_med == 3


def test_unknown_behaviour_in_set():
    bs = load_behaviour_set("basic_4")
    with pytest.raises(ConfigError) as e:
        bs.get("forwrd")
    assert "did you mean 'forward'" in str(e.value) and "known: forward, backward, left, right" in str(e.value)


def test_obstacle_indices_wrap_around():
    bs = load_behaviour_set("basic_4")
    assert bs.get("forward").indices(360).tolist() == [359, 0, 1]
    assert bs.get("backward").indices(360).tolist() == [179, 180, 181]
    assert Behaviour("b", 0.1, 0.0, 0, 0.25, 4).indices(360).tolist() == [358, 359, 0, 1]


def test_sees_obstacle_median_of_three():
    fwd = load_behaviour_set("basic_4").get("forward")
    idx = fwd.indices(360)
    assert not fwd.sees_obstacle(ranges(), idx)  # inf is far
    assert not fwd.sees_obstacle(ranges(at_0=0.1), idx)  # one close reading is outvoted by the median
    assert fwd.sees_obstacle(ranges(at_359=0.1, at_0=0.2), idx)  # median 0.2 < 0.25
    assert fwd.sees_obstacle(ranges(at_0=0.24, at_1=0.24, at_359=0.24), idx)
    assert not fwd.sees_obstacle(ranges(at_0=0.25, at_1=0.25, at_359=0.25), idx)  # strictly below
    assert not fwd.sees_obstacle(ranges(at_180=0.0, at_179=0.0, at_181=0.0), idx)  # behind: not checked


def test_too_close_zero_counts_as_close():
    fwd = load_behaviour_set("basic_4").get("forward")
    idx = fwd.indices(360)
    assert fwd.sees_obstacle(ranges(at_0=0.0, at_1=0.0), idx)
    assert fwd.sees_obstacle(ranges(at_359=0.0, at_0=0.1, at_1=np.inf), idx)


def test_backward_checks_behind():
    back = load_behaviour_set("basic_4").get("backward")
    idx = back.indices(360)
    assert back.sees_obstacle(ranges(at_179=0.1, at_180=0.1), idx)
    assert not back.sees_obstacle(ranges(at_0=0.1, at_1=0.1, at_359=0.1), idx)


def test_dist_obstacle_zero_disables_check():
    bs = load_behaviour_set("basic_4")
    for name in ("left", "right"):
        b = bs.get(name)
        assert not b.sees_obstacle(np.zeros(360), b.indices(360))


BSET = 'format = "dse-behaviours"\nversion = 1\n'


def bad_bset(tmp_path: Path, text: str) -> str:
    path = tmp_path / "b.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_behaviour_set(str(path))
    msg = str(e.value)
    assert str(path) in msg and "\n" not in msg
    return msg


def test_user_behaviour_set(tmp_path):
    (tmp_path / "mine.toml").write_text(BSET + "dist_obstacle = 0.4\n[behaviours.creep]\nvel_linear = 0.05\n"
                                        "[behaviours.spin]\nvel_angular = 2.0\nnum_obstacle_med = 5\n")
    bs = load_behaviour_set("mine.toml", relative_to=tmp_path)
    assert bs.names == ("creep", "spin")
    creep, spin = bs.behaviours
    assert (creep.vel_linear, creep.vel_angular, creep.dist_obstacle, creep.num_obstacle_med) == (0.05, 0.0, 0.4, 3)
    assert (spin.vel_angular, spin.num_obstacle_med) == (2.0, 5)


@pytest.mark.parametrize("text, expect", [
    ('format = "x"\nversion = 1\n[behaviours.a]\n', 'expected format = "dse-behaviours" and version = 1'),
    ('format = "dse-behaviours"\nversion = 2\n[behaviours.a]\n', "version = 1"),
    (BSET, "behaviours: expected at least one [behaviours.NAME] table"),
    (BSET + "behaviours = 3\n", "behaviours: expected at least one"),
    (BSET + "dist_obstacl = 0.3\n[behaviours.a]\n", "dist_obstacl: unknown key (did you mean 'dist_obstacle'?)"),
    (BSET + "[behaviours.a]\nvel_linar = 0.1\n", "behaviours.a.vel_linar: unknown key (did you mean 'vel_linear'?)"),
    (BSET + "[behaviours.a]\nvel_linear = 0.3\n", "behaviours.a.vel_linear: expected a number from -0.22 to 0.22"),
    (BSET + '[behaviours.a]\nvel_angular = "left"\n', "behaviours.a.vel_angular: expected a number"),
    (BSET + "[behaviours.a]\nindex_obstacle = 360\n",
     "behaviours.a.index_obstacle: expected a whole number from 0 to 359"),
    (BSET + "[behaviours.a]\ndist_obstacle = true\n", "behaviours.a.dist_obstacle: expected a number"),
    (BSET + "dist_obstacle = 9.0\n[behaviours.a]\n", "dist_obstacle: expected a number from 0 to 3.5"),
    (BSET + "[behaviours]\na = 1\n", "behaviours.a: expected a table"),
    ("[[[", "not valid TOML"),
])
def test_bad_behaviour_set(tmp_path, text, expect):
    assert expect in bad_bset(tmp_path, text)


def test_non_integer_index_obstacle_rejected(tmp_path):
    msg = bad_bset(tmp_path, BSET + "[behaviours.a]\nindex_obstacle = 10.7\n")
    assert "behaviours.a.index_obstacle" in msg


def test_unknown_behaviour_set_name():
    with pytest.raises(ConfigError) as e:
        load_behaviour_set("basic_5")
    assert "behaviour set 'basic_5' not found" in str(e.value) and "did you mean 'basic_4'" in str(e.value)
    with pytest.raises(ConfigError, match="behaviour set file .*nope.toml not found"):
        load_behaviour_set("nope.toml")


# --- the genome template ----------------------------------------------------------------------------------
def test_shipped_template(templates_dir):
    t = load_template()
    assert t.path == templates_dir / "fsm_template.json"
    assert len(t.sha256) == 64
    assert t.fitness == "driver"
    assert t.behaviours.name == "basic_4"
    assert t.spec.behaviours == ("forward", "backward", "left", "right")
    assert t.spec.behaviour_set == "basic_4"
    assert set(t.spec.variables) == {"front", "back", "left", "right", "min", "time_state"}
    assert t.spec.variables["front"] == (0.12, 3.5) and t.spec.variables["time_state"] == (0.0, 10.0)
    assert (t.spec.max_transitions, t.spec.max_transitions_same, t.num_transitions_creation) == (10, 10, 4)
    assert t.spec.enable_long_bool is False


def write_template(tmp_path: Path, templates_dir: Path, **changes) -> Path:
    data = json.loads((templates_dir / "fsm_template.json").read_text())
    data.update(changes)
    path = tmp_path / "tmpl.json"
    path.write_text(json.dumps(data))
    return path


def bad_template(path: Path) -> str:
    with pytest.raises(ConfigError) as e:
        load_template(path)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def test_user_template_with_own_behaviour_set(tmp_path, templates_dir):
    (tmp_path / "mine.toml").write_text(BSET + "[behaviours.go]\nvel_linear = 0.1\n[behaviours.stop]\n")
    path = write_template(tmp_path, templates_dir, behaviour_set="mine.toml", fitness="gate",
                          variables={"front": [0.0, 2.0]}, max_transitions=3, num_transitions_creation=2)
    t = load_template(path)
    assert t.behaviours.names == ("go", "stop") and t.fitness == "gate"
    assert t.spec.variables == {"front": (0.0, 2.0)}
    assert (t.spec.max_transitions, t.num_transitions_creation) == (3, 2)


@pytest.mark.parametrize("changes, expect", [
    ({"variables": {"fron": [0, 1]}}, "variables.fron: unknown variable (did you mean 'front'?); known: front"),
    ({"variables": {"front": [1.0, 0.5]}}, "variables.front: expected [low, high] with low < high"),
    ({"variables": {"front": [1.0, 1.0]}}, "variables.front: expected [low, high]"),
    ({"variables": {"front": [0.0]}}, "variables.front: expected [low, high]"),
    ({"variables": {"front": [0.0, True]}}, "variables.front: expected [low, high]"),
    ({"variables": {"front": "0..1"}}, "variables.front: expected [low, high]"),
    ({"variables": {}}, "variables: expected an object of name: [low, high]"),
    ({"format": "dse-fsm"}, 'expected "format": "dse-fsm-template" and "version": 1'),
    ({"version": 2}, '"version": 1'),
    ({"variabels": {}}, "variabels: unknown key (did you mean 'variables'?)"),
    ({"max_transitions": 0}, "max_transitions: expected a whole number from 1 to 1000, got 0"),
    ({"num_transitions_creation": 11}, "num_transitions_creation: expected a whole number from 0 to 10"),
    ({"max_transitions_same": 2.5}, "max_transitions_same: expected a whole number"),
    ({"enable_long_bool": 1}, "enable_long_bool: expected true or false"),
    ({"fitness": ""}, "fitness: expected the name of a fitness function"),
])
def test_bad_template(tmp_path, templates_dir, changes, expect):
    path = write_template(tmp_path, templates_dir, **changes)
    msg = bad_template(path)
    assert str(path) in msg and expect in msg


def test_template_not_json_or_missing(tmp_path):
    (tmp_path / "t.json").write_text("{")
    assert "not a readable JSON genome template" in bad_template(tmp_path / "t.json")
    assert f"genome template {tmp_path / 'none.json'} not found" in bad_template(tmp_path / "none.json")


def test_template_unknown_behaviour_set_has_hint(tmp_path, templates_dir):
    msg = bad_template(write_template(tmp_path, templates_dir, behaviour_set="basic_5"))
    assert "behaviour set 'basic_5' not found" in msg and "did you mean 'basic_4'" in msg


def test_template_unknown_behaviour_set_names_file_and_key(tmp_path, templates_dir):
    path = write_template(tmp_path, templates_dir, behaviour_set="basic_5")
    msg = bad_template(path)
    assert str(path) in msg and "behaviour_set" in msg


def test_template_non_finite_bounds_rejected(tmp_path):
    path = tmp_path / "t.json"
    path.write_text('{"format": "dse-fsm-template", "version": 1, "variables": {"front": [NaN, 1.0]}}')
    assert "variables.front" in bad_template(path)


def test_a_run_loads_its_fitness_plugin_once(in_tmp):
    """assembly.prepare loads and checks the plug-in; the EA is given that class, not a second load."""
    import sys

    from dse_cli.run import evolve as run

    path = plugin(in_tmp, IMPORT + "made = []\n\nclass Counted(FitnessFunction):\n"
                  "    OBJECTIVES = {'steps': 'max', 'idle': 'min'}\n\n"
                  "    def __init__(self):\n        super().__init__('counted')\n        made.append(1)\n")
    cfg = cfgmod.load(None, {"file_fitness": str(path), "objectives": "steps,idle", "hv_reference": "0,1",
                             "num_population": 2, "seed": 1})
    p = run.plan(cfg, in_tmp / "r")
    module = next(m for n, m in sys.modules.items() if n.startswith("dse_plugin_fitness_") and
                  getattr(m, "__file__", "") == str(path))
    assert module.made == [1]  # instantiated once, to check it, in this process
    assert p.evolution.objectives is not None and p.evolution.objectives.names == ("steps", "idle")


@pytest.mark.sim
def test_a_plugin_that_imports_scipy_loads_in_a_fresh_world_process(tmp_path):
    """Every process that loads the core skips Numba's BLAS probe (kinematic._numba_arrays_without_blas_probe);
    a plug-in's own scipy imports must still work in a world process."""
    import subprocess
    import sys

    path = plugin(tmp_path, "from scipy.spatial import cKDTree\nimport scipy.linalg\n"
                            "from dse_cli.fitness import Driver\nclass Tree(Driver):\n    pass\n")
    code = ("import sys\nfrom dse_cli import config as cfgmod\nfrom dse_cli.backends.coordinator import config_data\n"
            "from dse_cli.backends.worldproc import open_world\n"
            f"cfg = cfgmod.load(None, {{'file_fitness': {str(path)!r}, 'world': 'arena_empty'}})\n"
            "runner = open_world(config_data(cfg), 'test')\n"
            "import numba.np.arraymath as a\n"  # loaded by open_world: was its probe skipped?
            "print(type(runner).__name__, a._HAVE_BLAS, 'scipy.spatial' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["Runner", "False", "True"], out.stdout


def test_a_plugin_s_traceback_shows_its_frames_not_those_of_dse_in_any_package(tmp_path):
    """plugin_traceback hides every frame of dse_cli (the fitness in dse_cli/, the episode runner in
    dse_cli/episodes/), not only those of the runner's own folder, and keeps the plug-in's."""
    import dse_cli
    from dse_cli.episodes.episode import plugin_traceback

    plugin = {}
    exec(compile("def fitness_updater():\n    raise ValueError('bad')\n", str(tmp_path / "fit.py"), "exec"), plugin)
    ours: dict = {"call": plugin["fitness_updater"]}
    exec(compile("def step():\n    call()\n", str(Path(dse_cli.__file__).parent / "fitness.py"), "exec"), ours)
    try:
        ours["step"]()
    except ValueError as exc:
        tb = plugin_traceback(exc)
    assert "fit.py" in tb and "ValueError: bad" in tb
    assert "dse_cli" not in tb, tb
