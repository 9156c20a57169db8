"""Configuration: defaults, precedence flag > file > default, one-line errors, the shipped template."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from dse_cli import config as cfgmod
from dse_cli.config import DEFAULTS, Config, load, to_toml
from dse_cli.errors import ConfigError, DseError

pytestmark = pytest.mark.usefixtures("in_tmp")


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# --- built-in defaults -------------------------------------------------------------------------
def test_builtin_defaults():
    assert DEFAULTS == Config()
    assert DEFAULTS.world == "arena_empty"
    assert DEFAULTS.layout == "isolated"
    assert DEFAULTS.num_worlds == 1 and DEFAULTS.num_bots == 1
    assert DEFAULTS.seed == -1
    assert DEFAULTS.noise is True
    assert DEFAULTS.lidar == "analytic"
    assert DEFAULTS.time_eval == 60.0 and isinstance(DEFAULTS.time_eval, float)
    assert DEFAULTS.time_cycle == 0.01
    assert DEFAULTS.time_timeout == 120.0
    assert DEFAULTS.fitness == "" and DEFAULTS.file_fitness == ""
    assert DEFAULTS.dist_collision == 0.2
    assert DEFAULTS.val_gate_bonus == 10.0 and DEFAULTS.time_gate_bonus == 60.0
    assert DEFAULTS.fitness_params == {}


def test_load_without_anything_gives_defaults(tmp_path):
    assert load() == DEFAULTS
    assert load(None, {}, cwd=tmp_path) == DEFAULTS


def test_config_is_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        DEFAULTS.num_bots = 3  # type: ignore[misc]


def test_every_key_declares_help_and_section():
    for f in dataclasses.fields(Config):
        assert f.metadata["help"], f.name
        assert f.metadata["section"] in ("general", "eval", "fitness", "evolution", "fitness_params"), f.name


# --- precedence ----------------------------------------------------------------------------------
def test_config_file_overrides_default(tmp_path):
    path = write(tmp_path / "my.toml", "time_eval = 5.0\nnum_bots = 3\n")
    cfg = load(path)
    assert cfg.time_eval == 5.0 and cfg.num_bots == 3
    assert cfg.world == DEFAULTS.world  # untouched keys keep their default


def test_flag_overrides_config_file(tmp_path):
    path = write(tmp_path / "my.toml", "time_eval = 5.0\nnum_bots = 3\n")
    cfg = load(path, {"time_eval": 7.5})
    assert cfg.time_eval == 7.5  # flag wins
    assert cfg.num_bots == 3  # file wins over default


def test_flag_overrides_default():
    assert load(None, {"world": "arena_gate"}).world == "arena_gate"


def test_none_flags_do_not_override(tmp_path):
    path = write(tmp_path / "my.toml", "time_eval = 5.0\n")
    cfg = load(path, {"time_eval": None, "world": None})
    assert cfg.time_eval == 5.0
    assert cfg.world == "arena_empty"


def test_cwd_config_toml_is_read(in_tmp):
    write(in_tmp / "config.toml", "num_bots = 4\n")
    assert load().num_bots == 4


def test_cwd_param_config_toml_is_read(tmp_path):
    other = tmp_path / "elsewhere"
    other.mkdir()
    write(other / "config.toml", "num_bots = 5\n")
    assert load(cwd=other).num_bots == 5
    assert load().num_bots == 1  # the working directory (tmp_path itself) has no config.toml


def test_cwd_config_toml_with_flag_override(in_tmp):
    write(in_tmp / "config.toml", "num_bots = 4\nseed = 3\n")
    cfg = load(None, {"num_bots": 2})
    assert cfg.num_bots == 2 and cfg.seed == 3


def test_explicit_path_wins_over_cwd_config_toml(in_tmp):
    write(in_tmp / "config.toml", "num_bots = 4\n")
    other = write(in_tmp / "other.toml", "seed = 9\n")
    cfg = load(other)
    assert cfg.seed == 9
    assert cfg.num_bots == 1  # ./config.toml is not read when a file is given


def test_int_for_float_key_is_converted():
    cfg = load(None, {"time_eval": 5})
    assert cfg.time_eval == 5.0 and isinstance(cfg.time_eval, float)


# --- unknown keys, types, ranges, choices ------------------------------------------------------------
def test_unknown_flag_key_names_key_and_nearest():
    with pytest.raises(ConfigError) as e:
        load(None, {"num_bot": 2})
    msg = str(e.value)
    assert "'num_bot'" in msg
    assert "did you mean 'num_bots'" in msg
    assert "templates/config.toml" in msg  # where every key is listed


def test_unknown_file_key_names_file_key_and_nearest(tmp_path):
    path = write(tmp_path / "c.toml", "time_evl = 3.0\n")
    with pytest.raises(ConfigError) as e:
        load(path)
    msg = str(e.value)
    assert str(path) in msg and "'time_evl'" in msg and "did you mean 'time_eval'" in msg


def test_unknown_key_far_from_any_gives_no_wrong_hint():
    with pytest.raises(ConfigError) as e:
        load(None, {"zzzzzzzz": 1})
    assert "did you mean" not in str(e.value)


def test_config_error_is_a_dse_error_with_exit_code():
    with pytest.raises(DseError) as e:
        load(None, {"num_bot": 1})
    assert e.value.exit_code == 2
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("key, value, want, got", [
    ("time_eval", "abc", "float", "str"),
    ("num_bots", True, "int", "bool"),
    ("num_bots", 1.5, "int", "float"),
    ("noise", 1, "bool", "int"),
    ("world", 5, "str", "int"),
])
def test_wrong_type_names_key_and_types(key, value, want, got):
    with pytest.raises(ConfigError) as e:
        load(None, {key: value})
    msg = str(e.value)
    assert f"{key}: expected {want}, got {got}" in msg
    assert msg.startswith("command line")


def test_wrong_type_in_file_names_file(tmp_path):
    path = write(tmp_path / "c.toml", 'time_eval = "long"\n')
    with pytest.raises(ConfigError) as e:
        load(path)
    assert str(path) in str(e.value) and "time_eval: expected float" in str(e.value)


@pytest.mark.parametrize("key, value, allowed", [
    ("num_bots", 0, "allowed 1 to 64"),
    ("num_bots", 65, "allowed 1 to 64"),
    ("num_worlds", 0, "allowed 1 to 256"),
    ("time_eval", 0.0, "allowed 0.01 to 86400 s"),
    ("time_cycle", 2.0, "allowed 0.001 to 1 s"),
    ("dist_collision", -0.1, "allowed 0 to 3.5 m"),
    ("seed", -2, "allowed -1 to"),
])
def test_out_of_range_names_allowed_range(key, value, allowed):
    with pytest.raises(ConfigError) as e:
        load(None, {key: value})
    msg = str(e.value)
    assert f"{key}: {value} is out of range" in msg
    assert allowed in msg


def test_range_bounds_are_inclusive():
    cfg = load(None, {"num_bots": 64, "time_eval": 0.01, "seed": -1})
    assert cfg.num_bots == 64 and cfg.time_eval == 0.01


def test_non_finite_float_rejected(tmp_path):
    path = write(tmp_path / "c.toml", "time_eval = inf\n")
    with pytest.raises(ConfigError, match="time_eval: must be a finite number"):
        load(path)
    path = write(tmp_path / "c.toml", "dist_collision = nan\n")
    with pytest.raises(ConfigError, match="dist_collision: must be a finite number"):
        load(path)


def test_choice_error_lists_choices_and_hint():
    with pytest.raises(ConfigError) as e:
        load(None, {"layout": "diagonal"})
    assert "layout: 'diagonal' is not one of isolated, shared" in str(e.value)
    with pytest.raises(ConfigError) as e:
        load(None, {"lidar": "pybulet"})
    assert "did you mean 'pybullet'" in str(e.value)


def test_replace_validates():
    assert DEFAULTS.replace(num_bots=3).num_bots == 3
    with pytest.raises(ConfigError, match="num_bots: 100 is out of range"):
        DEFAULTS.replace(num_bots=100)


# --- files -------------------------------------------------------------------------------------------
def test_invalid_toml_names_file(tmp_path):
    path = write(tmp_path / "broken.toml", "num_bots = \n")
    with pytest.raises(ConfigError) as e:
        load(path)
    msg = str(e.value)
    assert str(path) in msg and "not valid TOML" in msg and "line 1" in msg


def test_invalid_cwd_config_toml_names_file(in_tmp):
    write(in_tmp / "config.toml", "[[[\n")
    with pytest.raises(ConfigError, match="config.toml: not valid TOML"):
        load()


def test_missing_config_file_names_file(tmp_path):
    with pytest.raises(ConfigError, match="nothere.toml: file not found"):
        load(tmp_path / "nothere.toml")


def test_section_table_is_not_a_key(tmp_path):
    path = write(tmp_path / "c.toml", "[eval]\ntime_eval = 3.0\n")
    with pytest.raises(ConfigError, match="unknown key 'eval'"):
        load(path)


# --- [fitness_params] --------------------------------------------------------------------------------
def test_fitness_params_table_loads(tmp_path):
    path = write(tmp_path / "c.toml", '[fitness_params]\nalpha = 0.5\nname = "x"\nflag = true\nn = 3\n')
    assert load(path).fitness_params == {"alpha": 0.5, "name": "x", "flag": True, "n": 3}


def test_fitness_params_merge_file_and_flags(tmp_path):
    path = write(tmp_path / "c.toml", "[fitness_params]\na = 1\nb = 2\n")
    cfg = load(path, {"fitness_params": {"b": 3, "c": 4}})
    assert cfg.fitness_params == {"a": 1, "b": 3, "c": 4}


def test_fitness_params_default_is_not_shared():
    cfg = load(None, {"fitness_params": {"a": 1}})
    assert cfg.fitness_params == {"a": 1}
    assert DEFAULTS.fitness_params == {}
    assert Config().fitness_params == {}


def test_fitness_params_bad_value_names_param(tmp_path):
    path = write(tmp_path / "c.toml", "[fitness_params]\nweights = [1, 2]\n")
    with pytest.raises(ConfigError, match=r"fitness_params\.weights: expected a number, bool or string"):
        load(path)


def test_fitness_params_not_a_table(tmp_path):
    path = write(tmp_path / "c.toml", "fitness_params = 3\n")
    with pytest.raises(ConfigError, match="fitness_params: expected a table"):
        load(path)


# --- the plug-ins' `config`: no process-wide configuration ---------------------------------------------
def test_loading_a_config_sets_nothing_process_wide():
    """config.load returns its Config and leaves no current configuration behind: outside a plug-in that
    dse loads, `from dse_cli.config import config` is a clear ImportError, not a stale view."""
    load(None, {"time_eval": 3.0})
    assert not hasattr(cfgmod, "set_current") and not hasattr(cfgmod, "current")
    with pytest.raises(ImportError, match="plug-in module it loads"):
        from dse_cli.config import config  # noqa: F401


def test_each_plugin_module_sees_the_config_it_was_loaded_for(tmp_path):
    """Two configurations in one process: each evolver plug-in reads its own, through the documented import."""
    from dse_cli.plugins import load_evolver

    path = write(tmp_path / "evolver.py", "from dse_cli.config import config\n\nclass Evolver:\n"
                 "    def start_genome(self):\n        return config.time_eval\n\n"
                 "    def reproduce(self, genomes):\n        return genomes[0]\n")
    a = load_evolver(load(None, {"time_eval": 3.0, "file_evolver": str(path)}))
    b = load_evolver(load(None, {"time_eval": 4.0, "file_evolver": str(path)}))
    assert (a.start_genome(), b.start_genome()) == (3.0, 4.0)


def test_a_fitness_plugin_is_made_with_the_runs_config(tmp_path):
    """plugins.fitness_factory makes a plug-in with the run's Config, though its __init__ takes none, and
    whatever configuration is loaded later in the process (another run's, a tool's) does not change it."""
    from dse_cli.plugins import fitness_factory
    from dse_cli.template import load_template

    path = write(tmp_path / "fitness.py", "from dse_cli.fitness import FitnessFunction\n\n"
                 "class Mine(FitnessFunction):\n    def __init__(self):\n        super().__init__()\n"
                 "        self.k = self.declare_parameter('k', 1).value\n")
    make, _ = fitness_factory(load(None, {"file_fitness": str(path), "fitness_params": {"k": 5},
                                          "time_eval": 7.0}), load_template())
    load(None, {"fitness_params": {"k": 6}, "time_eval": 8.0})
    made = make()
    assert made.cfg.time_eval == 7.0 and made.k == 5


# --- the shipped templates/config.toml ---------------------------------------------------------------
def test_shipped_config_toml_equals_to_toml_defaults(templates_dir):
    assert (templates_dir / "config.toml").read_text() == to_toml(DEFAULTS)


def test_shipped_config_toml_loads_back_to_defaults(templates_dir):
    assert load(templates_dir / "config.toml") == DEFAULTS


def test_shipped_config_toml_lists_every_key(templates_dir):
    text = (templates_dir / "config.toml").read_text()
    for name in cfgmod.FIELDS:
        if name != "fitness_params":
            assert f"\n{name} = " in text or f"\n# {name} = (unset)" in text, name
    assert "[fitness_params]" in text


def test_to_toml_round_trips_changed_values(tmp_path):
    cfg = load(None, {"world": 'we"ird\\name', "time_eval": 2.5, "noise": False, "seed": 12,
                      "fitness_params": {"a": 1.5, "s": "x"}})
    for comments in (True, False):
        path = write(tmp_path / "rt.toml", to_toml(cfg, comments=comments))
        assert load(path) == cfg


def test_to_toml_writes_units():
    text = to_toml(DEFAULTS)
    assert "# simulated time of one evaluation [s]" in text
    assert "time_eval = 60.0" in text
