"""The control step compiled ahead of time (AOTInductor) against the eager step, and the eager fallback."""

import copy
import warnings

import pytest
import torch
from torch import nn

from torch_nnosc.compiled import _aoti_internals
from torch_nnosc.compiled.kernel import Kernel
from torch_nnosc.control.controllers import NNObserverController
from torch_nnosc.errors import NonFiniteError
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.model.targets import TaskTarget
from torch_nnosc.workflow.build import build_controller, build_plant, build_trajectory
from torch_nnosc.workflow.config import load_config

pytestmark = pytest.mark.slow  # compiles kernels (AOTInductor): 20-60 s each on a cold cache

DT = 1e-3


def _compiled_and_eager(name: str):
    """The preset ``name`` twice, compiled and eager."""
    cfg = load_config(name)
    assert cfg.controller.compile and cfg.run.dtype == "float64"
    eager_cfg = copy.deepcopy(cfg)
    eager_cfg.controller.compile = False
    return cfg, build_controller(cfg), build_controller(eager_cfg)


def _rest_target(q: torch.Tensor) -> TaskTarget:
    """The tool pose at ``q``, held at rest."""
    p, R = Kinematics().forward_kinematics(q)
    z = torch.zeros(1, 6, dtype=torch.float64)
    return TaskTarget(p, R, z, z)


def _assert_same_closed_loop(cfg, compiled, eager, n: int) -> None:
    """``n`` steps of closed loop driven by the eager controller; the compiled one, fed the same
    readings, gives its torques (1e-9) at every step and ends with the same state."""
    plant = build_plant(cfg)
    traj, path = build_trajectory(cfg, eager.kinematics)
    target = traj.sample(torch.arange(n) * DT)
    q = plant.reset(path.q[0])
    compiled.reset()
    eager.reset()
    for k in range(n):
        t = target.row(k, 1)
        tau_eager = eager(q, t)
        torch.testing.assert_close(compiled(q.clone(), t), tau_eager, rtol=1e-9, atol=1e-9, msg=f"step {k}")
        q = plant.step(tau_eager)
    assert compiled.compiled and not eager.compiled
    for key, value in eager.state_dict().items():
        torch.testing.assert_close(compiled.state_dict()[key], value, rtol=1e-9, atol=1e-9, msg=key)


@pytest.mark.slow
def test_compiled_controller_gives_the_eager_torques_over_two_seconds():
    """PUMA observer preset in float64, 2 s of closed loop: the compiled controller, fed the readings
    of the plant that the eager controller drives, gives the eager torques (1e-9) at every step and
    ends with the same weights. One configuration only: its first compilation takes 20-40 s (cached
    in $TORCH_NNOSC_CACHE afterwards)."""
    cfg, compiled, eager = _compiled_and_eager("nn_observer")
    _assert_same_closed_loop(cfg, compiled, eager, 2000)
    assert float(eager.networks.weight_norms()["W_g"]) > 1.0  # the weights really adapted
    torch.testing.assert_close(compiled.last["s"], eager.last["s"], rtol=1e-9, atol=1e-9)


@pytest.mark.slow
def test_the_compiled_step_flags_non_finite_readings_and_outputs_like_the_eager_one(home_q):
    """The compiled kernel's finiteness check (a sum of x·0 per row) catches NaN and ±inf in the
    reading and a step whose weights turn non-finite, with the eager step's error, and leaves the
    state as it was. Same configuration as the test above: its cached kernel is reused."""
    _, compiled, eager = _compiled_and_eager("nn_observer")
    target = _rest_target(home_q)
    for c in (compiled, eager):
        c(home_q.clone(), target)
    assert compiled.compiled
    before = {k: v.clone() for k, v in compiled.state_dict().items()}
    for bad in (float("nan"), float("inf"), -float("inf")):
        q = home_q.clone()
        q[2] = bad
        messages = []
        for c in (compiled, eager):
            with pytest.raises(NonFiniteError, match="q_measured: non-finite") as info:
                c(q, target)
            messages.append(str(info.value))
        assert messages[0] == messages[1]
    for c in (compiled, eager):
        with torch.no_grad():
            c.networks.nets["g"].V[0, 4, 7] = float("inf")  # σ of one node is finite, its V̇ is not
        with pytest.raises(NonFiniteError, match="produced non-finite torques or state"):
            c(home_q.clone(), target)
    after = compiled.state_dict()
    for key, value in before.items():
        if key != "networks.nets.g.V":
            assert torch.equal(after[key], value), key


@pytest.mark.slow
@pytest.mark.parametrize("name", ["nn_filtered", "lagrangian"])
def test_the_other_compiled_controllers_give_the_eager_torques(name):
    """0.5 s of closed loop on the PUMA preset: the compiled filtered-velocity and Lagrangian steps
    (the latter factors the 6x6 M with the unrolled Cholesky) give the eager torques to 1e-9."""
    cfg, compiled, eager = _compiled_and_eager(name)
    _assert_same_closed_loop(cfg, compiled, eager, 500)


@pytest.mark.slow
def test_a_compiled_controllers_state_dict_saves_and_loads(tmp_path, home_q):
    """After compiled steps (at B = 1 the kernel keeps its intermediates on the stack and commits
    the new state into the buffers in place), torch.save of the state dict (float and bool buffers
    written by the kernel) works and loads back with weights_only into an eager controller, value
    for value."""
    compiled = build_controller(load_config("nn_observer"))
    target = _rest_target(home_q)
    for k in range(3):
        compiled(home_q + 1e-4 * k, target)
    assert compiled.compiled
    path = tmp_path / "state.pt"
    torch.save(compiled.state_dict(), path)
    loaded = torch.load(path, weights_only=True)
    eager = build_controller(load_config("nn_observer", ["controller.compile=false"]))
    eager.load_state_dict(loaded)
    for key, value in compiled.state_dict().items():
        assert torch.equal(eager.state_dict()[key], value), key


@pytest.mark.slow
def test_what_a_compiled_step_returns_is_not_rewritten_by_the_next_one(home_q):
    """AOTInductor returns a stack-allocated output through a thread-local tensor that the next call
    overwrites; the kernel keeps its outputs on the heap. So the torque and the ``last`` signals of
    one call keep their values through the next call, the torque holds a storage of its own, and the
    state buffers stay the same tensors, updated in place."""
    assert _aoti_internals.status()[0]  # this torch compiles small steps with stack intermediates
    compiled = build_controller(load_config("nn_observer"))
    target = _rest_target(home_q)
    tau = compiled(home_q, target)
    tau = compiled(home_q + 1e-4, target)
    assert compiled.compiled
    assert tau.untyped_storage().nbytes() == tau.numel() * tau.element_size()
    last = compiled.last
    kept_tau, kept = tau.clone(), {k: v.clone() for k, v in last.items()}
    W = compiled.networks.nets["g"].W
    W_before = W.clone()
    tau_next = compiled(home_q + 3e-4, target)
    assert not torch.equal(tau_next, kept_tau) and not torch.equal(compiled.last["s"], kept["s"])
    assert torch.equal(tau, kept_tau)
    for key, value in last.items():
        assert torch.equal(value, kept[key]), key
    assert compiled.networks.nets["g"].W is W and not torch.equal(W, W_before)


class _Unexportable(nn.Module):
    """A step that leaves torch (a numpy round trip): torch.export cannot trace it."""

    def forward(self, x, y):
        return torch.from_numpy(x.numpy() * 2.0) + y, x.sum()


def test_a_kernel_that_cannot_be_exported_warns_and_runs_eagerly(tmp_path, monkeypatch):
    """compile=True on an unexportable module: one RuntimeWarning, then the module's own outputs,
    compiled is False, and no package is left in the cache."""
    monkeypatch.setenv("TORCH_NNOSC_CACHE", str(tmp_path))
    module = _Unexportable()
    kernel = Kernel(module, "unexportable-test", compile=True)
    x, y = torch.arange(6, dtype=torch.float64).reshape(2, 3), torch.ones(2, 3, dtype=torch.float64)
    with pytest.warns(RuntimeWarning, match=r"the control step runs eagerly \(about 70x slower\): \w+"):
        out = kernel(0, x, y)
    expected = module(x, y)
    assert len(out) == 2
    for a, b in zip(out, expected, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert not kernel.compiled and kernel.failed
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the fallback warns once, not per call
        torch.testing.assert_close(kernel(1, 2 * x, y)[0], 4 * x + y, rtol=0, atol=0)
    assert not list(tmp_path.rglob("*.pt2"))
    eager = Kernel(module, "unexportable-test", compile=False)
    assert not eager.compiled
    torch.testing.assert_close(eager(0, x, y)[0], expected[0], rtol=0, atol=0)


def test_a_controller_whose_export_fails_falls_back_to_the_same_torques(tmp_path, monkeypatch, home_q):
    """A compile=True controller whose export raises (an empty cache, so it must export) warns, reports
    compiled = False and gives the eager controller's torques and state exactly."""
    monkeypatch.setenv("TORCH_NNOSC_CACHE", str(tmp_path))

    def broken_export(*args, **kwargs):
        raise RuntimeError("export is not available here")

    monkeypatch.setattr(torch.export, "export", broken_export)
    fallback = NNObserverController(compile=True)
    eager = NNObserverController(compile=False)
    home = home_q.clone()
    target = _rest_target(home)
    with pytest.warns(RuntimeWarning, match="export is not available here"):
        first = fallback(home.clone(), target)
    torch.testing.assert_close(first, eager(home.clone(), target), rtol=0, atol=0)
    for k in range(1, 30):
        q = home + 1e-4 * k  # the arm sags: the weights adapt
        torch.testing.assert_close(fallback(q.clone(), target), eager(q.clone(), target), rtol=0, atol=0)
    assert not fallback.compiled
    assert float(eager.networks.weight_norms()["W_g"]) > 0.0
    for key, value in eager.state_dict().items():
        assert torch.equal(fallback.state_dict()[key], value), key
    assert not list(tmp_path.rglob("*.pt2"))
