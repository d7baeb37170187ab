"""The three task-space controllers: NN with velocity observer, NN with filtered velocity, and the
model-based Lagrangian baseline.

All three share one call shape and see only what an encoder-only robot gives:

    tau = controller(q_measured, target)      # q: (B, n) [rad], target: TaskTarget -> tau: (B, n) [N m]
    controller.reset()                        # new run: observer / filter state, not the weights

None of them receives the plant's true velocity, its friction or its payload. The NN
controllers adapt their weights every call while ``controller.adapt`` is true (default).
``.train()`` and ``.eval()`` do not change that: adaptation is the controller's online law, not
a training phase (a deployed controller keeps adapting after ``.eval()``); freeze the weights with
``controller.adapt = False``. No gradient is recorded either way: the laws are explicit tensor
code, and the step runs under ``torch.no_grad()``.

Each call runs one pure *step function* of tensors — state and gains in, torques, new state and
signals out — and its flags: a non-finite reading, a target ``R`` that is not a rotation, a
Jacobian near a singularity, a non-finite torque or state. The same call then commits the new state
into the state buffers in place, but only if no robot was flagged (or, for a batch run with
``hold_failed_rows``, in the robots that were not). ``forward`` then raises for a flag —
:class:`~torch_nnosc.errors.NonFiniteError` for a non-finite reading, torque or state,
:class:`~torch_nnosc.errors.ShapeError` for a target ``R`` that is not a rotation,
:class:`~torch_nnosc.errors.SingularityError` near a singularity — and in every case the weights
and the observer are left as they were. The constructors default to ``compile=False``: the step
runs eagerly (about 2.5 ms per call at B = 1).
With ``compile=True`` the first call compiles the step ahead of time (AOTInductor, see
:mod:`torch_nnosc.compiled.kernel`; 20-60 s the first time a configuration runs on a machine,
then loaded from the cache in well under a second) and later calls take tens of µs; the
configs' ``controller.compile`` (default true) does the same for ``nnosc`` and
:func:`~torch_nnosc.workflow.checkpoint.load_controller`. Both compute the same torques.
:attr:`~TaskSpaceController.last` keeps the step's signals for logging and tests.

Every gain may differ per robot (a leading batch dimension, see :mod:`torch_nnosc.control.specs`).

Redundant arms (n > 6): where the paper writes ``J⁻¹`` the NN controllers use the damped
pseudo-inverse ``J⁺`` and add a posture term ``(I − J⁺J) τ₀`` with ``τ₀ = Kp (q_home − q) − Kv q̇_f``
on filtered joint velocity — the *kinematic* null-space projector, since their model is unknown.
The Lagrangian baseline knows M(q) and uses the dynamically consistent one, ``I − Jᵀ J̄ᵀ`` with
``J̄ = M⁻¹ Jᵀ Mx`` (Khatib 1987).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Self, TypeGuard, cast

import torch
from torch import nn

from torch_nnosc._checks import (
    ROTATION_TOLERANCE,
    TensorLike,
    as_batch,
    check_bool,
    check_device,
    check_dtype,
    check_memory,
    finite_number,
    gain_tensor,
    positive_int,
    rotation_defect,
    rotation_problem,
)
from torch_nnosc.choices import BoundMode, ControllerType, InitMode
from torch_nnosc.compiled.kernel import Kernel
from torch_nnosc.control.filters import BackwardDifferenceFilter, filter_step
from torch_nnosc.control.laws import AdaptationGains, euler_step, filtered_laws_eq124_131, observer_laws_eq71_78
from torch_nnosc.control.networks import NETWORKS, TermNetworks, TermOutputs, network_forward, network_inputs
from torch_nnosc.control.observer import (
    VelocityObserver,
    joint_velocity_eq112,
    observer_advance_eq32,
    observer_initialise,
    observer_velocity_eq31,
)
from torch_nnosc.control.specs import (
    FilteredGains,
    FilterSpec,
    LagrangianGains,
    NetworkSpec,
    NullSpaceGains,
    ObserverGains,
    check_stability,
    stability_products,
)
from torch_nnosc.errors import (
    ConfigError,
    DeviceError,
    NNOSCError,
    NonFiniteError,
    ShapeError,
    SingularityError,
    StabilityError,
)
from torch_nnosc.model.dynamics import RigidBodyDynamics
from torch_nnosc.model.kinematics import Kinematics, jacobian_dot_from_jacobian, pose_error_tensor
from torch_nnosc.model.linalg import jacobian_inverse_tensor, spd_inverse
from torch_nnosc.model.robot import RobotDescription, load_robot
from torch_nnosc.model.targets import TaskTarget

__all__ = ["TaskSpaceController", "NNObserverController", "NNFilteredController", "LagrangianController"]

_NET_GAINS = ("F", "G", "kappa", "W_bound", "V_bound")
_FLAG_INPUT, _FLAG_SINGULAR, _FLAG_OUTPUT, _FLAG_ROTATION = 1, 2, 4, 8
# the forward-Euler products (dt * gain) at or above which a discrete law diverges; the config's
# stricter bound (1: monotone, run.stability_policy) is checked where a config is read
_EULER_LIMIT = 2.0


@dataclass(frozen=True)
class _Static:
    """What a step function depends on besides its tensors: baked into a compiled kernel."""

    kind: str
    n: int
    dt: float
    min_singular_value: float
    damping: float  # λ of J⁺ (0 for a square arm)
    redundant: bool
    adapt: bool = True
    slope: float = 1.0
    task_velocity_scale: float = 0.25
    joint_velocity_scale: float = 0.5
    bound_mode: BoundMode = "stop"
    gravity: bool = True  # the model-based step adds g(q) (False where the robot adds it itself)


# --- the step functions (pure) --------------------------------------------------------------------
def _flags(
    sigma: torch.Tensor, eps: float, inputs: Sequence[torch.Tensor], outputs: Sequence[torch.Tensor]
) -> torch.Tensor:
    """``(B,)`` int: 1 non-finite input, 2 ``σ̲ < ε``, 4 non-finite output (bits combined; 8, a target
    ``R`` that is not a rotation, is added by :class:`_StepModule`)."""

    def finite(tensors: Sequence[torch.Tensor]) -> torch.Tensor:
        # x·0 is 0 for a finite x and NaN for ±inf or NaN, so one sum per row holds the verdict of
        # all its entries: a multiply and an add per entry, where isfinite().all() costs mask
        # conversions (the check reads every output, the new weights included)
        total: torch.Tensor | None = None
        for t in tensors:
            row = (t.reshape(t.shape[0], -1) * 0.0).sum(dim=1)
            total = row if total is None else total + row
        assert total is not None  # the step always checks some tensors
        return torch.isfinite(total)

    B = sigma.shape[0]
    bad_in = (~finite(inputs)).expand(B).to(torch.int32)
    return (
        bad_in * _FLAG_INPUT
        + (sigma < eps).to(torch.int32) * _FLAG_SINGULAR
        + (~finite(outputs)).to(torch.int32) * _FLAG_OUTPUT
    )


def _null_space_torque(
    J: torch.Tensor,
    J_inv: torch.Tensor,
    q: torch.Tensor,
    qd_f: torch.Tensor,
    Kp: torch.Tensor,
    Kv: torch.Tensor,
    q_home: torch.Tensor,
) -> torch.Tensor:
    """Kinematic null-space posture torque ``(I − J⁺J)(Kp (q_home − q) − Kv q̇_f) (B, n)``."""
    tau0 = Kp * (q_home - q) - Kv * qd_f
    return tau0 - (J_inv @ (J @ tau0.unsqueeze(-1))).squeeze(-1)  # I − J⁺J = I − Jᵀ J⁺ᵀ (symmetric)


def _networks_and_laws(
    c: _Static, state: dict, params: dict, q, x0_dot, qhat_dot, s, F_star, xr_dot, laws
) -> tuple[torch.Tensor, dict, dict]:
    """Eq. (17)'s estimates, ``F``, and (when adapting) the eight updated weights."""
    z = network_inputs(q, x0_dot, qhat_dot, c.task_velocity_scale, c.joint_velocity_scale)
    outs = {t: network_forward(state[f"W_{t}"], state[f"V_{t}"], z[t], c.slope) for t in NETWORKS}
    F = (
        (outs["M"].u @ F_star.unsqueeze(-1)).squeeze(-1)
        + (outs["B"].u @ xr_dot.unsqueeze(-1)).squeeze(-1)
        + outs["g"].u
        + outs["tau"].u
    )  # (17) / (118)
    new = {}
    if c.adapt:
        weights = {t: (state[f"W_{t}"], state[f"V_{t}"]) for t in NETWORKS}
        gains = {t: {k: params[f"{k}_{t}"] for k in _NET_GAINS} for t in NETWORKS}
        rates = laws(outs, weights, gains, s, F_star, xr_dot)
        for t, (W_dot, V_dot) in rates.items():
            new[f"W_{t}"] = euler_step(state[f"W_{t}"], W_dot, c.dt, params[f"W_bound_{t}"], c.bound_mode)
            new[f"V_{t}"] = euler_step(state[f"V_{t}"], V_dot, c.dt, params[f"V_bound_{t}"], c.bound_mode)
    else:
        new.update({k: state[k] for t in NETWORKS for k in (f"W_{t}", f"V_{t}")})
    return F, new, {"M_hat": outs["M"].u, "B_hat": outs["B"].u, "g_hat": outs["g"].u, "tau_hat": outs["tau"].u}


def _observer_step(kin: Kinematics, c: _Static, q, pd, Rd, vd, ad, state: dict, params: dict):
    """Eqs. (17)-(22), (31)-(32), (71)-(78), (112)-(117): see :class:`NNObserverController`."""
    B = q.shape[0]
    L1, L2, lD, xM = params["lambda_1"], params["lambda_2"], params["l_D"], params["xdot_max"]
    z, q_hat = observer_initialise(state["z"], state["q_hat"], state["obs_init"], q)
    T = kin.transforms_tensor(torch.cat([q, q_hat]))  # one forward-kinematics pass for q and q̂
    p, R = kin.pose_from_transforms(T[:, :B])
    p_hat, R_hat = kin.pose_from_transforms(T[:, B:])
    J = kin.jacobian_from_transforms(T[:, :B])
    x_tilde = pose_error_tensor(p, R, p_hat, R_hat)  # (113)-(117): x − x̂
    xhat_dot = observer_velocity_eq31(z, x_tilde, lD, L2, xM)  # (31)
    e_hat = pose_error_tensor(pd, Rd, p_hat, R_hat)  # xd − x̂
    xr_dot = vd + L1 * e_hat  # (18)
    x0_dot = xhat_dot - L2 * x_tilde  # (19)
    xr_ddot = ad + L1 * (vd - xhat_dot)  # (21)
    s = xr_dot - x0_dot  # (22): r1 + r2
    F_star = xr_ddot + L1 * s  # (20)
    J_inv, sigma = jacobian_inverse_tensor(J, c.damping)
    null_rate = lD.min(dim=-1).values if c.redundant else None
    qhat_dot = joint_velocity_eq112(J, J_inv, xhat_dot, q, q_hat, null_rate)  # (112)
    F, new, terms = _networks_and_laws(c, state, params, q, x0_dot, qhat_dot, s, F_star, xr_dot, observer_laws_eq71_78)
    tau = (J.transpose(-1, -2) @ F.unsqueeze(-1)).squeeze(-1)  # τ = Jᵀ F
    if c.redundant:
        qd_f, *filt = filter_step(q, state["ns_q_prev"], state["ns_stages"], state["ns_init"], params["ns_alpha"], c.dt)
        tau = tau + _null_space_torque(J, J_inv, q, qd_f, params["ns_Kp"], params["ns_Kv"], params["q_home"])
        new.update(ns_q_prev=filt[0], ns_stages=filt[1], ns_init=filt[2])
    new["z"], new["q_hat"] = observer_advance_eq32(z, q_hat, xr_ddot, x_tilde, qhat_dot, lD, L2, c.dt)  # (32), (112)
    new["obs_init"] = torch.ones_like(state["obs_init"])
    signals = {
        "s": s,
        "F": F,
        "F_star": F_star,
        "x_tilde": x_tilde,
        "xhat_dot": xhat_dot,
        "xr_dot": xr_dot,
        "x0_dot": x0_dot,
        "qhat_dot": qhat_dot,
        "J": J,
        "p": p,
        "R": R,
        **terms,
        "sigma": sigma,
    }
    return tau, new, signals, [q, pd, Rd, vd, ad]


def _filtered_step(kin: Kinematics, c: _Static, q, pd, Rd, vd, ad, state: dict, params: dict):
    """Eqs. (118)-(131): see :class:`NNFilteredController`."""
    L = params["lam"]
    qd, *filt = filter_step(q, state["q_prev"], state["stages"], state["filter_init"], params["alpha"], c.dt)
    T = kin.transforms_tensor(q)
    p, R = kin.pose_from_transforms(T)
    J = kin.jacobian_from_transforms(T)
    xhat_dot = (J @ qd.unsqueeze(-1)).squeeze(-1)  # x̂̇ = J q̂̇
    e = pose_error_tensor(pd, Rd, p, R)
    xr_dot = vd + L * e  # (119)
    xr_ddot = ad + L * (vd - xhat_dot)  # (121)
    r = xr_dot - xhat_dot  # (122)
    F_star = xr_ddot + L * r  # (120)
    J_inv, sigma = jacobian_inverse_tensor(J, c.damping)
    F, new, terms = _networks_and_laws(c, state, params, q, xhat_dot, qd, r, F_star, xr_dot, filtered_laws_eq124_131)
    tau = (J.transpose(-1, -2) @ F.unsqueeze(-1)).squeeze(-1)  # (118)
    if c.redundant:
        tau = tau + _null_space_torque(J, J_inv, q, qd, params["ns_Kp"], params["ns_Kv"], params["q_home"])
    new.update(q_prev=filt[0], stages=filt[1], filter_init=filt[2])
    signals = {
        "s": r,
        "F": F,
        "F_star": F_star,
        "xhat_dot": xhat_dot,
        "xr_dot": xr_dot,
        "qhat_dot": qd,
        "J": J,
        "p": p,
        "R": R,
        **terms,
        "sigma": sigma,
    }
    return tau, new, signals, [q, pd, Rd, vd, ad]


def _lagrangian_step(kin: Kinematics, dyn: RigidBodyDynamics, c: _Static, q, pd, Rd, vd, ad, state: dict, params: dict):
    """Model-based operational-space inverse dynamics: see :class:`LagrangianController`."""
    qd, *filt = filter_step(q, state["q_prev"], state["stages"], state["filter_init"], params["alpha"], c.dt)
    T = kin.transforms_tensor(q)
    p, R = kin.pose_from_transforms(T)
    J = kin.jacobian_from_transforms(T)
    xd = (J @ qd.unsqueeze(-1)).squeeze(-1)
    e = pose_error_tensor(pd, Rd, p, R)
    a_star = ad + params["Kv"] * (vd - xd) + params["Kp"] * e
    Jdot_qd = (jacobian_dot_from_jacobian(J, qd) @ qd.unsqueeze(-1)).squeeze(-1)
    J_inv, sigma = jacobian_inverse_tensor(J, 0.0)
    if not c.redundant:  # τ = M J⁻¹ (a* − J̇ q̂̇) + B q̂̇ + g, the joint form of Jᵀ F (Jᵀ J⁻ᵀ = I)
        qdd = (J_inv @ (a_star - Jdot_qd).unsqueeze(-1)).squeeze(-1)
        tau = dyn.rnea_tensor(q, qd, qdd, gravity=c.gravity)
    else:  # τ = Jᵀ Mx (a* − J̇ q̇) + B q̇ + g + (I − Jᵀ J̄ᵀ) τ₀
        M = dyn.mass_matrix_tensor(q)
        M_inv_JT = spd_inverse(M) @ J.transpose(-1, -2)
        Mx = spd_inverse(J @ M_inv_JT)
        F = (Mx @ (a_star - Jdot_qd).unsqueeze(-1)).squeeze(-1)
        tau0 = params["ns_Kp"] * (params["q_home"] - q) - params["ns_Kv"] * qd
        J_bar_T = Mx @ M_inv_JT.transpose(-1, -2)  # J̄ᵀ = Mx J M⁻¹
        tau = (
            (J.transpose(-1, -2) @ F.unsqueeze(-1)).squeeze(-1)
            + dyn.rnea_tensor(q, qd, torch.zeros_like(q), gravity=c.gravity)
            + tau0
            - (J.transpose(-1, -2) @ (J_bar_T @ tau0.unsqueeze(-1))).squeeze(-1)
        )
    new = {"q_prev": filt[0], "stages": filt[1], "filter_init": filt[2]}
    signals = {"xhat_dot": xd, "qhat_dot": qd, "J": J, "p": p, "R": R, "e": e, "sigma": sigma}
    return tau, new, signals, [q, pd, Rd, vd, ad]


def _commit(names, old: tuple, new: dict, commit: torch.Tensor) -> None:
    """Write the new state into the state tensors ``old`` in place, in the rows where ``commit (B,)``."""
    for name, buf in zip(names, old, strict=True):
        value = new[name]
        dim = 1 if name.endswith("stages") else 0  # filter stages are (order, B, n)
        mask = commit.view(*([1] * dim), -1, *([1] * (value.ndim - dim - 1)))
        buf.copy_(torch.where(mask, value, buf))


def _ready(x, shape: torch.Size, spec: tuple) -> bool:
    """``x`` a plain contiguous tensor of ``shape`` and of the dtype and device in ``spec``."""
    dtype, cpu, device, *_ = spec
    return (
        type(x) is torch.Tensor
        and x.dtype is dtype
        and x.shape == shape
        and x.is_contiguous()
        and (x.is_cpu if cpu else x.device == device)
    )


class _StepModule(nn.Module):
    """The exportable form of a step: ``forward(q, pd, Rd, vd, ad, hold, *state, *params)``.

    Runs the pure step function, checks its flags and commits its new state into the ``state``
    tensors in place: in every row when no row is flagged, else — with ``hold`` (a 0-d bool
    tensor) — in the rows that are not, or in none. Returns ``(tau, signals, flags, failed)``:
    ``tau (B, n)`` (zero in flagged rows), the signals flattened into one ``(B, Σ)`` tensor in the
    order of ``signals`` ((name, trailing shape) pairs; one output instead of sixteen: every output
    is a tensor made per call), ``flags (B,)`` int32 (``_flags``) and ``failed``, a 0-d bool (any row flagged).
    """

    def __init__(self, fn, static: _Static, modules: dict[str, nn.Module], state_names, param_names, signals):
        super().__init__()
        self.fn, self.static = fn, static
        self.parts = nn.ModuleDict(modules)
        self.state_names, self.param_names = state_names, param_names
        self.signals = signals  # ((name, trailing shape), ...)

    def _rotation_flags(self, Rd: torch.Tensor) -> torch.Tensor | None:
        """``_FLAG_ROTATION`` where the target's ``R`` is not a rotation, ``(1,)`` or ``(B,)``. Traced for a
        compiled kernel: the check itself (fused there). Eager: ``None`` for the ``R`` last found good (a
        trajectory's orientation is constant), one comparison instead of the check's dozen small ops."""
        if torch.compiler.is_compiling():
            return (rotation_defect(Rd) > ROTATION_TOLERANCE).to(torch.int32) * _FLAG_ROTATION
        good = self.__dict__.get("_good_R")
        if good is not None and good.shape == Rd.shape and torch.equal(good, Rd):
            return None
        bad = rotation_defect(Rd) > ROTATION_TOLERANCE
        if not bool(bad.any()):
            self.__dict__["_good_R"] = Rd.clone()  # a copy: the caller may change its R in place
        return bad.to(torch.int32) * _FLAG_ROTATION

    def forward(self, q, pd, Rd, vd, ad, hold, *tensors):
        ns = len(self.state_names)
        state = dict(zip(self.state_names, tensors[:ns], strict=False))
        params = dict(zip(self.param_names, tensors[ns:], strict=False))
        tau, new, signals, inputs = self.fn(*self.parts.values(), self.static, q, pd, Rd, vd, ad, state, params)
        # batch-first floating state (filter stages follow from the finite reading)
        checked = [tau, *(new[k] for k in self.state_names if new[k].is_floating_point() and not k.endswith("stages"))]
        B = q.shape[0]
        flags = _flags(signals["sigma"], self.static.min_singular_value, inputs, checked)
        not_rotation = self._rotation_flags(Rd)
        if not_rotation is not None:
            flags = flags + not_rotation
        for name, shape in self.signals:  # a layout that `last` would misread fails here, before the commit
            if tuple(signals[name].shape) != (B, *shape):
                raise ShapeError(f"signal {name}: shape {tuple(signals[name].shape)}, expected {(B, *shape)}")
        ok = flags == 0
        _commit(self.state_names, tensors[:ns], new, ok & (hold | ok.all()))
        packed = torch.cat([signals[name].reshape(B, -1) for name, _ in self.signals], dim=1)
        return torch.where(ok.unsqueeze(-1), tau, torch.zeros_like(tau)), packed, flags, ~ok.all()


# --- the controllers ------------------------------------------------------------------------------
def _slot_buffer(module: nn.Module, name: str) -> torch.Tensor:
    """The tensor in the step's buffer ``name`` of ``module``, or a typed error saying what took its place."""
    t = module._buffers.get(name)
    if isinstance(t, torch.Tensor):
        return t
    where = f"{type(module).__name__}.{name}"
    if name in module._parameters:
        raise ConfigError(
            f"{where} was assigned an nn.Parameter: a controller's gains, weights and state are buffers "
            f"(the laws update them, no gradient flows); assign a plain tensor of its shape, dtype and device, "
            f"or copy into it ({name}.copy_(...))"
        )
    got = type(t).__name__ if name in module._buffers else "no buffer (deleted)"
    raise ShapeError(f"{where}: expected a tensor, got {got}")


def _spec_arg(value: object, spec: type, name: str):
    """A constructor's spec argument: ``spec()`` for ``None``, the value if it is one, else a typed error."""
    if value is None:
        return spec()
    if not isinstance(value, spec):
        raise ConfigError(f"{name} must be a {spec.__name__} (torch_nnosc.{spec.__name__}), got {type(value).__name__}")
    return value


def _one_line(exc: BaseException, limit: int = 200) -> str:
    return " ".join(str(exc).split())[:limit] or type(exc).__name__


def _robot(robot: object) -> RobotDescription:
    """A controller's arm: a :class:`RobotDescription`, an embedded robot's name or a model file's path
    (loaded with :func:`~torch_nnosc.model.robot.load_robot`), or ``None`` for the PUMA 560."""
    if robot is None:
        return load_robot()
    if isinstance(robot, (str, os.PathLike)):
        return load_robot(robot)
    if not isinstance(robot, RobotDescription):
        raise ConfigError(
            f"robot must be a RobotDescription, a robot name or a model file path, got {type(robot).__name__}"
        )
    return robot


class TaskSpaceController(nn.Module):
    """Common plumbing: kinematics, control period, input checks and the ``forward`` contract."""

    CONTROLLER_TYPE: ClassVar[ControllerType]
    SIGNALS: ClassVar[tuple[str, ...]]
    # the constructor's flag, an attribute that shadows nn.Module.compile() (a method) on purpose
    compile: bool  # type: ignore[assignment]
    held_rows: torch.Tensor  # (B,) bool buffer

    def __init__(
        self,
        robot: RobotDescription | None,
        dt: float,
        batch_size: int,
        dtype: torch.dtype,
        device: torch.device | str | None,
        min_singular_value: float,
        compile: bool,
        null_space: NullSpaceGains,
    ):
        super().__init__()
        self.robot = _robot(robot)
        dtype, device = check_dtype(dtype), check_device(device)
        self.dt = finite_number(dt, "control period dt")
        self.batch_size = positive_int(batch_size, "batch_size")
        # the kinematics and the step's matrices of every robot (6 x n and n x n, a few dozen of them)
        n = self.robot.n_dof
        check_memory(self.batch_size * 64 * (36 + 6 * n + n * n) * 8, f"a controller of {self.batch_size} robots")
        self.min_singular_value = finite_number(min_singular_value, "min_singular_value")
        self.n_dof = self.robot.n_dof
        if self.n_dof < 6:
            raise ShapeError(f"{self.robot.name} has {self.n_dof} joints: a 6-D task needs at least 6")
        self.kinematics = Kinematics(self.robot, dtype=dtype, device=device)
        self.compile = check_bool(compile, "compile")
        self._last_packed: torch.Tensor | None = None  # the last call's signals, (B, Σ); see `last`
        self._last_views: dict[str, torch.Tensor] | None = None
        self._active: Kernel | None = None  # the kernel for the current adapt / dtype / device
        self._state_slots: list[tuple[nn.Module, str, str]] = []  # (module, buffer, kernel name)
        self._param_slots: list[tuple[nn.Module, str, str]] = []
        self._slot_shapes: dict[str, tuple[int, ...]] = {}  # kernel name -> the shape the step is built for
        self._slot_kinds: dict[str, tuple[torch.dtype, torch.device]] = {}  # kernel name -> its dtype, device
        self._kernels: dict[tuple, Kernel] = {}
        # batch runs (a gain search): a robot whose step fails is held (zero torque, state kept)
        # instead of raising for the whole batch; held_rows (B,) says which ever were
        self.hold_failed_rows = False
        self.held_events = 0  # steps at which some row was held
        self.register_buffer(
            "held_rows", torch.zeros(self.batch_size, dtype=torch.bool, device=device), persistent=False
        )
        # the step's `hold` argument, on the controller's device
        self.register_buffer("_hold_on", torch.tensor(True, device=device), persistent=False)
        self.register_buffer("_hold_off", torch.tensor(False, device=device), persistent=False)
        if self.robot.is_redundant:
            B, n = self.batch_size, self.n_dof
            self.posture_filter = BackwardDifferenceFilter(
                n, self.dt, null_space.filter.cutoff_hz, null_space.filter.order, B, dtype, device
            )
            for name, value in (("ns_Kp", null_space.Kp), ("ns_Kv", null_space.Kv)):
                gain = gain_tensor(value, f"null_space.{name[3:]}", B, n, dtype=dtype, device=device, allow_zero=True)
                self.register_buffer(name, gain)
            home = torch.as_tensor(self.robot.keyframe("home"), dtype=dtype, device=device)
            self.register_buffer("q_home", home.expand(B, n).clone())

    def _check_euler(self, networks: NetworkSpec, observer: ObserverGains | None = None) -> None:
        """Refuse gains whose forward-Euler products over ``dt``
        (:func:`~torch_nnosc.control.specs.stability_products`, worst robot) reach 2: there the
        discrete law diverges, whatever a config's ``run.stability_policy`` says about 1."""
        products = stability_products(self.dt, networks, observer, self.batch_size)
        try:
            check_stability(products, "raise", _EULER_LIMIT)
        except StabilityError as exc:
            raise StabilityError(f"{type(self).__name__} with dt = {self.dt:g} s: {exc}") from None

    # --- slots: which buffers the step reads and writes ---------------------------------------
    def _state(self, module: nn.Module, buffer: str, name: str) -> None:
        self._state_slots.append((module, buffer, name))
        self._record_slot(module, buffer, name)

    def _param(self, module: nn.Module, buffer: str, name: str) -> None:
        self._param_slots.append((module, buffer, name))
        self._record_slot(module, buffer, name)

    def _record_slot(self, module: nn.Module, buffer: str, name: str) -> None:
        """What the step is built for, per buffer: its shape at construction, its dtype and device
        (at construction, then as ``.to()`` moves it)."""
        t = _slot_buffer(module, buffer)
        self._slot_shapes[name] = tuple(t.shape)
        self._slot_kinds[name] = (t.dtype, t.device)

    def _step_buffers(self) -> list[torch.Tensor]:
        """The state and parameter buffers the step reads (and the state ones it updates in place),
        as the step was built for them. The compiled step reads each with the contiguous layout and
        the shape it was exported with: a buffer re-assigned since the last call (``load_state_dict
        (assign=True)``, ``controller.l_D = ...``) is checked first, copied to a contiguous tensor of
        its own if it is not one, and refused (:class:`ShapeError`) if its shape, dtype or device
        differ. Each call compares the buffers' identities and checks that they are contiguous (a
        ``.data =`` assignment keeps the identity); an in-place ``resize_()`` or ``set_()`` of a buffer
        to another shape is not checked."""
        slots = (*self._state_slots, *self._param_slots)
        try:  # registered tensors (a None buffer is refused below); cast by name: no typing work per call
            buffers = cast("list[torch.Tensor]", [m._buffers[b] for m, b, _ in slots])
        except KeyError:  # a slot that is no buffer any more (an nn.Parameter put in its place)
            buffers = [_slot_buffer(m, b) for m, b, _ in slots]
        if tuple(map(id, buffers)) == self.__dict__.get("_checked_ids") and all(
            map(torch.Tensor.is_contiguous, buffers)
        ):
            return buffers
        for i, (module, name, kernel_name) in enumerate(slots):
            t = _slot_buffer(module, name)
            where = f"{type(module).__name__}.{name}"
            shape, (dtype, device) = self._slot_shapes[kernel_name], self._slot_kinds[kernel_name]
            if tuple(t.shape) != shape:
                raise ShapeError(f"{where}: the step is built for shape {shape}, got {tuple(t.shape)}")
            if (t.dtype, t.device) != (dtype, device):
                raise ShapeError(f"{where}: the step is built for {dtype} on {device}, got {t.dtype} on {t.device}")
            if not t.is_contiguous():
                module._buffers[name] = buffers[i] = t.contiguous()
        self.__dict__["_checked_ids"] = tuple(map(id, buffers))
        self.__dict__["_checked_refs"] = buffers  # keeps the ids above from being reused
        return buffers

    def _add_posture_slots(self, with_filter_state: bool) -> None:
        if not self.robot.is_redundant:
            return
        if with_filter_state:
            f = self.posture_filter
            self._state(f, "q_prev", "ns_q_prev")
            self._state(f, "stages", "ns_stages")
            self._state(f, "initialized", "ns_init")
        self._param(self.posture_filter, "alpha", "ns_alpha")
        for name in ("ns_Kp", "ns_Kv", "q_home"):
            self._param(self, name, name)

    def _static(self) -> _Static:
        raise NotImplementedError

    def _step_module(self, static: _Static) -> _StepModule:
        raise NotImplementedError

    def _kernel(self) -> Kernel:
        if self._active is not None:
            return self._active
        static = self._static()
        key = (static, self.dtype, self.device)
        kernel = self._kernels.get(key)
        if kernel is None:
            module = self._step_module(static)
            robot = self.robot
            constants = repr(
                (
                    robot.name,
                    [
                        (
                            lk.pos.tolist(),
                            lk.quat.tolist(),
                            lk.axis.tolist(),
                            lk.mass,
                            lk.com.tolist(),
                            lk.inertia.tolist(),
                            lk.armature,
                        )
                        for lk in robot.links
                    ],
                    robot.ee_pos.tolist(),
                    robot.ee_quat.tolist(),
                    robot.gravity.tolist(),
                )
            )
            self.kinematics.chain()  # the dtype/device copy of the chain, built outside the kernel
            kernel = Kernel(module, f"{static}|{constants}", self.compile)
            self._kernels[key] = kernel
        self._active = kernel
        return kernel

    def to(self, *args: Any, **kwargs: Any) -> Self:
        """:meth:`torch.nn.Module.to`, to float32 or float64 and the CPU or a CUDA device that is there.
        Anything else raises (:class:`~torch_nnosc.errors.ConfigError` for a dtype,
        :class:`~torch_nnosc.errors.DeviceError` for a device) and leaves the controller as it was;
        ``.half()``, ``.cuda()``, ``.type()`` and the rest are checked likewise (:meth:`_apply`)."""
        where = f"{type(self).__name__}.to"
        for arg in (*args, *kwargs.values()):
            if isinstance(arg, torch.Tensor):  # .to(other): its dtype and device
                check_dtype(arg.dtype, f"{where}: dtype")
                check_device(arg.device, f"{where}: device")
            elif isinstance(arg, torch.dtype):
                check_dtype(arg, f"{where}: dtype")
            elif isinstance(arg, (str, torch.device)) or (isinstance(arg, int) and not isinstance(arg, bool)):
                check_device(arg, f"{where}: device")
            elif arg is not None and not isinstance(arg, (bool, torch.memory_format)):
                raise ConfigError(f"{where}: expected a dtype, a device or a tensor, got {type(arg).__name__}")
        return super().to(*args, **kwargs)

    def _check_conversion(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> None:
        """Refuse what ``fn`` (of ``.to()``, ``.half()``, ``.cuda()``, ``.type()``, ...) would make of the
        controller's tensors, before it touches one: each kind of tensor the controller holds, tried on
        an empty one, must stay float32/float64 (floats) or keep its dtype (the bool flags), on a device
        the package runs on."""
        where = type(self).__name__
        for module, buffer, _ in (*self.__dict__.get("_state_slots", ()), *self.__dict__.get("_param_slots", ())):
            _slot_buffer(module, buffer)  # an nn.Parameter in a buffer's place is refused before it moves
        kinds = {(t.dtype, t.device) for t in (*self.parameters(), *self.buffers())}
        # floats first, then by name: the same conversion always meets the same first refusal
        for dtype, device in sorted(kinds, key=lambda k: (not k[0].is_floating_point, str(k[0]), str(k[1]))):
            try:
                out = fn(torch.empty(0, dtype=dtype, device=device))
            except Exception as exc:  # torch's own: .cuda() or .xpu() on a build without it is an AssertionError
                detail = _one_line(exc)
                raise DeviceError(f"{where}: cannot convert its tensors ({dtype} on {device}): {detail}") from None
            if not isinstance(out, torch.Tensor):
                raise ConfigError(f"{where}: a conversion returned {type(out).__name__}, not a tensor")
            if dtype.is_floating_point:
                check_dtype(out.dtype, f"{where}: dtype")
            elif out.dtype != dtype:
                raise ConfigError(
                    f"{where}: dtype {out.dtype} for its {dtype} flags: only the floating-point tensors change "
                    "dtype (to torch.float32 or torch.float64)"
                )
            check_device(out.device, f"{where}: device")

    def _apply(self, fn, recurse=True):
        self._check_conversion(fn)  # refused before anything changes
        self._active = None  # .to() / .double(): another dtype or device needs its own kernel
        for cached in ("_input_spec_cached", "_checked_ids", "_checked_refs"):
            self.__dict__.pop(cached, None)
        out = super()._apply(fn, recurse)
        slots = (*self.__dict__.get("_state_slots", ()), *self.__dict__.get("_param_slots", ()))
        for module, buffer, name in slots:
            self._record_slot(module, buffer, name)  # moved, or cast to another dtype, with the module
        return out

    def _inputs_ready(self, q: TensorLike, target: TaskTarget) -> TypeGuard[torch.Tensor]:
        """Whether ``forward`` can hand its inputs to the kernel as they are: ``q`` and the four
        fields of a :class:`TaskTarget` contiguous tensors of the controller's dtype, device and
        shapes (the target of one batch, 1 or B). A few attribute reads per tensor: the general
        checks of ``as_batch`` cost more than a compiled step's kernel at B = 1."""
        spec = self._input_spec()
        return _ready(q, spec[3], spec) and self._target_ready(target, spec)

    def _target_ready(self, target, spec: tuple | None = None) -> bool:
        """The target part of :meth:`_inputs_ready` (also ``_check_target``'s fast path)."""
        if type(target) is not TaskTarget or type(target.p) is not torch.Tensor or target.p.ndim != 2:
            return False
        spec = spec or self._input_spec()
        shapes = spec[4].get(target.p.shape[0])
        return shapes is not None and all(_ready(x, shape, spec) for x, shape in zip(target, shapes, strict=True))

    def _input_spec(self) -> tuple:
        """``(dtype, on CPU, device, q's shape, {target batch: the four fields' shapes})``, until ``.to()``."""
        spec = self.__dict__.get("_input_spec_cached")
        if spec is None:
            B, n, device = self.batch_size, self.n_dof, self.device
            shapes = {b: tuple(torch.Size((b, *tail)) for tail in ((3,), (3, 3), (6,), (6,))) for b in (1, B)}
            spec = (self.dtype, device.type == "cpu", device, torch.Size((B, n)), shapes)
            self.__dict__["_input_spec_cached"] = spec
        return spec

    def signal_shapes(self) -> tuple[tuple[str, tuple[int, ...]], ...]:
        """``(name, trailing shape)`` of each signal in ``SIGNALS``: ``last[name]`` is ``(B, *shape)``."""
        n = self.n_dof
        shapes = {"qhat_dot": (n,), "J": (6, n), "p": (3,), "R": (3, 3), "M_hat": (6, 6), "B_hat": (6, 6), "sigma": ()}
        return tuple((name, shapes.get(name, (6,))) for name in self.SIGNALS)

    @property
    def last(self) -> dict[str, torch.Tensor]:
        """The signals of the last call that did not raise (``s``, ``F``, ``J``, ... see ``SIGNALS`` and
        :meth:`signal_shapes`), for logging and tests: views (not contiguous: ``.reshape``, not
        ``.view``) of one tensor the call returned, which later calls leave as it is. Empty before
        the first call."""
        views = self._last_views
        if views is None:
            packed = self._last_packed
            if packed is None:
                return {}
            views, start = {}, 0
            for name, shape in self.signal_shapes():
                width = math.prod(shape)
                views[name] = packed[:, start : start + width].unflatten(1, shape) if shape else packed[:, start]
                start += width
            self.__dict__["_last_views"] = views
        return dict(views)

    @property
    def last_packed(self) -> torch.Tensor | None:
        """The signals of the last call that did not raise as one ``(B, S)`` tensor, columns in
        :meth:`signal_shapes` order (:meth:`signal_columns` finds one), or None before the first
        call: no views built, for a loop that reads one signal every tick."""
        return self._last_packed

    def signal_columns(self, name: str) -> slice:
        """The columns of signal ``name`` (flattened) in :attr:`last_packed`."""
        start = 0
        for signal, shape in self.signal_shapes():
            width = math.prod(shape)
            if signal == name:
                return slice(start, start + width)
            start += width
        raise KeyError(f"{type(self).__name__} has no signal {name!r} (signals: {', '.join(self.SIGNALS)})")

    @property
    def compiled(self) -> bool:
        """Whether calls run a compiled kernel (false when eager, or after an automatic fallback)."""
        return self._kernel().compiled

    @property
    def dtype(self) -> torch.dtype:
        return self.kinematics.dtype

    @property
    def device(self) -> torch.device:
        return self.kinematics.device

    def _check_target(self, target: TaskTarget) -> TaskTarget:
        if self._target_ready(target):
            return target
        if not isinstance(target, TaskTarget):
            if isinstance(target, (tuple, list)) and len(target) == 4:
                target = TaskTarget(*target)
            else:
                raise ShapeError("target must be a TaskTarget(p, R, xd_dot, xd_ddot)")
        dtype, device, B = self.dtype, self.device, self.batch_size

        def fit(x: TensorLike, name: str, width: int | tuple[int, ...]) -> torch.Tensor:
            x = as_batch(x, name, width, dtype=dtype, device=device, finite=False)
            if x.shape[0] not in (1, B):
                raise ShapeError(f"{name}: expected batch {B} (or 1), got {x.shape[0]}")
            return x if x.is_contiguous() else x.contiguous()

        parts = [
            fit(target.p, "target.p", 3),
            fit(target.R, "target.R", (3, 3)),
            fit(target.xd_dot, "target.xd_dot", 6),
            fit(target.xd_ddot, "target.xd_ddot", 6),
        ]
        if len({x.shape[0] for x in parts}) > 1:  # one batch for all four: the kernel is chosen by it
            parts = [x.expand(B, *x.shape[1:]).contiguous() for x in parts]
        return TaskTarget(*parts)

    def forward(self, q_measured: TensorLike, target: TaskTarget) -> torch.Tensor:
        """Joint torques ``(B, n) [N m]`` for the encoder reading ``q_measured (B, n) [rad]`` and the
        desired point ``target`` (pose, ``ẋd``, ``ẍd``; batch B or 1).

        Raises :class:`~torch_nnosc.errors.NonFiniteError` for a non-finite reading or target or a
        step that would produce a non-finite torque or state,
        :class:`~torch_nnosc.errors.ShapeError` for inputs of the wrong shape or a ``target.R`` that
        is not a rotation (``RᵀR = I``, ``det R = +1`` within 1e-3), and
        :class:`~torch_nnosc.errors.SingularityError` near a singularity; in every case nothing
        changes (weights, observer and filter keep the state they had before the call).
        """
        if self._inputs_ready(q_measured, target):
            return self.step_tensor(q_measured, target)
        q = as_batch(
            q_measured,
            "q_measured",
            self.n_dof,
            dtype=self.dtype,
            device=self.device,
            batch=self.batch_size,
            finite=False,
        )
        if not q.is_contiguous():
            q = q.contiguous()
        return self.step_tensor(q, self._check_target(target))

    def step_tensor(self, q: torch.Tensor, target: TaskTarget) -> torch.Tensor:
        """The strict kernel behind ``forward``: ``q (B, n)`` and the four target tensors (batch B
        or 1) must already be contiguous tensors of the controller's dtype and device (as
        ``forward`` makes them). For loops that prepare their inputs once; no conversion here,
        the same checks of the step's flags and the same errors."""
        buffers = self._step_buffers()
        hold = cast("torch.Tensor", self._buffers["_hold_on" if self.hold_failed_rows else "_hold_off"])
        # the only argument shape that varies between calls is the target's batch (1 or B); the
        # step commits its new state into `state` itself (none of it when a row failed, unless
        # held: then the rows that did not)
        tau, packed, flags, failed = self._kernel()(target.p.shape[0], q, *target, hold, *buffers)
        if failed:
            if not self.hold_failed_rows:
                self._raise_for(flags, q, target)
            # held: the flagged rows kept their state and got zero torque
            self.held_rows |= flags != 0
            self.__dict__["held_events"] = self.held_events + 1
        # plain attributes: nn.Module.__setattr__ is slow
        self.__dict__["_last_packed"] = packed
        self.__dict__["_last_views"] = None
        return tau

    def prepare(self, q_measured: TensorLike, target: TaskTarget) -> None:
        """Build the step for inputs like these (compile it, or load it from the cache) without
        changing any state: one call whose effects are undone. A real-time loop calls it before
        its first tick, so no tick waits for a compiler."""
        saved = {name: t.clone() for name, t in self.state_dict().items()}
        events = self.held_events
        try:
            self.forward(q_measured, target)
        except NNOSCError:
            pass  # a refused call still built the step
        finally:
            self.load_state_dict(saved)
            self.__dict__["held_events"] = events
            self.__dict__["_last_packed"] = None
            self.__dict__["_last_views"] = None

    def _raise_for(self, flags: torch.Tensor, q: torch.Tensor, target: TaskTarget) -> None:
        """Raise the error of the first kind of flag set; ``exc.rows`` lists the batch rows concerned."""

        def rows(bit):
            return torch.nonzero(flags & bit).flatten().tolist()

        if rows(_FLAG_INPUT):
            bad = [
                name
                for name, t in (
                    ("q_measured", q),
                    ("target.p", target.p),
                    ("target.R", target.R),
                    ("target.xd_dot", target.xd_dot),
                    ("target.xd_ddot", target.xd_ddot),
                )
                if not bool(torch.isfinite(t).all())
            ]
            exc: NNOSCError = NonFiniteError(
                f"{', '.join(bad)}: non-finite values in batch rows {rows(_FLAG_INPUT)[:8]}"
            )
            exc.rows = rows(_FLAG_INPUT)
        elif rows(_FLAG_ROTATION):
            bad_rows = rows(_FLAG_ROTATION)
            R = target.R[0 if target.R.shape[0] == 1 else bad_rows[0]]
            exc = ShapeError(
                f"target.R is not a rotation matrix in batch rows {bad_rows[:8]} (row {bad_rows[0]}: "
                f"{rotation_problem(R)}; tolerance {ROTATION_TOLERANCE:g})"
            )
            exc.rows = bad_rows
        elif rows(_FLAG_SINGULAR):
            exc = SingularityError(
                f"Jacobian J(q_measured) near a singularity in batch rows {rows(_FLAG_SINGULAR)[:8]}: "
                f"smallest singular value (lower bound) below {self.min_singular_value:g}"
            )
            exc.rows = rows(_FLAG_SINGULAR)
        else:
            exc = NonFiniteError(
                f"the control step produced non-finite torques or state in batch rows "
                f"{rows(_FLAG_OUTPUT)[:8]} (weights and observer left unchanged); lower the adaptation "
                "gains or check the inputs"
            )
            exc.rows = rows(_FLAG_OUTPUT)
        raise exc

    def reset(self) -> None:
        """Start a new run (the arm at rest): clear velocity estimates and filters; keep learned weights."""
        self.held_rows.zero_()
        self.held_events = 0
        if self.robot.is_redundant:
            self.posture_filter.reset()


class _NNController(TaskSpaceController):
    """Shared parts of the two neural-network controllers: the networks, their gains and the slots."""

    def __init__(
        self,
        robot: RobotDescription | None,
        dt: float,
        batch_size: int,
        dtype: torch.dtype,
        device: torch.device | str | None,
        min_singular_value: float,
        compile: bool,
        null_space: NullSpaceGains,
        networks: NetworkSpec,
        adapt: bool,
    ):
        super().__init__(robot, dt, batch_size, dtype, device, min_singular_value, compile, null_space)
        adapt = check_bool(adapt, "adapt")
        dtype, device = self.dtype, self.device
        self.spec = networks
        self.networks = TermNetworks(
            self.n_dof,
            networks.hidden,
            self.batch_size,
            networks.slope,
            networks.task_velocity_scale,
            networks.joint_velocity_scale,
            networks.init,
            networks.init_scale,
            networks.seed,
            dtype,
            device,
        )
        self.gains = nn.ModuleDict({t: AdaptationGains(self.networks.net(t), networks.gains[t], t) for t in NETWORKS})
        self._adapt = bool(adapt)

    @property
    def adapt(self) -> bool:
        """Run the update laws (True) or freeze the weights (False)."""
        return self._adapt

    @adapt.setter
    def adapt(self, value: bool) -> None:
        self._adapt = check_bool(value, "adapt")
        self._active = None

    def _add_network_slots(self) -> None:
        for t in NETWORKS:
            net = self.networks.nets[t]
            self._state(net, "W", f"W_{t}")
            self._state(net, "V", f"V_{t}")
        for t in NETWORKS:
            for k in _NET_GAINS:
                self._param(self.gains[t], k, f"{k}_{t}")

    def _static_common(self, kind: str) -> _Static:
        s = self.spec
        return _Static(
            kind=kind,
            n=self.n_dof,
            dt=self.dt,
            min_singular_value=self.min_singular_value,
            damping=self.min_singular_value if self.robot.is_redundant else 0.0,
            redundant=self.robot.is_redundant,
            adapt=self.adapt,
            slope=s.slope,
            task_velocity_scale=s.task_velocity_scale,
            joint_velocity_scale=s.joint_velocity_scale,
            bound_mode=s.bound_mode,
        )

    @property
    def last_terms(self) -> TermOutputs | None:
        """The four estimates of the last call (for comparison with the model)."""
        last = self.last
        if not last:
            return None
        return TermOutputs(last["M_hat"], last["B_hat"], last["g_hat"], last["tau_hat"], {})

    def reset_weights(self, init: InitMode = "zero", init_scale: float = 0.1, seed: int = 0) -> None:
        for i, t in enumerate(self.networks.TERMS):  # the order of networks.nets
            self.networks.net(t).reset_weights(init, init_scale, seed + i)


class NNObserverController(_NNController):
    """NN adaptive controller with velocity observer, eqs. (17)-(22), (31)-(32), (71)-(78), (112)-(117).

    Per call with the measured ``q``:

        x = FK(q); x̂ = FK(q̂); x̃ = x − x̂                      (113)-(117)
        x̂̇ = sat(z + (lD + Λ2) x̃)                              (31)
        ẋr = ẋd + Λ1 (xd − x̂)                                  (18)
        ẋ0 = x̂̇ − Λ2 x̃                                         (19)
        ẍr = ẍd + Λ1 (ẋd − x̂̇)                                 (21)
        s = r1 + r2 = ẋr − ẋ0                                   (22)
        F* = ẍr + Λ1 s                                          (20)
        F = M̂x(q) F* + B̂x(q, ẋ0) ẋr + ĝx(q) + τ̂x(q, q̂̇),  τ = Jᵀ F   (17)
        weights += dt · laws(s, F*, ẋr)                         (71)-(78)
        z += dt (ẍr + lD Λ2 x̃);  q̂ += dt J⁻¹ x̂̇                 (32), (112)

    There is no ``Kv r`` term: all of F comes from the networks (section 4.1).

    Args:
        robot: the arm (default: the embedded PUMA 560).
        gains: :class:`~torch_nnosc.control.specs.ObserverGains` (Λ1, Λ2, lD, ẋM).
        networks: :class:`~torch_nnosc.control.specs.NetworkSpec` (size, initial weights, adaptation gains).
        null_space: :class:`~torch_nnosc.control.specs.NullSpaceGains`, used only for a redundant arm.
        dt: control period [s]; batch_size: robots B.
        min_singular_value: ``ε`` of the singularity check (and ``λ`` of J⁺ for n > 6).
        adapt: run the update laws (``.train()``/``.eval()`` leave this alone).
        compile: compile the step ahead of time (AOTInductor). Default ``False``: the eager step, about
            2.5 ms per call at B = 1. ``True``: the first call compiles for 20-60 s the first time
            this configuration runs on the machine (then it loads from the cache in well under a
            second), and later calls take tens of µs.

    Raises:
        ConfigError: a ``robot`` that is not one, a dtype other than float32/float64, a ``dt``,
            ``batch_size``, gain or flag that is not a valid number or bool.
        StabilityError: a forward-Euler product of the gains over ``dt`` (``dt·(lD + Λ2)``,
            ``dt·F·κ``, ``dt·G·κ``; :func:`~torch_nnosc.control.specs.stability_products`) at or above 2.
        DeviceError: a device other than the CPU or a CUDA device that is there.
        ModelFileError: a robot name or model file that does not load. ShapeError: fewer than 6 joints.

    The tuned values are the presets ``configs/<robot>/nn_observer.yaml``; build one with
    ``torch_nnosc.workflow.build.build_controller(torch_nnosc.workflow.config.load_config("nn_observer"))``.
    """

    CONTROLLER_TYPE = "nn_observer"
    SIGNALS = (
        "s",
        "F",
        "F_star",
        "x_tilde",
        "xhat_dot",
        "xr_dot",
        "x0_dot",
        "qhat_dot",
        "J",
        "p",
        "R",
        "M_hat",
        "B_hat",
        "g_hat",
        "tau_hat",
        "sigma",
    )

    def __init__(
        self,
        robot: RobotDescription | None = None,
        *,
        gains: ObserverGains | None = None,
        networks: NetworkSpec | None = None,
        null_space: NullSpaceGains | None = None,
        dt: float = 1e-3,
        batch_size: int = 1,
        min_singular_value: float = 1e-3,
        adapt: bool = True,
        compile: bool = False,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ):
        gains = _spec_arg(gains, ObserverGains, "gains")
        super().__init__(
            robot,
            dt,
            batch_size,
            dtype,
            device,
            min_singular_value,
            compile,
            _spec_arg(null_space, NullSpaceGains, "null_space"),
            _spec_arg(networks, NetworkSpec, "networks"),
            adapt,
        )
        self._check_euler(self.spec, gains)
        lambda_1 = gain_tensor(gains.lambda_1, "lambda_1", self.batch_size, 6, dtype=dtype, device=device)
        self.register_buffer("lambda_1", lambda_1)
        self.observer = VelocityObserver(self.n_dof, gains, self.batch_size, dtype, device)
        self._add_network_slots()
        obs = self.observer
        self._state(obs, "z", "z")
        self._state(obs, "q_hat", "q_hat")
        self._state(obs, "initialized", "obs_init")
        self._add_posture_slots(with_filter_state=True)
        self._param(self, "lambda_1", "lambda_1")
        for name in ("lambda_2", "l_D", "xdot_max"):
            self._param(obs, name, name)

    def _static(self) -> _Static:
        return self._static_common("nn_observer")

    def _step_module(self, static: _Static) -> _StepModule:
        return _StepModule(
            _observer_step,
            static,
            {"kinematics": self.kinematics},
            [n for *_, n in self._state_slots],
            [n for *_, n in self._param_slots],
            self.signal_shapes(),
        )

    def reset(self) -> None:
        super().reset()
        self.observer.reset()


class NNFilteredController(_NNController):
    """NN adaptive controller with filtered backward-difference velocity, eqs. (118)-(131).

        q̂̇ = LPF((q[k] − q[k−1]) / dt),  x̂̇ = J(q) q̂̇
        ẋr = ẋd + Λ e,  e = xd − x                             (119)
        ẍ'r = ẍd + Λ (ẋd − x̂̇)                                  (121)
        r = ẋr − x̂̇                                             (122)
        F* = ẍ'r + Λ r                                         (120)
        F = M̂x(q) F* + B̂x(q, x̂̇) ẋr + ĝx(q) + τ̂x(q, q̂̇),  τ = Jᵀ F   (118)
        weights += dt · laws(r, F*, ẋr) with leakage κ‖r‖       (124)-(131)

    Args: as :class:`NNObserverController`, with ``gains`` a
    :class:`~torch_nnosc.control.specs.FilteredGains` (Λ) and ``filter`` the velocity low-pass
    (:class:`~torch_nnosc.control.specs.FilterSpec`). For a redundant arm the same filtered q̂̇ damps the
    posture term. Raises as :class:`NNObserverController` (its products here: ``dt·F·κ``, ``dt·G·κ``),
    and :class:`~torch_nnosc.errors.ConfigError` for a filter cut-off at or above Nyquist (``0.5/dt``).
    """

    CONTROLLER_TYPE = "nn_filtered"
    # the observer controller's signals without its observer's (x̃, ẋ0); "s" is r here (eq. 122)
    SIGNALS = tuple(k for k in NNObserverController.SIGNALS if k not in ("x_tilde", "x0_dot"))

    def __init__(
        self,
        robot: RobotDescription | None = None,
        *,
        gains: FilteredGains | None = None,
        networks: NetworkSpec | None = None,
        filter: FilterSpec | None = None,
        null_space: NullSpaceGains | None = None,
        dt: float = 1e-3,
        batch_size: int = 1,
        min_singular_value: float = 1e-3,
        adapt: bool = True,
        compile: bool = False,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ):
        gains = _spec_arg(gains, FilteredGains, "gains")
        filter = _spec_arg(filter, FilterSpec, "filter")
        super().__init__(
            robot,
            dt,
            batch_size,
            dtype,
            device,
            min_singular_value,
            compile,
            _spec_arg(null_space, NullSpaceGains, "null_space"),
            _spec_arg(networks, NetworkSpec, "networks"),
            adapt,
        )
        self._check_euler(self.spec)
        self.register_buffer("lam", gain_tensor(gains.lam, "lam", self.batch_size, 6, dtype=dtype, device=device))
        self.velocity_filter = BackwardDifferenceFilter(
            self.n_dof, self.dt, filter.cutoff_hz, filter.order, self.batch_size, dtype, device
        )
        self._add_network_slots()
        vf = self.velocity_filter
        self._state(vf, "q_prev", "q_prev")
        self._state(vf, "stages", "stages")
        self._state(vf, "initialized", "filter_init")
        self._add_posture_slots(with_filter_state=False)
        self._param(self, "lam", "lam")
        self._param(vf, "alpha", "alpha")

    def _static(self) -> _Static:
        return self._static_common("nn_filtered")

    def _step_module(self, static: _Static) -> _StepModule:
        return _StepModule(
            _filtered_step,
            static,
            {"kinematics": self.kinematics},
            [n for *_, n in self._state_slots],
            [n for *_, n in self._param_slots],
            self.signal_shapes(),
        )

    def reset(self) -> None:
        super().reset()
        self.velocity_filter.reset()


class LagrangianController(TaskSpaceController):
    """Model-based operational-space inverse dynamics (Khatib 1987), the paper's baseline (section 8).

        F = Mx(q) (ẍd + Kv (ẋd − ẋ) + Kp e) + Bx ẋ + gx(q),   τ = Jᵀ F

    with the rigid-body model of the same description (no friction compensation, no payload) and
    ``ẋ = J q̂̇`` from filtered backward differences. For n = 6 it is evaluated in the
    algebraically equal joint form ``τ = M J⁻¹ (a* − J̇ q̂̇) + B q̂̇ + g`` (``Jᵀ J⁻ᵀ = I``); for a
    redundant arm as ``τ = Jᵀ Mx (a* − J̇ q̂̇) + B q̂̇ + g + (I − Jᵀ J̄ᵀ) τ₀`` (module docstring).
    On a robot that adds gravity itself (``robot.gravity_compensated``, a Franka) the ``g`` term is
    dropped.

    Raises as :class:`NNObserverController` (no forward-Euler product here: the law integrates
    nothing), and :class:`~torch_nnosc.errors.ConfigError` for a filter cut-off at or above Nyquist.
    """

    CONTROLLER_TYPE = "lagrangian"
    SIGNALS = ("xhat_dot", "qhat_dot", "J", "p", "R", "e", "sigma")

    def __init__(
        self,
        robot: RobotDescription | None = None,
        *,
        gains: LagrangianGains | None = None,
        filter: FilterSpec | None = None,
        null_space: NullSpaceGains | None = None,
        dt: float = 1e-3,
        batch_size: int = 1,
        min_singular_value: float = 1e-3,
        compile: bool = False,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ):
        gains = _spec_arg(gains, LagrangianGains, "gains")
        filter = FilterSpec(cutoff_hz=20.0, order=2) if filter is None else _spec_arg(filter, FilterSpec, "filter")
        super().__init__(
            robot,
            dt,
            batch_size,
            dtype,
            device,
            min_singular_value,
            compile,
            _spec_arg(null_space, NullSpaceGains, "null_space"),
        )
        self.dynamics = RigidBodyDynamics(self.robot, dtype=dtype, device=device)
        self.register_buffer("Kp", gain_tensor(gains.Kp, "Kp", self.batch_size, 6, dtype=dtype, device=device))
        self.register_buffer("Kv", gain_tensor(gains.Kv, "Kv", self.batch_size, 6, dtype=dtype, device=device))
        self.velocity_filter = BackwardDifferenceFilter(
            self.n_dof, self.dt, filter.cutoff_hz, filter.order, self.batch_size, dtype, device
        )
        vf = self.velocity_filter
        self._state(vf, "q_prev", "q_prev")
        self._state(vf, "stages", "stages")
        self._state(vf, "initialized", "filter_init")
        self._add_posture_slots(with_filter_state=False)
        self._param(self, "Kp", "Kp")
        self._param(self, "Kv", "Kv")
        self._param(vf, "alpha", "alpha")

    def _static(self) -> _Static:
        return _Static(
            kind="lagrangian",
            n=self.n_dof,
            dt=self.dt,
            min_singular_value=self.min_singular_value,
            damping=0.0,
            redundant=self.robot.is_redundant,
            gravity=not self.robot.gravity_compensated,
        )

    def _step_module(self, static: _Static) -> _StepModule:
        return _StepModule(
            _lagrangian_step,
            static,
            {"kinematics": self.kinematics, "dynamics": self.dynamics},
            [n for *_, n in self._state_slots],
            [n for *_, n in self._param_slots],
            self.signal_shapes(),
        )

    def reset(self) -> None:
        super().reset()
        self.velocity_filter.reset()
