"""The library's boundary: constructors refuse what they cannot run with a torch_nnosc error that
names the argument (dtypes float32/float64 only, devices that are there, bools that are bools, a
robot that is a robot), instead of a bare TypeError later or a silent acceptance."""

import numpy as np
import pytest
import torch

import torch_nnosc as tn

BAD = [
    ("load_robot(None)", lambda: tn.load_robot(None), tn.ModelFileError, "model must be an embedded robot's name"),
    ("robot=3", lambda: tn.NNObserverController(3), tn.ConfigError, "robot must be a RobotDescription"),
    ("dtype int32", lambda: tn.NNObserverController(dtype=torch.int32), tn.ConfigError, "dtype must be torch.float32"),
    ("dtype float16", lambda: tn.NNFilteredController(dtype=torch.float16), tn.ConfigError, "got torch.float16"),
    ("dtype complex", lambda: tn.LagrangianController(dtype=torch.complex128), tn.ConfigError, "dtype must be"),
    ("dtype numpy", lambda: tn.NNObserverController(dtype=np.float64), tn.ConfigError, "dtype must be"),
    ("device meta", lambda: tn.NNObserverController(device="meta"), tn.DeviceError, "runs on 'cpu' or 'cuda'"),
    ("device nonsense", lambda: tn.NNObserverController(device="gpu0"), tn.DeviceError, "not a torch device"),
    ("device object", lambda: tn.NNObserverController(device=[0]), tn.DeviceError, "not a torch device"),
    ("adapt 'no'", lambda: tn.NNObserverController(adapt="no"), tn.ConfigError, "adapt must be True or False"),
    ("adapt 1", lambda: tn.NNFilteredController(adapt=1), tn.ConfigError, "adapt must be True or False, got 1"),
    ("compile 'yes'", lambda: tn.LagrangianController(compile="yes"), tn.ConfigError, "compile must be True or False"),
    ("Plant int32", lambda: tn.Plant(1, dtype=torch.int32), tn.ConfigError, "dtype must be torch.float32"),
    ("Plant meta", lambda: tn.Plant(1, device="meta"), tn.DeviceError, "runs on 'cpu' or 'cuda'"),
]
if not torch.cuda.is_available():
    BAD.append(("cuda", lambda: tn.NNObserverController(device="cuda"), tn.DeviceError, "no CUDA device"))


@pytest.mark.parametrize(("name", "call", "error", "match"), BAD, ids=[b[0] for b in BAD])
def test_refused_with_a_typed_error(name, call, error, match):
    with pytest.raises(error, match=match):
        call()


def test_the_adapt_setter_takes_bools_only():
    controller = tn.NNObserverController()
    controller.adapt = np.bool_(False)
    assert controller.adapt is False
    with pytest.raises(tn.ConfigError, match="adapt must be True or False"):
        controller.adapt = "no"
    assert controller.adapt is False


def test_a_robot_name_or_path_is_loaded(home_q):
    by_name = tn.NNObserverController("ur5e")
    assert by_name.robot.name == tn.load_robot("ur5e").name and by_name.n_dof == 6


def test_load_controller_flags_and_plant_options_are_checked(tmp_path):
    from torch_nnosc.workflow.build import build_controller
    from torch_nnosc.workflow.config import load_config

    cfg = load_config("nn_observer", ["controller.compile=false"])
    path = tn.save_checkpoint(tmp_path / "c.pt", build_controller(cfg), cfg, 0, 1)
    for kw in ({"compile": "false"}, {"adapt": "no"}, {"adapt": 2}, {"continue_run": "no"}):
        with pytest.raises(tn.ConfigError, match="must be True or False"):
            tn.load_controller(path, **kw)
    for kw in ({"friction": "no"}, {"quantize": 2.0}):
        with pytest.raises(tn.ConfigError, match="must be True or False"):
            tn.Plant(1, **kw)
    for bad in (-1, 2.5, "2", True):
        with pytest.raises(tn.ConfigError, match="nthread"):
            tn.Plant(1, nthread=bad)


def test_a_huge_batch_is_refused_before_allocating():
    with pytest.raises(tn.ConfigError, match="a controller of 100000000 robots"):
        tn.LagrangianController(batch_size=10**8)


# --- the control period and the forward-Euler products of the constructors' own gains ---------------
def _net_spec(**g):
    from torch_nnosc.control.specs import ORIENTATION_TENTH, NetworkGains, NetworkSpec

    gains = dict(NetworkSpec().gains)
    gains["g"] = NetworkGains(**{"F": 8000.0, "kappa": 1e-3, "F_rows": ORIENTATION_TENTH, **g})
    return NetworkSpec(gains=gains)


EULER = [
    ("observer dt=1", lambda: tn.NNObserverController("puma560", dt=1.0), "dt*(lD+Lambda2) = 360"),
    ("observer dt=6 ms", lambda: tn.NNObserverController(dt=6e-3), "dt*(lD+Lambda2) = 2.16"),
    (
        "observer l_D of one robot of two",
        lambda: tn.NNObserverController(batch_size=2, gains=tn.ObserverGains(l_D=[[300.0] * 6, [3000.0] * 6])),
        "dt*(lD+Lambda2) = 3.06",
    ),
    ("filtered kappa", lambda: tn.NNFilteredController(networks=_net_spec(kappa=1.0)), "dt*F*kappa[g] = 8"),
    ("observer G", lambda: tn.NNObserverController(networks=_net_spec(G=5000.0, kappa=1.0)), "dt*G*kappa[g] = 5"),
]


@pytest.mark.parametrize(("name", "call", "match"), EULER, ids=[e[0] for e in EULER])
def test_gains_that_break_forward_euler_are_refused_naming_the_product(name, call, match):
    with pytest.raises(tn.StabilityError) as info:
        call()
    text = str(info.value)
    assert match in text and "at or above 2" in text and "with dt = " in text, text


def test_products_below_the_divergence_bound_build():
    """Between 1 and 2 the config's run.stability_policy decides (it is checked where a config is read)."""
    assert tn.NNObserverController(dt=5e-3).dt == 5e-3  # dt*(lD+Lambda2) = 1.8
    tn.NNFilteredController(networks=_net_spec(kappa=0.2))  # dt*F*kappa[g] = 1.6


@pytest.mark.parametrize("dt", [0.0, -1e-3, float("nan"), float("inf"), "1ms", True, None])
@pytest.mark.parametrize("cls", ["NNObserverController", "NNFilteredController", "LagrangianController"])
def test_a_control_period_that_is_not_a_positive_number_is_refused(cls, dt):
    with pytest.raises(tn.ConfigError, match="control period dt"):
        getattr(tn, cls)(dt=dt)


# --- checkpoints whose tensors torch would fail on later, untyped ------------------------------------
def _saved(tmp_path):
    from torch_nnosc.workflow.build import build_controller
    from torch_nnosc.workflow.config import load_config

    cfg = load_config("nn_observer", ["controller.compile=false"])
    return tn.save_checkpoint(tmp_path / "c.pt", build_controller(cfg), cfg, 0, 1)


BAD_STATE = {
    "meta": (lambda t: torch.empty_like(t, device="meta"), "is on the 'meta' device"),
    "int32": (lambda t: t.to(torch.int32), "has dtype torch.int32"),
    "float16": (lambda t: t.half(), "has dtype torch.float16"),
    "complex": (lambda t: t.to(torch.complex128), "has dtype torch.complex128"),
    "sparse": (lambda t: t.to_sparse(), "sparse"),
    "quantized": (lambda t: torch.quantize_per_tensor(t.float(), 0.1, 0, torch.qint8), "is a quantized tensor"),
}


@pytest.mark.filterwarnings("ignore::UserWarning")  # torch deprecates its quantized tensors
@pytest.mark.parametrize("kind", list(BAD_STATE))
def test_a_checkpoint_tensor_torch_cannot_use_is_refused_naming_the_key(kind, tmp_path):
    from torch_nnosc.workflow.checkpoint import load_checkpoint, load_weights_

    make, needle = BAD_STATE[kind]
    path = _saved(tmp_path)
    ckpt = torch.load(path, weights_only=True)
    key = "networks.nets.g.W"
    ckpt["state_dict"][key] = make(ckpt["state_dict"][key])
    torch.save(ckpt, path)
    for call in (lambda: load_checkpoint(path), lambda: tn.load_controller(path)):
        with pytest.raises(tn.CheckpointError) as info:
            call()
        assert f"state {key!r}" in str(info.value) and needle in str(info.value), str(info.value)
    controller = tn.NNObserverController()
    before = {k: v.clone() for k, v in controller.state_dict().items()}
    with pytest.raises(tn.CheckpointError, match=needle):  # a dict that did not come through load_checkpoint
        load_weights_(controller, ckpt, "x.pt")
    assert all(torch.equal(before[k], v) for k, v in controller.state_dict().items())


def test_a_checkpoint_float_where_a_flag_is_kept_is_refused_naming_the_dtype(tmp_path):
    from torch_nnosc.workflow.checkpoint import load_weights_

    path = _saved(tmp_path)
    ckpt = torch.load(path, weights_only=True)
    ckpt["state_dict"]["observer.initialized"] = ckpt["state_dict"]["observer.initialized"].double()
    with pytest.raises(
        tn.CheckpointError, match=r"observer\.initialized has dtype torch\.float64 .* keeps torch\.bool"
    ):
        load_weights_(tn.NNObserverController(), ckpt, "x.pt")


# --- refit_output_layers ------------------------------------------------------------------------------
def _refit_args():
    gen = torch.Generator().manual_seed(0)
    return {
        "Phi_g": torch.rand(1, 50, 3, dtype=torch.float64, generator=gen),
        "Phi_tau": torch.rand(1, 50, 3, dtype=torch.float64, generator=gen),
        "Y": torch.rand(1, 50, 6, dtype=torch.float64, generator=gen),
    }


REFIT_BAD = {
    "string": ({"Y": "torques"}, tn.ShapeError, "Y must be a torch.Tensor (B, N, k), got str"),
    "numpy": ({"Phi_g": np.zeros((1, 50, 3))}, tn.ShapeError, "Phi_g must be a torch.Tensor (B, N, k), got ndarray"),
    "complex": ({"Phi_tau": torch.zeros(1, 50, 3, dtype=torch.complex128)}, tn.ShapeError, "got torch.complex128"),
    "integer": ({"Y": torch.zeros(1, 50, 6, dtype=torch.int64)}, tn.ShapeError, "Y must be torch.float32 or"),
    "bool": ({"Y": torch.zeros(1, 50, 6, dtype=torch.bool)}, tn.ShapeError, "got torch.bool"),
    "sparse": ({"Phi_g": torch.zeros(1, 50, 3, dtype=torch.float64).to_sparse()}, tn.ShapeError, "dense"),
    "meta": ({"Phi_g": torch.zeros(1, 50, 3, dtype=torch.float64, device="meta")}, tn.DeviceError, "on the CPU"),
    "constraint rows a list": ({"Phi_tau0": [[0.0]]}, tn.ShapeError, "Phi_tau0 must be a torch.Tensor"),
    "no robots": (
        {k: torch.zeros(0, 50, 3, dtype=torch.float64) for k in ("Phi_g", "Phi_tau", "Y")},
        tn.ShapeError,
        "nothing to fit",
    ),
    "no outputs": ({"Y": torch.zeros(1, 50, 0, dtype=torch.float64)}, tn.ShapeError, "nothing to fit"),
    "ridge string": ({"ridge": "small"}, tn.ConfigError, "ridge must be a number"),
    "ridge nan": ({"ridge": float("nan")}, tn.ConfigError, "ridge must be finite"),
    "weight negative": ({"constraint_weight": -1.0}, tn.ConfigError, "constraint_weight must be non-negative"),
    "cond_warning zero": ({"cond_warning": 0.0}, tn.ConfigError, "cond_warning must be positive"),
}


@pytest.mark.parametrize("name", list(REFIT_BAD))
def test_refit_output_layers_refuses_what_it_cannot_solve_with_a_typed_error(name):
    from torch_nnosc.workflow.identify import refit_output_layers

    change, error, needle = REFIT_BAD[name]
    args = {**_refit_args(), **change}
    with pytest.raises(error) as info:
        refit_output_layers(**args)
    assert needle in str(info.value), str(info.value)


def test_refit_output_layers_takes_float32_as_before():
    from torch_nnosc.workflow.identify import refit_output_layers

    args = {k: v.float() for k, v in _refit_args().items()}
    W_g, W_tau, report = refit_output_layers(**args, ridge=1e-3)
    assert W_g.dtype == torch.float32 and W_tau.shape == (1, 3, 6) and report.rows == 50
