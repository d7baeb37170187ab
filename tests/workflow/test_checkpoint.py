"""Checkpoints: plain data loaded with weights_only=True, typed errors for damaged or foreign files,
atomic saves, and controllers rebuilt fresh (default) or continuing the saved run."""

import copy

import pytest
import torch

from torch_nnosc.control.controllers import NNFilteredController, NNObserverController
from torch_nnosc.errors import CheckpointError, ConfigError
from torch_nnosc.workflow.build import build_controller
from torch_nnosc.workflow.checkpoint import load_checkpoint, load_controller, load_weights_, save_checkpoint
from torch_nnosc.workflow.config import load_config
from torch_nnosc.workflow.experiment import Experiment

FAST = ["controller.compile=false", "logging.tensorboard=false", "warmup.seconds=0.5", "warmup.passes=1"]
NETS = ("M", "B", "g", "tau")


def _trained(name: str):
    cfg = load_config(name, FAST)
    exp = Experiment(cfg)
    records = exp.warmup()
    assert records[0].metrics.status == "ok"
    return cfg, exp, records


@pytest.fixture(scope="module")
def trained():
    """An observer controller after one 0.5 s warm-up pass (weights learned, observer mid-run)."""
    return _trained("nn_observer")


@pytest.fixture(scope="module")
def trained_filtered():
    return _trained("nn_filtered")


def _first_torques(controller, exp, steps=3):
    """The first torques of a run from the start pose, without resetting the controller."""
    q = exp.plant.reset(exp.q0)
    target = exp.trajectory.sample(torch.arange(steps) * 1e-3)
    out = []
    for k in range(steps):
        tau = controller(q, target.row(k, 1))
        out.append(tau)
        q = exp.plant.step(tau)
    return torch.cat(out)


def _weights(controller) -> dict:
    return {f"{x}_{t}": getattr(controller.networks.nets[t], x).clone() for t in NETS for x in "WV"}


def test_round_trip_gives_identical_weights_and_torques(tmp_path, trained):
    """weights_only=True loads the file (plain data only); the rebuilt controller has the saved weights
    and gives the same torques as the original started afresh; adapt=False freezes the weights."""
    cfg, exp, records = trained
    path = save_checkpoint(tmp_path / "last.pt", exp.controller, cfg, 0, 1, [records[0].metrics.to_dict()])
    raw = torch.load(path, weights_only=True)
    assert raw["format"] == "torch_nnosc.checkpoint" and raw["controller_type"] == "nn_observer"
    assert raw["robot"] == "puma560" and raw["batch_size"] == 1 and raw["package_version"]
    loaded, ckpt, loaded_cfg = load_controller(path, compile=False)
    assert isinstance(loaded, NNObserverController) and loaded_cfg == cfg
    for key, value in _weights(exp.controller).items():
        assert torch.equal(_weights(loaded)[key], value), key
    assert ckpt["metrics"][0]["max_pos_mm"] == records[0].metrics.max_pos_mm
    reference = copy.deepcopy(exp.controller)
    reference.reset()
    torch.testing.assert_close(_first_torques(loaded, exp), _first_torques(reference, exp), rtol=0, atol=0)
    frozen, _, _ = load_controller(path, adapt=False, compile=False)
    assert not frozen.adapt
    before = _weights(frozen)
    _first_torques(frozen, exp)
    assert all(torch.equal(before[k], v) for k, v in _weights(frozen).items())


def test_load_controller_starts_fresh_by_default_and_continues_on_request(tmp_path, trained):
    """Default: the saved weights, the observer reset (q̂ = 0, z = 0, not initialised). continue_run:
    the saved observer too, so the next call equals the original controller's next call."""
    cfg, exp, _ = trained
    saved = exp.controller
    assert bool(saved.observer.initialized.all()) and float(saved.observer.z.abs().max()) > 0
    path = save_checkpoint(tmp_path / "last.pt", saved, cfg, 0, 1)
    fresh, _, _ = load_controller(path, compile=False)
    assert not bool(fresh.observer.initialized.any())
    assert float(fresh.observer.z.abs().max()) == 0.0 and float(fresh.observer.q_hat.abs().max()) == 0.0
    for key, value in _weights(saved).items():
        assert torch.equal(_weights(fresh)[key], value), key
    cont, _, _ = load_controller(path, compile=False, continue_run=True)
    for key in ("observer.z", "observer.q_hat", "observer.initialized"):
        assert torch.equal(cont.state_dict()[key], saved.state_dict()[key]), key
    original = copy.deepcopy(saved)
    q = exp.plant.measure()
    target = exp.trajectory.sample(torch.tensor([0.5]))
    torch.testing.assert_close(cont(q.clone(), target), original(q.clone(), target), rtol=0, atol=0)


def test_the_filtered_controller_resets_its_filter_unless_continuing(tmp_path, trained_filtered):
    cfg, exp, _ = trained_filtered
    saved = exp.controller
    assert bool(saved.velocity_filter.initialized.all())
    path = save_checkpoint(tmp_path / "f.pt", saved, cfg, 0, 1)
    fresh, _, _ = load_controller(path, compile=False)
    assert isinstance(fresh, NNFilteredController)
    assert not bool(fresh.velocity_filter.initialized.any()) and float(fresh.velocity_filter.stages.abs().max()) == 0
    cont, _, _ = load_controller(path, compile=False, continue_run=True)
    for key in ("velocity_filter.q_prev", "velocity_filter.stages", "velocity_filter.initialized"):
        assert torch.equal(cont.state_dict()[key], saved.state_dict()[key]), key


def test_another_controller_type_is_refused(tmp_path, trained_filtered):
    cfg, exp, _ = trained_filtered
    path = save_checkpoint(tmp_path / "f.pt", exp.controller, cfg, 0, 1)
    with pytest.raises(CheckpointError, match="holds a 'nn_filtered' controller, expected 'nn_observer'"):
        load_controller(path, expected_type="nn_observer")
    assert isinstance(load_controller(path, expected_type="nn_filtered", compile=False)[0], NNFilteredController)


def test_truncated_corrupt_and_foreign_files_raise_a_typed_error(tmp_path, trained):
    cfg, exp, _ = trained
    good = save_checkpoint(tmp_path / "good.pt", exp.controller, cfg, 0, 1)
    data = good.read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated or corrupt"):
        load_checkpoint(tmp_path / "cut.pt")
    (tmp_path / "noise.pt").write_bytes(b"\x00not a checkpoint" * 10)
    with pytest.raises(CheckpointError, match="truncated or corrupt"):
        load_checkpoint(tmp_path / "noise.pt")
    (tmp_path / "empty.pt").write_bytes(b"")
    with pytest.raises(CheckpointError, match="truncated or corrupt"):
        load_checkpoint(tmp_path / "empty.pt")
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "absent.pt")
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path)  # a folder
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a torch_nnosc checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    torch.save([1, 2, 3], tmp_path / "list.pt")
    with pytest.raises(CheckpointError, match="not a torch_nnosc checkpoint"):
        load_checkpoint(tmp_path / "list.pt")


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda c: c.pop("state_dict"), r"checkpoint misses 'state_dict'"),
        (lambda c: c.update(pass_index="0"), r"'pass_index' must be int, found str"),
        (lambda c: c.update(batch_size=True), r"'batch_size' must be int, found bool"),
        (lambda c: c.update(format_version=1), r"checkpoint format version 1, this torch_nnosc reads version 2"),
        (
            lambda c: c["state_dict"].update({"networks.nets.g.W": [1.0]}),
            r"state 'networks\.nets\.g\.W' is not a tensor",
        ),
        (lambda c: c.update(batch_size=0), r"invalid batch_size 0"),
    ],
)
def test_a_malformed_checkpoint_names_the_field(tmp_path, trained, edit, message):
    cfg, exp, _ = trained
    path = save_checkpoint(tmp_path / "x.pt", exp.controller, cfg, 0, 1)
    ckpt = torch.load(path, weights_only=True)
    edit(ckpt)
    torch.save(ckpt, path)
    with pytest.raises(CheckpointError, match=message):
        load_checkpoint(path)


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_a_non_finite_tensor_is_refused(tmp_path, trained, value):
    cfg, exp, _ = trained
    path = save_checkpoint(tmp_path / "nan.pt", exp.controller, cfg, 0, 1)
    ckpt = torch.load(path, weights_only=True)
    ckpt["state_dict"]["networks.nets.M.W"][0, 3, 1, 2] = value
    torch.save(ckpt, path)
    with pytest.raises(CheckpointError, match=r"state 'networks\.nets\.M\.W' holds NaN or Inf"):
        load_checkpoint(path)
    with pytest.raises(CheckpointError, match="holds NaN or Inf"):
        load_controller(path)


class _Payload:
    def __reduce__(self):
        return (print, ("code ran",))


def test_nothing_executes_from_a_checkpoint(tmp_path, capsys):
    torch.save({"format": "torch_nnosc.checkpoint", "evil": _Payload()}, tmp_path / "evil.pt")
    with pytest.raises(CheckpointError, match="truncated or corrupt"):
        load_checkpoint(tmp_path / "evil.pt")
    assert "code ran" not in capsys.readouterr().out


def test_another_network_size_is_refused_with_the_mismatch(tmp_path):
    cfg = load_config("nn_observer", [*FAST, "networks.hidden=12"])
    controller = build_controller(cfg)
    path = save_checkpoint(tmp_path / "h12.pt", controller, cfg, 0, 1)
    ckpt = torch.load(path, weights_only=True)
    ckpt["config"]["networks"]["hidden"] = 10  # the saved weights no longer fit the saved config
    torch.save(ckpt, path)
    with pytest.raises(
        CheckpointError,
        match=r"networks\.nets\.M\.V has shape \(1, 13, 12\) in the checkpoint, "
        r"the controller expects \(1, 13, 10\)",
    ):
        load_controller(path)


def test_an_incompatible_saved_config_is_a_checkpoint_error(tmp_path, trained):
    cfg, exp, _ = trained
    path = save_checkpoint(tmp_path / "c.pt", exp.controller, cfg, 0, 1)
    ckpt = torch.load(path, weights_only=True)
    ckpt["config"]["warmup"]["secnds"] = 3
    torch.save(ckpt, path)
    with pytest.raises(CheckpointError, match=r"incompatible saved config: .*unknown key 'warmup\.secnds'"):
        load_controller(path)
    with pytest.raises(ConfigError, match=r"unknown key 'warmup\.pases'"):  # the caller's override: a config error
        load_controller(save_checkpoint(tmp_path / "d.pt", exp.controller, cfg, 0, 1), overrides=["warmup.pases=2"])


def test_an_interrupted_save_keeps_the_previous_checkpoint(tmp_path, trained, monkeypatch):
    cfg, exp, _ = trained
    path = save_checkpoint(tmp_path / "last.pt", exp.controller, cfg, 0, 1)
    before = path.read_bytes()

    def broken_save(obj, fh, *a, **k):
        fh.write(b"partial")
        raise KeyboardInterrupt  # e.g. Ctrl-C in the middle of writing

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, exp.controller, cfg, 1, 2)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]  # no temporary file left behind


def test_gains_follow_the_config_and_weights_the_checkpoint(tmp_path, trained):
    cfg, exp, _ = trained
    path = save_checkpoint(tmp_path / "last.pt", exp.controller, cfg, 0, 1)
    changed = load_config("nn_observer", [*FAST, "networks.g.F=123", "controller.lambda_1=25"])
    controller = build_controller(changed)
    load_weights_(controller, load_checkpoint(path))
    assert float(controller.gains["g"].F.max()) == 123.0 and float(controller.lambda_1[0, 0]) == 25.0
    assert torch.equal(controller.networks.nets["g"].W, exp.controller.networks.nets["g"].W)
    assert torch.equal(controller.observer.q_hat, exp.controller.observer.q_hat)  # run_state=True
    other = build_controller(changed)
    load_weights_(other, load_checkpoint(path), run_state=False)
    assert float(other.observer.q_hat.abs().max()) == 0.0
    assert torch.equal(other.networks.nets["g"].W, exp.controller.networks.nets["g"].W)
    reloaded, _, _ = load_controller(path, overrides=["controller.lambda_1=25"], compile=False)
    assert float(reloaded.lambda_1.max()) == 25.0


def test_a_loaded_controller_starts_near_the_gravity_load(tmp_path, trained):
    """Issue 11's case (1,412 N m on the first step before the fix): a controller loaded for a new run,
    called from rest at the start pose, commands a torque of the order of the gravity load (MuJoCo's
    qfrc_bias at rest; after a 0.5 s warm-up ĝx + τ̂x is not yet gravity, hence "of the order"),
    within the torque limits; with the saved, moving observer (continue_run) it is further off."""
    import mujoco

    cfg, exp, _ = trained
    path = save_checkpoint(tmp_path / "last.pt", exp.controller, cfg, 0, 1)
    fresh, _, _ = load_controller(path, compile=False)
    q = exp.plant.reset(exp.q0)
    target = exp.trajectory.sample(torch.zeros(1, dtype=torch.float64))
    tau = fresh(q, target)[0].numpy()
    model = exp.plant.model
    data = mujoco.MjData(model)
    data.qpos[:] = exp.q0.numpy()
    mujoco.mj_forward(model, data)
    gravity = data.qfrc_bias.copy()
    assert abs(tau - gravity).max() < abs(gravity).max()  # [N m]
    assert (abs(tau) < exp.plant.torque_limit).all()
    cont, _, _ = load_controller(path, compile=False, continue_run=True)
    tau_cont = cont(exp.plant.reset(exp.q0), target)[0].numpy()
    assert abs(tau_cont - gravity).max() > abs(tau - gravity).max()
