"""The step reads its state and gain buffers only in the layout and shape it was built for: a
re-assigned buffer is copied to a contiguous tensor of its own, or refused with a ShapeError."""

import pytest
import torch

from torch_nnosc.control.controllers import NNObserverController
from torch_nnosc.errors import ShapeError
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.model.targets import TaskTarget


def _target(q):
    p, R = Kinematics().forward_kinematics(q)
    return TaskTarget.hold(p, R)


def _column_major(t: torch.Tensor) -> torch.Tensor:
    """The same values in column-major layout (a transposed copy, transposed back)."""
    out = t.mT.contiguous().mT
    assert torch.equal(out, t) and not out.is_contiguous()
    return out


def _strided(t: torch.Tensor) -> torch.Tensor:
    """The same values every other element of a larger storage (non-contiguous in any shape)."""
    big = torch.zeros(*t.shape[:-1], 2 * t.shape[-1], dtype=t.dtype)
    big[..., ::2] = t
    out = big[..., ::2]
    assert torch.equal(out, t) and not out.is_contiguous()
    return out


def _run(controller, home_q, n=5):
    target = _target(home_q)
    return [controller(home_q + 1e-4 * k, target) for k in range(n)]


def _reassigned_gain_gives_the_same_torques(compile: bool, home_q):
    """Two robots, so that a (2, 6) gain in column-major layout is not contiguous."""
    reference = NNObserverController(compile=compile, batch_size=2)
    changed = NNObserverController(compile=compile, batch_size=2)
    home_q = home_q.expand(2, -1).clone()
    _run(reference, home_q, 2), _run(changed, home_q, 2)
    gain = changed.observer.l_D
    assert gain.shape == (2, 6)
    changed.observer.l_D = _column_major(gain)
    for a, b in zip(_run(reference, home_q), _run(changed, home_q), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert changed.observer.l_D.is_contiguous()  # copied once, then the same tensor every call
    assert changed.compiled == compile


def test_a_column_major_gain_gives_the_same_torques_eagerly(home_q):
    _reassigned_gain_gives_the_same_torques(False, home_q)


@pytest.mark.slow
def test_a_column_major_gain_gives_the_same_torques_compiled(home_q):
    """The case that changed the compiled torque by 32.6 N m when the layout was trusted."""
    _reassigned_gain_gives_the_same_torques(True, home_q)


@pytest.mark.slow
def test_a_state_dict_loaded_with_assign_gives_the_same_torques_compiled(home_q):
    reference, loaded = NNObserverController(compile=True), NNObserverController(compile=True)
    _run(reference, home_q, 3)
    state = {k: (_strided(v) if v.ndim and v.shape[-1] > 1 else v.clone()) for k, v in reference.state_dict().items()}
    loaded.load_state_dict(state, assign=True)
    for a, b in zip(_run(reference, home_q), _run(loaded, home_q), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert loaded.compiled


def test_a_buffer_of_another_shape_is_refused(home_q):
    controller = NNObserverController()
    _run(controller, home_q, 1)
    controller.observer.l_D = torch.ones(3, dtype=torch.float64)
    with pytest.raises(ShapeError, match=r"l_D: the step is built for shape \(1, 6\), got \(3,\)"):
        _run(controller, home_q, 1)


def test_a_buffer_of_another_dtype_is_refused(home_q):
    controller = NNObserverController()
    _run(controller, home_q, 1)
    controller.observer.l_D = controller.observer.l_D.float()
    with pytest.raises(ShapeError, match="l_D: the step is built for torch.float64 on cpu, got torch.float32"):
        _run(controller, home_q, 1)


def test_to_another_dtype_moves_what_the_step_is_built_for(home_q):
    """.float() is not refused, and after it a float64 buffer is (before the first call too)."""
    reference = NNObserverController(dtype=torch.float32)
    controller = NNObserverController()
    controller.float()
    torch.testing.assert_close(_run(controller, home_q.float(), 3)[-1], _run(reference, home_q.float(), 3)[-1])
    fresh = NNObserverController()
    fresh.observer.l_D = fresh.observer.l_D.float()  # before any call: refused all the same
    with pytest.raises(ShapeError, match="l_D: the step is built for torch.float64"):
        _run(fresh, home_q, 1)


def test_a_non_contiguous_tensor_put_in_through_data_is_copied(home_q):
    """``buffer.data = x`` keeps the buffer object: the per-call contiguity check still sees it."""
    reference = NNObserverController(batch_size=2)
    changed = NNObserverController(batch_size=2)
    home_q = home_q.expand(2, -1).clone()
    _run(reference, home_q, 2), _run(changed, home_q, 2)
    buffer = changed.observer.l_D
    buffer.data = _column_major(buffer.detach().clone())
    assert changed.observer.l_D is buffer and not buffer.is_contiguous()
    for a, b in zip(_run(reference, home_q), _run(changed, home_q), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert changed.observer.l_D.is_contiguous()


def test_a_float32_state_dict_loaded_with_assign_is_refused(home_q):
    controller = NNObserverController()
    _run(controller, home_q, 1)
    state = {k: v.float() if v.is_floating_point() else v for k, v in controller.state_dict().items()}
    controller.load_state_dict(state, assign=True)
    with pytest.raises(ShapeError, match="the step is built for torch.float64 on cpu, got torch.float32"):
        _run(controller, home_q, 1)
