"""Batched kinematics of the arm with pytorch-kinematics (forward kinematics, basic Jacobian,
J̇, and the pose errors of eqs. 114-117).

The pytorch-kinematics chain is built directly from :class:`~torch_nnosc.model.robot.RobotDescription`
(the MuJoCo-compiled model) instead of with ``pk.build_chain_from_mjcf``: that loader breaks with
mujoco >= 3.17 (``KeyError: np.int32(3)``), misplaces joints with a non-zero ``pos`` and parses
geometry in float32. Here every offset is built in float64 from the joint frames MuJoCo itself
computed, and copies of the chain are made per dtype/device on demand.

Conventions: ``q: (B, n) [rad]``; positions in metres in the base frame; rotations ``R: (B, 3, 3)``
whose columns are the tool axes ``s1, s2, s3`` (eq. 113) in the base frame; the Jacobian is the
basic (geometric) one, ``ẋ = J(q) q̇`` with rows [linear (m/s); angular (rad/s)], taken at the
end-effector site.
"""

from __future__ import annotations

import copy
import os

import numpy as np
import pytorch_kinematics as pk
import pytorch_kinematics.transforms as tf
import torch
from torch import nn

from torch_nnosc._checks import TensorLike, as_batch, check_device, check_dtype, check_rotation
from torch_nnosc.errors import ShapeError
from torch_nnosc.model.robot import RobotDescription, load_robot
from torch_nnosc.model.targets import Pose

__all__ = [
    "Kinematics",
    "Pose",
    "orientation_error",
    "pose_error",
    "rotation_angle",
    "orientation_error_tensor",
    "pose_error_tensor",
    "rotation_angle_tensor",
    "jacobian_dot_from_jacobian",
    "build_chain",
]


def build_chain(
    robot: RobotDescription, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu"
) -> pk.SerialChain:
    """A pytorch-kinematics serial chain from the base to the end-effector site ``"ee"``."""
    f64 = torch.float64

    def offset(pos: np.ndarray, quat: np.ndarray) -> pk.Transform3d:
        return pk.Transform3d(pos=torch.tensor(pos, dtype=f64), rot=torch.tensor(quat, dtype=f64), dtype=f64)

    root = pk.Frame("base", link=pk.Link("base"), joint=pk.Joint("base_fixed", dtype=f64))
    parent = root
    for link in robot.links:
        frame = pk.Frame(
            link.name,
            link=pk.Link(link.name),
            joint=pk.Joint(
                link.joint,
                offset=offset(link.pos, link.quat),
                joint_type="revolute",
                axis=torch.tensor(link.axis, dtype=f64),
                dtype=f64,
                limits=link.range,
            ),
        )
        parent.children = [frame]
        parent = frame
    parent.children = [
        pk.Frame(
            "ee", link=pk.Link("ee"), joint=pk.Joint("ee_fixed", offset=offset(robot.ee_pos, robot.ee_quat), dtype=f64)
        )
    ]
    chain = pk.SerialChain(pk.Chain(root, dtype=f64), "ee", dtype=f64)
    return chain.to(dtype=dtype, device=device)


def orientation_error_tensor(R_a: torch.Tensor, R_b: torch.Tensor) -> torch.Tensor:
    """Orientation part of "a − b", eq. (115): ``δϕ = −½ Σᵢ s_i(a) × s_i(b)``; the step's kernel
    (no checks: :func:`orientation_error` is the checked call).

    Args:
        R_a, R_b: ``(..., 3, 3)`` rotations with columns ``s1, s2, s3``. For the observer's
            ``x̃ = x − x̂`` pass ``(R, R̂)``; for the tracking error ``e = xd − x`` pass ``(Rd, R)``.

    Returns:
        ``(..., 3) [rad]``; for ``R_a ≈ (I + [ω×]) R_b`` it equals ``ω`` to first order.
    """
    return -0.5 * torch.linalg.cross(R_a, R_b, dim=-2).sum(dim=-1)


def pose_error_tensor(p_a: torch.Tensor, R_a: torch.Tensor, p_b: torch.Tensor, R_b: torch.Tensor) -> torch.Tensor:
    """Task-space pose difference "a − b", eqs. (114)-(117): ``[p_a − p_b; δϕ(R_a, R_b)]``, ``(..., 6)``;
    the step's kernel (no checks: :func:`pose_error` is the checked call)."""
    return torch.cat([p_a - p_b, orientation_error_tensor(R_a, R_b)], dim=-1)


def rotation_angle_tensor(R_a: torch.Tensor, R_b: torch.Tensor) -> torch.Tensor:
    """Angle ``(...,) [rad]`` in ``[0, π]`` of the rotation ``R_a R_bᵀ`` (the paper's ‖e_ori‖ when
    ``R_a = Rd``): ``2 atan2(‖v‖, |w|)`` of its unit quaternion ``(w, v)`` from pytorch-kinematics'
    ``matrix_to_quaternion`` — exact near zero, where ``acos`` of the trace loses half the digits
    or returns NaN past 1, and near π. No checks (:func:`rotation_angle` is the checked call)."""
    R_a, R_b = torch.broadcast_tensors(torch.as_tensor(R_a), torch.as_tensor(R_b))
    shape = R_a.shape[:-2]
    quat = tf.matrix_to_quaternion((R_a @ R_b.transpose(-1, -2)).reshape(-1, 3, 3))
    angle = 2.0 * torch.atan2(quat[:, 1:].norm(dim=-1), quat[:, 0].abs())
    return angle.reshape(shape)


def _checked(names: tuple[str, ...], *tensors: object) -> list[torch.Tensor]:
    """The public calls' arguments: rotations (:func:`~torch_nnosc._checks.check_rotation`) and
    positions ``(..., 3)``, all of one floating dtype and device, batch shapes that broadcast."""
    out = []
    for name, t in zip(names, tensors, strict=True):
        if name.startswith("R"):
            out.append(check_rotation(t, name))
            continue
        t = t if torch.is_tensor(t) else torch.as_tensor(t, dtype=torch.float64)
        if not t.is_floating_point() or t.ndim < 1 or t.shape[-1] != 3:
            raise ShapeError(f"{name} must be a floating (..., 3) position [m], got {t.dtype} {tuple(t.shape)}")
        out.append(t)
    kinds = {(t.dtype, t.device) for t in out}
    if len(kinds) > 1:
        raise ShapeError(f"{', '.join(names)} must share one dtype and device, got {sorted(map(str, kinds))}")
    try:
        torch.broadcast_shapes(*(t.shape[: -2 if n.startswith("R") else -1] for n, t in zip(names, out, strict=True)))
    except RuntimeError:
        raise ShapeError(f"{', '.join(names)}: batch shapes {[tuple(t.shape) for t in out]} do not broadcast") from None
    return out


def orientation_error(R_a: TensorLike, R_b: TensorLike) -> torch.Tensor:
    """:func:`orientation_error_tensor` (eq. 115) of checked rotations ``R_a, R_b (..., 3, 3)``:
    :class:`~torch_nnosc.errors.ShapeError` for a matrix that is not a rotation, a shape, dtype or
    device that does not fit."""
    return orientation_error_tensor(*_checked(("R_a", "R_b"), R_a, R_b))


def pose_error(p_a: TensorLike, R_a: TensorLike, p_b: TensorLike, R_b: TensorLike) -> torch.Tensor:
    """:func:`pose_error_tensor` (eqs. 114-117) of checked poses: positions ``(..., 3) [m]``, rotations
    ``(..., 3, 3)``; :class:`~torch_nnosc.errors.ShapeError` as :func:`orientation_error`."""
    return pose_error_tensor(*_checked(("p_a", "R_a", "p_b", "R_b"), p_a, R_a, p_b, R_b))


def rotation_angle(R_a: TensorLike, R_b: TensorLike) -> torch.Tensor:
    """:func:`rotation_angle_tensor` of checked rotations (``(...,) [rad]``, in ``[0, π]``)."""
    return rotation_angle_tensor(*_checked(("R_a", "R_b"), R_a, R_b))


def jacobian_dot_from_jacobian(J: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
    """Time derivative ``J̇ = Σ_k ∂J/∂q_k q̇_k (B, 6, n)`` of a revolute chain's basic Jacobian.

    Closed form from ``J (B, 6, n)`` itself, exact (no differencing). Column i of J is
    ``[z_i × d_i; z_i]`` with ``z_i`` the joint axis and ``d_i`` the vector from axis i to the end
    effector; ``d_i⊥ = J_v,i × z_i`` is the part normal to the axis, and the column depends on no
    other part. Axis i is fixed in link i−1, which turns at ``ω_<i = Σ_{k<i} z_k q̇_k``, so
    ``ż_i = ω_<i × z_i``, and the axis point ``p − d_i⊥`` moves at
    ``Σ_{k<i} J_v,k q̇_k − ω_<i × d_i⊥``. Hence
    ``J̇_v,i = ż_i × d_i⊥ + z_i × ḋ_i`` with ``ḋ_i = J_v q̇ − (Σ_{k<i} J_v,k q̇_k − ω_<i × d_i⊥)``.
    """
    Jv, z = J[:, :3, :], J[:, 3:, :]
    w = qd.unsqueeze(1)
    d_perp = torch.linalg.cross(Jv, z, dim=1)
    omega_before = torch.cumsum(z * w, dim=2) - z * w  # exclusive cumulative sum over joints
    v_before = torch.cumsum(Jv * w, dim=2) - Jv * w
    z_dot = torch.linalg.cross(omega_before, z, dim=1)
    v_ee = (Jv * w).sum(dim=2, keepdim=True)
    d_dot = v_ee - v_before + torch.linalg.cross(omega_before, d_perp, dim=1)
    Jv_dot = torch.linalg.cross(z_dot, d_perp, dim=1) + torch.linalg.cross(z, d_dot, dim=1)
    return torch.cat([Jv_dot, z_dot], dim=1)


class Kinematics(nn.Module):
    """Kinematics of a serial arm (default: the embedded PUMA 560).

    The public methods accept tensors, arrays or lists of shape ``(B, n)`` or ``(n,)`` and
    compute in the module's dtype/device (``.to()`` moves it; the pytorch-kinematics chain is
    copied to the new dtype/device on first use). ``*_tensor`` kernels skip the checks.
    """

    q_lower: torch.Tensor  # (n,) [rad] buffers: the joint limits
    q_upper: torch.Tensor

    def __init__(
        self,
        robot: RobotDescription | str | os.PathLike | None = None,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ):
        super().__init__()
        check_dtype(dtype)  # float32/float64, a device that is there: typed errors, as the controllers'
        if device is not None:
            check_device(device)
        # a name or a model file as load_robot takes it (which refuses anything else, typed)
        self.robot = robot if isinstance(robot, RobotDescription) else load_robot("puma560" if robot is None else robot)
        self.n_dof = self.robot.n_dof
        self._base_chain = build_chain(self.robot)
        self._chains: dict[tuple[torch.dtype, torch.device], pk.SerialChain] = {}
        limits = torch.tensor(self.robot.joint_limits, dtype=torch.float64)
        self.register_buffer("q_lower", limits[:, 0].clone().to(dtype=dtype, device=device))
        self.register_buffer("q_upper", limits[:, 1].clone().to(dtype=dtype, device=device))

    @property
    def dtype(self) -> torch.dtype:
        return self.q_lower.dtype

    @property
    def device(self) -> torch.device:
        return self.q_lower.device

    def chain(self) -> pk.SerialChain:
        """The pytorch-kinematics chain in the module's current dtype/device."""
        key = (self.dtype, self.device)
        chain = self._chains.get(key)
        if chain is None:
            chain = copy.deepcopy(self._base_chain).to(dtype=self.dtype, device=self.device)
            self._chains[key] = chain
        return chain

    def _q(self, q: TensorLike, name: str = "q") -> torch.Tensor:
        return as_batch(q, name, self.n_dof, dtype=self.dtype, device=self.device)

    # --- strict kernels: q is (B, n) of the module's dtype/device ----------------------------
    def transforms_tensor(self, q: torch.Tensor) -> torch.Tensor:
        """All frames' world transforms ``(frames, B, 4, 4)`` from one forward-kinematics pass."""
        return self.chain().forward_kinematics_tensor(q)

    def pose_from_transforms(self, T: torch.Tensor) -> Pose:
        Tee = T[self.chain()._serial_eef_frame_idx]
        return Pose(Tee[:, :3, 3], Tee[:, :3, :3])

    def jacobian_from_transforms(self, T: torch.Tensor) -> torch.Tensor:
        """Basic Jacobian ``(B, 6, n)`` from the transforms of :meth:`transforms_tensor`."""
        return self.chain().jacobian_tensor(None, all_transforms=T)

    def fk_jacobian_tensor(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(p (B,3), R (B,3,3), J (B,6,n))`` from one forward-kinematics pass."""
        T = self.transforms_tensor(q)
        p, R = self.pose_from_transforms(T)
        return p, R, self.jacobian_from_transforms(T)

    def fk_tensor(self, q: torch.Tensor) -> Pose:
        return self.pose_from_transforms(self.transforms_tensor(q))

    def jacobian_dot_tensor(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """``J̇(q, q̇) (B, 6, n)``; see :func:`jacobian_dot_from_jacobian`."""
        return jacobian_dot_from_jacobian(self.fk_jacobian_tensor(q)[2], qd)

    # --- forgiving public calls -------------------------------------------------------------
    def forward_kinematics(self, q: TensorLike) -> Pose:
        """End-effector pose ``Pose(p (B,3) [m], R (B,3,3))`` at joint angles ``q (B, n) [rad]``."""
        return self.fk_tensor(self._q(q))

    def jacobian(self, q: TensorLike) -> torch.Tensor:
        """Basic Jacobian ``(B, 6, n)`` in the base frame, rows [linear (m/rad); angular (1)]."""
        return self.fk_jacobian_tensor(self._q(q))[2]

    def fk_jacobian(self, q: TensorLike) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Position ``(B,3)``, rotation ``(B,3,3)`` and Jacobian ``(B,6,n)`` in one pass."""
        return self.fk_jacobian_tensor(self._q(q))

    def jacobian_dot(self, q: TensorLike, qd: TensorLike) -> torch.Tensor:
        """``J̇ (B, 6, n)`` at ``q (B,n) [rad]`` moving with ``q̇ (B,n) [rad/s]``."""
        q = self._q(q)
        return self.jacobian_dot_tensor(
            q, as_batch(qd, "qd", self.n_dof, dtype=self.dtype, device=self.device, batch=q.shape[0])
        )

    def jdot_qdot(self, q: TensorLike, qd: TensorLike) -> torch.Tensor:
        """``J̇ q̇ (B, 6)`` [m/s²; rad/s²]: the task acceleration at ``q̈ = 0`` (enters Bx, eq. 3)."""
        q = self._q(q)
        qd = as_batch(qd, "qd", self.n_dof, dtype=self.dtype, device=self.device, batch=q.shape[0])
        return (self.jacobian_dot_tensor(q, qd) @ qd.unsqueeze(-1)).squeeze(-1)

    def within_limits(self, q: TensorLike, margin: float = 0.0) -> torch.Tensor:
        """``(B,)`` bool: every joint inside its limits shrunk by ``margin`` [rad]."""
        q = self._q(q)
        return ((q >= self.q_lower + margin) & (q <= self.q_upper - margin)).all(dim=-1)
