"""Typed, strict configuration: presets, the controller tagged union, per-robot gains, strict YAML,
overrides and the forward-Euler checks."""

import math
from pathlib import Path

import pytest
import torch
import yaml
from conftest import REPO

from torch_nnosc.control.specs import stability_products
from torch_nnosc.errors import ConfigError, StabilityError
from torch_nnosc.workflow.config import (
    PRESETS,
    ROBOTS,
    ExperimentConfig,
    FilteredControllerConfig,
    LagrangianControllerConfig,
    ObserverControllerConfig,
    PerRobot,
    apply_overrides,
    config_from_dict,
    config_to_dict,
    load_config,
    preset_path,
    resolve_gain,
)

CONFIGS = REPO / "configs"
CLASSES = {
    "nn_observer": ObserverControllerConfig,
    "nn_filtered": FilteredControllerConfig,
    "lagrangian": LagrangianControllerConfig,
}


def _write(tmp_path, text: str, name: str = "c.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# --- presets ----------------------------------------------------------------------------------------
def test_observer_preset_lists_every_key_and_equals_the_defaults():
    """configs/puma560/nn_observer.yaml spells out every key, with exactly the built-in defaults."""
    data = yaml.safe_load((CONFIGS / "puma560" / "nn_observer.yaml").read_text())
    assert data == config_to_dict(ExperimentConfig())


def test_every_robot_has_the_three_presets():
    assert set(ROBOTS) == {"puma560", "ur5e", "panda", "fr3"} and set(PRESETS) == set(CLASSES)
    assert {p.parent.name + "/" + p.stem for p in CONFIGS.glob("*/*.yaml")} == {
        f"{r}/{n}" for r in ROBOTS for n in PRESETS
    }


@pytest.mark.parametrize("robot", ["puma560", "ur5e", "panda", "fr3"])
@pytest.mark.parametrize("name", PRESETS)
def test_every_preset_of_every_robot_loads(name, robot):
    """From the repository file, by name with robot=, as "robot/name", and from the installed
    package: the same validated config, of the right controller class and robot."""
    path = CONFIGS / robot / f"{name}.yaml"
    from_repo = load_config(path)
    assert from_repo == load_config(name, robot=robot) == load_config(f"{robot}/{name}")
    assert isinstance(from_repo.controller, CLASSES[name]) and from_repo.controller.type == name
    assert from_repo.robot.model == robot
    assert preset_path(name, robot).read_text() == path.read_text()
    assert config_from_dict(config_to_dict(from_repo)) == from_repo  # plain data round trip


def test_no_file_gives_the_defaults():
    assert load_config(None) == ExperimentConfig()
    assert load_config(None, robot="ur5e") == load_config("nn_observer", robot="ur5e")


def test_a_missing_file_and_an_unknown_preset_are_named(tmp_path):
    with pytest.raises(ConfigError, match="config file not found: .*nope.yaml"):
        load_config(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="config file not found: pid .*presets: nn_observer"):
        load_config("pid")


# --- the controller section: a tagged union ---------------------------------------------------------
@pytest.mark.parametrize(
    "kind, key, owners",
    [
        ("nn_filtered", "lambda_1", "'nn_observer'"),
        ("nn_observer", "Kp", "'lagrangian'"),
        ("nn_observer", "filter_cutoff_hz", "'nn_filtered' and 'lagrangian'"),
        ("lagrangian", "adapt", "'nn_observer' and 'nn_filtered'"),
        ("lagrangian", "lam", "'nn_filtered'"),
    ],
)
def test_a_key_of_another_controller_names_its_owner(kind, key, owners):
    with pytest.raises(ConfigError, match=rf"controller\.{key} belongs to the {owners} controller, not '{kind}'"):
        config_from_dict({"controller": {"type": kind, key: 1.0}})


def test_the_type_picks_the_keys_and_the_defaults():
    """Each type gets its own dataclass and defaults; an unknown key or type is refused; changing the
    type of a preset that holds the other type's keys names them."""
    cfg = config_from_dict({"controller": {"type": "lagrangian", "Kp": 400.0}})
    assert isinstance(cfg.controller, LagrangianControllerConfig) and cfg.controller.Kp == 400.0
    assert cfg.controller.Kv == LagrangianControllerConfig().Kv
    assert isinstance(config_from_dict({"controller": {"type": "nn_filtered"}}).controller, FilteredControllerConfig)
    with pytest.raises(ConfigError, match=r"unknown key 'controller\.bogus'"):
        config_from_dict({"controller": {"type": "lagrangian", "bogus": 1}})
    with pytest.raises(
        ConfigError,
        match=r"controller\.type: must be one of 'nn_observer', 'nn_filtered', "
        r"'lagrangian', got 'pid'",
    ):
        config_from_dict({"controller": {"type": "pid"}})
    with pytest.raises(
        ConfigError,
        match=r"nn_observer\.yaml with --set controller\.type=lagrangian: "
        r"controller\.lambda_1 belongs to the 'nn_observer' controller",
    ):
        load_config("nn_observer", ["controller.type=lagrangian"])
    with pytest.raises(ConfigError, match=r"controller\.lam belongs to the 'nn_filtered' controller, not 'lagrangian'"):
        load_config("lagrangian", ["controller.lam=3"])


# --- key errors ---------------------------------------------------------------------------------------
def test_unknown_key_names_the_key_and_the_file(tmp_path):
    path = _write(tmp_path, "warmup:\n  passes: 2\n  secnds: 10\n", "bad.yaml")
    with pytest.raises(ConfigError, match=r"bad\.yaml: unknown key 'warmup\.secnds'"):
        load_config(path)


@pytest.mark.parametrize(
    "data, message",
    [
        ({"warmup": {"passes": "two"}}, r"warmup\.passes: expected an integer, got 'two'"),
        ({"warmup": {"passes": [1]}}, r"warmup\.passes: expected an integer, got \[1\]"),
        ({"run": {"batch_size": True}}, r"run\.batch_size: expected an integer, got True"),
        ({"plant": {"friction": "yes"}}, r"plant\.friction: expected true or false"),
        ({"warmup": 3}, r"warmup: expected a mapping, got int"),
        ({"trajectory": {"center_offset": {"a": 1}}}, r"trajectory\.center_offset: expected a list, got dict"),
        ({"name": 3}, r"name: expected a string, got 3"),
        ({"controller": {"lambda_2": "fast"}}, r"controller\.lambda_2: expected a number or a list or a mapping"),
        ({"controller": 7}, r"controller: expected a mapping, got int"),
    ],
)
def test_wrong_types_name_the_key(data, message):
    with pytest.raises(ConfigError, match=message):
        config_from_dict(data)


def test_non_positive_gain_names_the_key():
    with pytest.raises(ConfigError, match=r"controller\.lambda_1: must be positive"):
        config_from_dict({"controller": {"lambda_1": [30, 30, -1, 10, 10, 10]}})
    with pytest.raises(ConfigError, match=r"networks\.g\.F: must be positive"):
        config_from_dict({"networks": {"g": {"F": 0}}})
    with pytest.raises(ConfigError, match=r"controller\.l_D: needs one value or six"):
        config_from_dict({"controller": {"l_D": [1, 2]}})


# --- strict YAML ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "text, message",
    [
        ("warmup:\n  passes: 2\n  passes: 3\n", r"not valid YAML \(line 3, column 3: duplicate key 'passes'\)"),
        (
            "warmup:\n  passes: 2\nwarmup:\n  seconds: 3\n",
            r"not valid YAML \(line 3, column 1: duplicate key 'warmup'\)",
        ),
        (
            "base: &b\n  passes: 2\nwarmup: *b\n",
            r"not valid YAML \(line 3, column 9: aliases \(\*name\) are not allowed",
        ),
        ("", r"the config file is empty"),
        ("  \n\n", r"the config file is empty"),
        ("[1, 2]\n", r"the top level must be a mapping of keys, got list"),
        ("warmup:\n  seconds: .inf\n", r"warmup\.seconds: must be finite, got inf"),
        (
            "controller:\n  lambda_1: [30, .nan, 30, 10, 10, 10]\n",
            r"controller\.lambda_1\[1\]: must be finite, got nan",
        ),
        ("controller: {lambda_2: -.inf}\n", r"controller\.lambda_2: must be finite, got -inf"),
        ("networks:\n  g: {F: .NaN}\n", r"networks\.g\.F: must be finite"),
        ("warmup: [1, 2\n", r"not valid YAML"),
        ("plant:\n  payload_mass: heavy\n", r"plant\.payload_mass: expected a number, got 'heavy'"),
    ],
)
def test_strict_yaml_names_the_file_and_the_key(tmp_path, text, message):
    path = _write(tmp_path, text, "strict.yaml")
    with pytest.raises(ConfigError, match=r"strict\.yaml: " + message):
        load_config(path)


def test_an_unreadable_config_is_a_config_error(tmp_path):
    path = tmp_path / "binary.yaml"
    path.write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(ConfigError, match=r"binary\.yaml: cannot read the config file"):
        load_config(path)


# --- per-robot gains ---------------------------------------------------------------------------------------
def test_per_robot_gains_give_one_value_per_robot():
    """{per_robot: [...]} with scalars and six-vectors becomes (B, 6) tensors in the specs; a plain
    value stays as is."""
    cfg = config_from_dict(
        {
            "controller": {
                "lambda_1": {"per_robot": [30, [20, 20, 20, 5, 5, 5], 40]},
                "l_D": {"per_robot": [300, 250, 350]},
            },
            "networks": {"g": {"F": {"per_robot": [8000, 4000, 2000]}}},
            "run": {"batch_size": 3},
        }
    )
    g = cfg.observer_gains()
    assert torch.equal(g.lambda_1, torch.tensor([[30.0] * 6, [20, 20, 20, 5, 5, 5], [40.0] * 6], dtype=torch.float64))
    assert torch.equal(g.l_D, torch.tensor([[300.0] * 6, [250.0] * 6, [350.0] * 6], dtype=torch.float64))
    assert g.lambda_2 == 60.0
    assert torch.equal(
        torch.as_tensor(cfg.network_spec().gains["g"].F), torch.tensor([8000.0, 4000.0, 2000.0], dtype=torch.float64)
    )
    assert resolve_gain(25.0, 3, "x") == 25.0


def test_a_spread_gain_is_seeded_and_within_its_range():
    """{value, spread, seed}: each robot's value lies in [v/(1+s), v(1+s)], the same for the same seed
    and different for another, one factor per robot for all six axes."""
    base = [30.0, 30.0, 30.0, 10.0, 10.0, 10.0]
    gain = PerRobot(value=base, spread=0.5, seed=1)
    a = resolve_gain(gain, 64, "lambda_1", 6)
    assert a.shape == (64, 6)
    ratio = a / torch.tensor(base, dtype=torch.float64)
    assert bool(((ratio >= 1 / 1.5) & (ratio <= 1.5)).all())
    assert torch.allclose(ratio, ratio[:, :1].expand(64, 6))
    assert float(ratio.std()) > 0.05  # spread, not one value
    assert torch.equal(a, resolve_gain(PerRobot(value=base, spread=0.5, seed=1), 64, "lambda_1", 6))
    assert not torch.equal(a, resolve_gain(PerRobot(value=base, spread=0.5, seed=2), 64, "lambda_1", 6))
    cfg = config_from_dict(
        {"controller": {"lambda_2": {"value": 60, "spread": 0.2, "seed": 3}}, "run": {"batch_size": 4}}
    )
    lam2 = cfg.observer_gains().lambda_2
    assert lam2.shape == (4, 6) and bool(((lam2 >= 50.0 - 1e-9) & (lam2 <= 72.0 + 1e-9)).all())


@pytest.mark.parametrize(
    "gain, batch, message",
    [
        ({"per_robot": [30, 20]}, 3, r"controller\.lambda_1: per_robot has 2 values, run\.batch_size is 3"),
        ({"per_robot": [30, 20, -1]}, 3, r"controller\.lambda_1: must be positive"),
        ({"per_robot": [30, [1, 2], 3]}, 3, r"controller\.lambda_1: needs one value or six"),
        ({"per_robot": [30, 20, 3], "value": 3}, 3, r"controller\.lambda_1: give per_robot, or value with spread"),
        ({"value": 3}, 3, r"controller\.lambda_1: a per-robot gain needs per_robot, or value and spread"),
        ({"value": 3, "spread": 0.5, "bogus": 1}, 3, r"unknown key 'controller\.lambda_1\.bogus'"),
        ({"per_robot": [30, 30, 30]}, 1, r"controller\.lambda_1: per_robot has 3 values, run\.batch_size is 1"),
    ],
)
def test_bad_per_robot_gains_name_the_key(gain, batch, message):
    with pytest.raises(ConfigError, match=message):
        config_from_dict({"controller": {"lambda_1": gain}, "run": {"batch_size": batch}})


def test_per_robot_gains_from_yaml_and_overrides(tmp_path):
    path = _write(tmp_path, "controller:\n  l_D:\n    per_robot: [300, 200]\nrun:\n  batch_size: 2\n")
    assert torch.equal(load_config(path).observer_gains().l_D[:, 0], torch.tensor([300.0, 200.0], dtype=torch.float64))
    cfg = load_config("nn_filtered", ["run.batch_size=2", "controller.lam={per_robot: [10, 20]}"])
    assert cfg.filtered_gains().lam.shape == (2, 6)


def test_the_worst_robot_decides_the_stability_check():
    """dt·(lD + Λ2) is checked for every robot: one robot at lD = 1100 is refused."""
    with pytest.raises(StabilityError, match=r"dt\*\(lD\+Lambda2\) = 1\.16"):
        config_from_dict({"controller": {"l_D": {"per_robot": [300, 300, 1100]}}, "run": {"batch_size": 3}})


# --- stability products, overrides, partial sections ---------------------------------------------------
def test_forward_euler_products_are_checked_on_load():
    """The products against dt·(lD + Λ2) and dt·F·max(F_rows)·κ computed here from the preset values."""
    cfg = ExperimentConfig()
    products = stability_products(cfg.plant.control_period, cfg.network_spec(), cfg.observer_gains())
    assert all(v < 1 for v in products.values())
    c, n = cfg.controller, cfg.networks
    assert products["dt*(lD+Lambda2)"] == pytest.approx(cfg.plant.control_period * (c.l_D + c.lambda_2))
    assert products["dt*F*kappa[g]"] == pytest.approx(cfg.plant.control_period * n.g.F * max(n.g.F_rows) * n.kappa)
    assert products["dt*F*kappa[M]"] == pytest.approx(cfg.plant.control_period * n.M.F * n.M.kappa)
    with pytest.raises(
        StabilityError,
        match=r"x\.yaml: forward-Euler products at or above 1: "
        r"dt\*\(lD\+Lambda2\) = 1\.16",
    ):
        config_from_dict({"controller": {"l_D": 1100.0}}, source="x.yaml")
    with pytest.raises(StabilityError, match=r"dt\*F\*kappa\[g\]"):
        config_from_dict({"networks": {"kappa": 1.0}})
    with pytest.warns(RuntimeWarning):
        config_from_dict({"networks": {"kappa": 1.0}, "run": {"stability_policy": "warn"}})


def test_dotted_overrides():
    cfg = load_config(
        "nn_observer",
        [
            "warmup.passes=3",
            "warmup.seconds=10",
            "controller.lambda_1=25",
            "networks.M.F_rows=[1, 1, 1, 0.2, 0.2, 0.2]",
            "run.dtype=float32",
        ],
    )
    assert cfg.warmup.passes == 3 and cfg.warmup.seconds == 10.0
    assert cfg.controller.lambda_1 == 25.0
    assert cfg.networks.M.F_rows == [1, 1, 1, 0.2, 0.2, 0.2]
    assert cfg.run.dtype == "float32"
    with pytest.raises(ConfigError, match="unknown key 'warmup.pases'"):
        load_config(None, ["warmup.pases=3"])
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        apply_overrides({}, ["warmup.passes"])
    with pytest.raises(ConfigError, match=r"empty key"):
        apply_overrides({}, ["warmup..passes=3"])
    with pytest.raises(ConfigError, match=r"warmup\.passes: 'warmup' is not a section"):
        apply_overrides({"warmup": 3}, ["warmup.passes=3"])
    with pytest.raises(ConfigError, match=r"--set: warmup\.passes: cannot parse value"):
        apply_overrides({}, ["warmup.passes=[1, 2"])


def test_the_robot_argument_overrides_the_files_robot(tmp_path):
    path = _write(tmp_path, "robot:\n  model: puma560\n")
    assert load_config(path, robot="panda").robot.model == "panda"
    assert (
        load_config("lagrangian", robot="ur5e").controller
        == load_config(CONFIGS / "ur5e" / "lagrangian.yaml").controller
    )


def test_a_partial_section_keeps_its_own_defaults():
    """networks.M's defaults are not TermConfig's class defaults: a partial override keeps them."""
    default_M = ExperimentConfig().networks.M
    cfg = config_from_dict({"networks": {"M": {"F": 55.0}}})
    assert cfg.networks.M.F == 55.0
    assert cfg.networks.M.F_rows == default_M.F_rows and cfg.networks.M.kappa == default_M.kappa
    assert cfg.networks.B == ExperimentConfig().networks.B
    overridden = load_config("nn_filtered", ["networks.B.F=7"])
    assert overridden.networks.B.F == 7.0 and overridden.networks.B.kappa == 1.0  # preset value kept
    assert overridden.networks.B.F_cols == default_M.F_cols


def test_validation_refuses_values_no_run_could_use():
    for data, message in [
        ({"controller": {"type": "nn_filtered", "filter_cutoff_hz": 600.0}}, r"below the Nyquist frequency 500 Hz"),
        ({"warmup": {"seconds": 0.005}}, r"warmup\.seconds: .* too short"),
        ({"name": "a/b"}, r"name: must be a plain folder name"),
        ({"run": {"device": "tpu"}}, r"run\.device"),
        ({"networks": {"g": {"F_cols": [1, 1, 1, 1, 1, 1]}}}, r"networks\.g\.F_cols: applies to the matrix networks"),
    ]:
        with pytest.raises(ConfigError, match=message):
            config_from_dict(data)
    assert math.isfinite(config_from_dict({"warmup": {"seconds": 0.2}}).warmup.seconds)
