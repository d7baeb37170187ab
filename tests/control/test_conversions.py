"""What ``.to()`` and its relatives may make of a controller: float32/float64 on the CPU (or a CUDA
device that is there). Anything else is refused with a typed error before a tensor changes, and a
gain or state buffer replaced by an ``nn.Parameter`` is refused with a typed error, not a KeyError."""

import pytest
import torch

from torch_nnosc.control.controllers import LagrangianController, NNFilteredController, NNObserverController
from torch_nnosc.errors import ConfigError, DeviceError, NNOSCError
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.model.targets import TaskTarget

CONTROLLERS = {
    "nn_observer": NNObserverController,
    "nn_filtered": NNFilteredController,
    "lagrangian": LagrangianController,
}


def _target(q, dtype=torch.float64):
    p, R = Kinematics(dtype=dtype).forward_kinematics(q.to(dtype))
    return TaskTarget.hold(p, R)


def _snapshot(controller) -> dict:
    """Every tensor of the controller (buffers, non-persistent ones included), with its dtype and device."""
    return {name: (t.dtype, t.device, t.clone()) for name, t in controller.named_buffers()}


def _same(before: dict, controller) -> bool:
    after = dict(controller.named_buffers())
    return set(after) == set(before) and all(
        after[k].dtype == dt and after[k].device == dev and torch.equal(after[k], v)
        for k, (dt, dev, v) in before.items()
    )


REFUSED = {
    "to-float16": (lambda c: c.to(torch.float16), ConfigError, "got torch.float16"),
    "to-dtype-keyword-bfloat16": (lambda c: c.to(dtype=torch.bfloat16), ConfigError, "got torch.bfloat16"),
    "to-int32": (lambda c: c.to(torch.int32), ConfigError, "dtype must be torch.float32 or torch.float64"),
    "to-complex128": (lambda c: c.to(torch.complex128), ConfigError, "got torch.complex128"),
    "to-an-int-tensor": (lambda c: c.to(torch.zeros(1, dtype=torch.int64)), ConfigError, "got torch.int64"),
    "half": (lambda c: c.half(), ConfigError, "got torch.float16"),
    "bfloat16": (lambda c: c.bfloat16(), ConfigError, "got torch.bfloat16"),
    "type-int32": (lambda c: c.type(torch.int32), ConfigError, "got torch.int32"),
    "type-float64-casts-the-flags": (lambda c: c.type(torch.float64), ConfigError, "torch.bool flags"),
    "to-meta": (lambda c: c.to("meta"), DeviceError, "runs on 'cpu' or 'cuda'"),
    "to-device-keyword-meta": (lambda c: c.to(device=torch.device("meta")), DeviceError, "'meta'"),
    "to-empty-on-meta": (lambda c: c.to_empty(device="meta"), DeviceError, "'meta'"),
    "to-nonsense-device": (lambda c: c.to("gpu0"), DeviceError, "not a torch device"),
    "to-a-float": (lambda c: c.to(3.5), ConfigError, "expected a dtype, a device or a tensor"),
}
if not torch.cuda.is_available():
    REFUSED["to-cuda-missing"] = (lambda c: c.to("cuda"), DeviceError, "no CUDA device")
    REFUSED["cuda-missing"] = (lambda c: c.cuda(), DeviceError, "CUDA")


@pytest.mark.parametrize("kind", list(CONTROLLERS))
@pytest.mark.parametrize("name", list(REFUSED))
def test_an_unsupported_conversion_is_refused_and_changes_nothing(kind, name, home_q):
    call, error, needle = REFUSED[name]
    controller, twin = CONTROLLERS[kind](), CONTROLLERS[kind]()
    target = _target(home_q)
    controller(home_q, target)  # some state to keep
    twin(home_q, target)
    before = _snapshot(controller)
    with pytest.raises(error) as info:
        call(controller)
    assert isinstance(info.value, NNOSCError) and needle in str(info.value), str(info.value)
    assert _same(before, controller), "a refused conversion changed the controller"
    assert controller.dtype == torch.float64 and controller.device.type == "cpu"
    torch.testing.assert_close(controller(home_q, target), twin(home_q, target), rtol=0, atol=0)


@pytest.mark.parametrize("kind", list(CONTROLLERS))
def test_float32_and_back_keep_working(kind, home_q):
    controller, reference = CONTROLLERS[kind](), CONTROLLERS[kind]()
    target = _target(home_q)
    controller.float()
    assert controller.dtype == torch.float32
    tau32 = controller(home_q.float(), _target(home_q, torch.float32))
    assert tau32.dtype == torch.float32
    controller.to(torch.float64)
    controller.reset()
    controller.load_state_dict(reference.state_dict())  # the float32 step left its own state
    assert controller.dtype == torch.float64
    torch.testing.assert_close(controller(home_q, target), reference(home_q, target))
    controller.to("cpu").double()  # a device that is there and the dtype it has are accepted
    assert controller.dtype == torch.float64


def test_a_gain_buffer_replaced_by_a_parameter_is_a_typed_error(home_q):
    controller = NNObserverController()
    target = _target(home_q)
    controller(home_q, target)
    controller.observer.l_D = torch.nn.Parameter(controller.observer.l_D.clone())
    before = {k: v.clone() for k, v in controller.state_dict().items()}
    for call in (lambda: controller(home_q, target), lambda: controller.to(torch.float32), lambda: controller.float()):
        with pytest.raises(ConfigError, match=r"VelocityObserver\.l_D was assigned an nn\.Parameter.*are buffers"):
            call()
    after = controller.state_dict()  # the Parameter is still saved under the buffer's name
    assert set(after) == set(before) and all(torch.equal(before[k], after[k]) for k in before)
    assert controller.dtype == torch.float64 and controller.observer.z.dtype == torch.float64


def test_a_state_buffer_replaced_by_a_parameter_or_deleted_is_a_typed_error(home_q):
    controller = NNFilteredController()
    target = _target(home_q)
    controller.velocity_filter.q_prev = torch.nn.Parameter(torch.zeros(1, 6, dtype=torch.float64))
    with pytest.raises(ConfigError, match=r"BackwardDifferenceFilter\.q_prev was assigned an nn\.Parameter"):
        controller(home_q, target)
    other = NNFilteredController()
    del other.velocity_filter.stages
    with pytest.raises(NNOSCError, match=r"BackwardDifferenceFilter\.stages: expected a tensor, got no buffer"):
        other(home_q, target)
