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
