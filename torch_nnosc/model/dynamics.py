"""Rigid-body dynamics of the arm from its description, in joint space and task space (eqs. 1-5).

Joint space:  ``M(q) q̈ + B(q, q̇) q̇ + g(q) + τ_fric(q̇) = τ``, computed by a batched
recursive Newton-Euler pass (RNEA) over the same bodies MuJoCo simulates, with the rotor
inertia (armature) on the diagonal of M. ``B(q, q̇)`` is the Christoffel-symbol Coriolis matrix,
the one for which ``Ṁ − 2B`` is skew-symmetric.

Task space (eqs. 2-5), with J the basic Jacobian at the end-effector site:

    Mx = J⁻ᵀ M J⁻¹,   Bx = [J⁻ᵀ B − Mx J̇] J⁻¹,   gx = J⁻ᵀ g,   τx = J⁻ᵀ τ_fric

For a redundant arm (n > 6) the same terms use the dynamically consistent inverse
``J̄ = M⁻¹ Jᵀ Mx`` (Khatib 1987) in place of ``J⁻¹``: ``Mx = (J M⁻¹ Jᵀ)⁻¹``, ``gx = J̄ᵀ g``,
``τx = J̄ᵀ τ_fric``, ``Bx = J̄ᵀ B J̄ − Mx J̇ J̄``; for n = 6 they reduce to eqs. (2)-(5).

These are the ground truth of the Lagrangian baseline and the reference the networks' estimates
are compared with. None of them knows the plant's payload.

Units: q [rad], q̇ [rad/s], τ [N m]; task forces F = [force (N); moment (N m)].
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pytorch_kinematics.transforms as tf
import torch
from torch import nn

from torch_nnosc._checks import TensorLike, as_batch, check_device, check_dtype
from torch_nnosc.model.friction import friction_torque
from torch_nnosc.model.kinematics import Kinematics, jacobian_dot_from_jacobian
from torch_nnosc.model.linalg import jacobian_inverse_tensor, raise_if_singular, spd_inverse
from torch_nnosc.model.robot import RobotDescription, load_robot

__all__ = ["RigidBodyDynamics", "TaskSpaceDynamics", "TaskSpaceTerms"]


def _cross_matrix(axis: torch.Tensor) -> torch.Tensor:
    """``[a×]`` for each row of ``axis (n, 3)`` -> ``(n, 3, 3)``."""
    x, y, z = axis.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack(
        [torch.stack([zero, -z, y], -1), torch.stack([z, zero, -x], -1), torch.stack([-y, x, zero], -1)], -2
    )


def _mv(R: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    return (R @ v.unsqueeze(-1)).squeeze(-1)


def _mtv(R: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    return (R.transpose(-1, -2) @ v.unsqueeze(-1)).squeeze(-1)


class RigidBodyDynamics(nn.Module):
    """Joint-space dynamics ``M(q)``, ``B(q, q̇) q̇``, ``g(q)`` and ``τ_fric(q̇)`` of a serial arm.

    All model parameters are buffers (``.to()`` moves them). Public methods take ``q, q̇, q̈``
    as ``(B, n)`` or ``(n,)`` and return ``(B, n)`` / ``(B, n, n)``.
    """

    # buffers (shapes for n joints)
    link_pos: torch.Tensor  # (n, 3)
    axis: torch.Tensor  # (n, 3)
    link_rot: torch.Tensor  # (n, 3, 3)
    axis_cross: torch.Tensor  # (n, 3, 3)
    axis_cross2: torch.Tensor  # (n, 3, 3)
    mass: torch.Tensor  # (n,)
    com: torch.Tensor  # (n, 3)
    inertia: torch.Tensor  # (n, 3, 3)
    armature: torch.Tensor  # (n,)
    gravity_vector: torch.Tensor  # (3,)
    viscous: torch.Tensor  # (n,)
    coulomb_pos: torch.Tensor  # (n,)
    coulomb_neg: torch.Tensor  # (n,)
    stiction: torch.Tensor  # (n,)
    stribeck_decay: torch.Tensor  # (n,)

    def __init__(
        self,
        robot: RobotDescription | None = None,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ):
        super().__init__()
        check_dtype(dtype)
        if device is not None:
            check_device(device)
        self.robot = robot if isinstance(robot, RobotDescription) else load_robot("puma560" if robot is None else robot)
        self.n_dof = self.robot.n_dof
        links = self.robot.links

        def buf(name: str, values: object) -> None:
            self.register_buffer(
                name, torch.tensor(np.array(values), dtype=torch.float64).to(dtype=dtype, device=device)
            )

        buf("link_pos", [lk.pos for lk in links])  # (n, 3) joint frame origin in the previous frame
        buf("axis", [lk.axis for lk in links])  # (n, 3)
        # constant parts of each joint's rotation R0 Rodrigues(axis, q) = R0 (I + sin q K + (1 - cos q) K²)
        quat = torch.tensor(np.array([lk.quat for lk in links]), dtype=torch.float64)
        K = _cross_matrix(torch.tensor(np.array([lk.axis for lk in links]), dtype=torch.float64))
        self.register_buffer("link_rot", tf.quaternion_to_matrix(quat).to(dtype=dtype, device=device))  # (n, 3, 3) R0
        self.register_buffer("axis_cross", K.to(dtype=dtype, device=device))  # (n, 3, 3) K
        self.register_buffer("axis_cross2", (K @ K).to(dtype=dtype, device=device))  # (n, 3, 3) K²
        buf("mass", [lk.mass for lk in links])  # (n,)
        buf("com", [lk.com for lk in links])  # (n, 3)
        buf("inertia", [lk.inertia for lk in links])  # (n, 3, 3) about the COM
        buf("armature", self.robot.armature)
        buf("gravity_vector", self.robot.gravity)
        buf("viscous", self.robot.viscous)
        buf("coulomb_pos", self.robot.coulomb_pos)
        buf("coulomb_neg", self.robot.coulomb_neg)
        buf("stiction", self.robot.stiction)
        buf("stribeck_decay", self.robot.stribeck_decay)

    @property
    def dtype(self) -> torch.dtype:
        return self.mass.dtype

    @property
    def device(self) -> torch.device:
        return self.mass.device

    def _vec(self, x: TensorLike, name: str, batch: int | None = None) -> torch.Tensor:
        return as_batch(x, name, self.n_dof, dtype=self.dtype, device=self.device, batch=batch)

    # --- kernel --------------------------------------------------------------------------
    def rnea_tensor(self, q: torch.Tensor, qd: torch.Tensor, qdd: torch.Tensor, gravity: bool = True) -> torch.Tensor:
        """Inverse dynamics ``τ = M q̈ + B q̇ + [g]`` (no friction), recursive Newton-Euler, ``(B, n)``."""
        B, n = q.shape
        zeros = q.new_zeros(B, 3)
        eye = torch.eye(3, dtype=q.dtype, device=q.device)
        s, c = torch.sin(q)[:, :, None, None], torch.cos(q)[:, :, None, None]
        rot = self.link_rot @ (eye + s * self.axis_cross + (1 - c) * self.axis_cross2)  # (B, n, 3, 3) parent <- body
        w, wd = zeros, zeros
        vd = (-self.gravity_vector).expand(B, 3) if gravity else zeros
        rots, forces, moments = [], [], []
        for i in range(n):
            R = rot[:, i]
            a = self.axis[i]
            p = self.link_pos[i]
            vd = _mtv(
                R,
                vd
                + torch.linalg.cross(wd, p.expand(B, 3), dim=-1)
                + torch.linalg.cross(w, torch.linalg.cross(w, p.expand(B, 3), dim=-1), dim=-1),
            )
            w_parent = _mtv(R, w)
            w = w_parent + a * qd[:, i : i + 1]
            wd = _mtv(R, wd) + torch.linalg.cross(w_parent, a * qd[:, i : i + 1], dim=-1) + a * qdd[:, i : i + 1]
            c = self.com[i].expand(B, 3)
            vdc = (
                vd + torch.linalg.cross(wd, c, dim=-1) + torch.linalg.cross(w, torch.linalg.cross(w, c, dim=-1), dim=-1)
            )
            inertia = self.inertia[i]
            rots.append(R)
            forces.append(self.mass[i] * vdc)
            moments.append(_mv(inertia, wd) + torch.linalg.cross(w, _mv(inertia, w), dim=-1))
        tau = []
        F, N = zeros, zeros
        for i in reversed(range(n)):
            if i + 1 < n:
                Fc = _mv(rots[i + 1], F)
                Nc = _mv(rots[i + 1], N) + torch.linalg.cross(self.link_pos[i + 1].expand(B, 3), Fc, dim=-1)
            else:
                Fc, Nc = zeros, zeros
            F = forces[i] + Fc
            N = moments[i] + Nc + torch.linalg.cross(self.com[i].expand(B, 3), forces[i], dim=-1)
            tau.append((N * self.axis[i]).sum(-1) + self.armature[i] * qdd[:, i])
        return torch.stack(tau[::-1], dim=-1)

    def mass_matrix_tensor(self, q: torch.Tensor) -> torch.Tensor:
        B, n = q.shape
        eye = torch.eye(n, dtype=q.dtype, device=q.device)
        qr = q.repeat_interleave(n, dim=0)
        cols = self.rnea_tensor(qr, torch.zeros_like(qr), eye.repeat(B, 1), gravity=False)
        return cols.reshape(B, n, n).transpose(-1, -2)

    def coriolis_matrix_tensor(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """Christoffel Coriolis matrix by polarisation: ``B(q,q̇) e_j = ¼[h(q̇+e_j) − h(q̇−e_j)]``
        with ``h(v) = B(q, v) v`` the (exactly quadratic) velocity product term of the RNEA."""
        B, n = q.shape
        eye = torch.eye(n, dtype=q.dtype, device=q.device)
        qr = q.repeat_interleave(2 * n, dim=0)
        v = qd.repeat_interleave(2 * n, dim=0) + torch.cat([eye, -eye], dim=0).repeat(B, 1)
        h = self.rnea_tensor(qr, v, torch.zeros_like(qr), gravity=False).reshape(B, 2, n, n)
        return (0.25 * (h[:, 0] - h[:, 1])).transpose(-1, -2)

    # --- public ---------------------------------------------------------------------------
    def inverse_dynamics(
        self, q: TensorLike, qd: TensorLike, qdd: TensorLike, gravity: bool = True, friction: bool = False
    ) -> torch.Tensor:
        """``τ = M q̈ + B q̇ + g [+ τ_fric]`` (eq. 1 in joint space), ``(B, n) [N m]``."""
        q = self._vec(q, "q")
        qd = self._vec(qd, "qd", q.shape[0])
        tau = self.rnea_tensor(q, qd, self._vec(qdd, "qdd", q.shape[0]), gravity=gravity)
        return tau + self.friction_tensor(qd) if friction else tau

    def mass_matrix(self, q: TensorLike) -> torch.Tensor:
        """Joint-space inertia ``M(q) (B, n, n) [kg m²]`` including the rotor inertia."""
        return self.mass_matrix_tensor(self._vec(q, "q"))

    def gravity(self, q: TensorLike) -> torch.Tensor:
        """``g(q) (B, n) [N m]``: the joint torque that holds the arm still at ``q``."""
        q = self._vec(q, "q")
        return self.rnea_tensor(q, torch.zeros_like(q), torch.zeros_like(q), gravity=True)

    def coriolis_force(self, q: TensorLike, qd: TensorLike) -> torch.Tensor:
        """``B(q, q̇) q̇ (B, n) [N m]``, the centrifugal and Coriolis torques."""
        q = self._vec(q, "q")
        return self.rnea_tensor(q, self._vec(qd, "qd", q.shape[0]), torch.zeros_like(q), gravity=False)

    def coriolis_matrix(self, q: TensorLike, qd: TensorLike) -> torch.Tensor:
        """Christoffel Coriolis matrix ``B(q, q̇) (B, n, n)``; ``Ṁ − 2B`` is skew-symmetric."""
        q = self._vec(q, "q")
        return self.coriolis_matrix_tensor(q, self._vec(qd, "qd", q.shape[0]))

    def friction_tensor(self, qd: torch.Tensor, smoothing_velocity: float = 0.0) -> torch.Tensor:
        return friction_torque(
            qd, self.viscous, self.coulomb_pos, self.coulomb_neg, self.stiction, self.stribeck_decay, smoothing_velocity
        )

    def friction(self, qd: TensorLike, smoothing_velocity: float = 0.0) -> torch.Tensor:
        """Joint friction of eq. (6), ``(B, n) [N m]`` (see :mod:`torch_nnosc.model.friction`)."""
        return self.friction_tensor(self._vec(qd, "qd"), smoothing_velocity)


class TaskSpaceTerms(NamedTuple):
    """The model's task-space terms at one state (eqs. 2-5), batch-first."""

    Mx: torch.Tensor  # (B, 6, 6) [kg; kg m; kg m²]
    Bx_xd: torch.Tensor  # (B, 6) Bx ẋ [N; N m]
    gx: torch.Tensor  # (B, 6) [N; N m]
    tau_x: torch.Tensor  # (B, 6) [N; N m]
    J: torch.Tensor  # (B, 6, n)


class TaskSpaceDynamics(nn.Module):
    """Operational-space dynamics (eqs. 1-5) of the model, from :class:`RigidBodyDynamics` and
    :class:`~torch_nnosc.model.kinematics.Kinematics`.

    ``J⁻¹`` comes from :func:`~torch_nnosc.model.linalg.jacobian_inverse_tensor`; a pose whose
    ``σ̲(J) < min_singular_value`` raises :class:`~torch_nnosc.errors.SingularityError` unless
    ``check_singular=False``, so a pose near a singularity never returns silent garbage.
    """

    def __init__(
        self,
        robot: RobotDescription | None = None,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
        min_singular_value: float = 1e-3,
        check_singular: bool = True,
    ):
        super().__init__()
        robot = robot if isinstance(robot, RobotDescription) else load_robot("puma560" if robot is None else robot)
        self.kinematics = Kinematics(robot, dtype=dtype, device=device)
        self.joint = RigidBodyDynamics(robot, dtype=dtype, device=device)
        self.min_singular_value = float(min_singular_value)
        self.check_singular = bool(check_singular)

    @property
    def dtype(self) -> torch.dtype:
        return self.joint.dtype

    def _inverses(self, J: torch.Tensor, M: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(Mx (B,6,6), J̄ (B,n,6))``: eq. (2) and the inverse that maps joint terms to task terms."""
        J_inv, sigma = jacobian_inverse_tensor(J)
        if self.check_singular:
            raise_if_singular(sigma, self.min_singular_value)
        if J.shape[-1] == J.shape[-2]:
            Mx = J_inv.transpose(-1, -2) @ M @ J_inv
            J_bar = J_inv
        else:
            M_inv_JT = spd_inverse(M) @ J.transpose(-1, -2)  # NaN, never an exception, where not PD
            Mx = spd_inverse(J @ M_inv_JT)
            J_bar = M_inv_JT @ Mx
        return 0.5 * (Mx + Mx.transpose(-1, -2)), J_bar

    def mass(self, q: TensorLike) -> torch.Tensor:
        """``Mx(q) (B, 6, 6)``, eq. (2): ``J⁻ᵀ M J⁻¹`` (``(J M⁻¹ Jᵀ)⁻¹`` for n > 6)."""
        q = self.joint._vec(q, "q")
        return self._inverses(self.kinematics.jacobian(q), self.joint.mass_matrix_tensor(q))[0]

    def coriolis(self, q: TensorLike, qd: TensorLike) -> torch.Tensor:
        """``Bx(q, q̇) = [J̄ᵀ B − Mx J̇] J̄ (B, 6, 6)``, eq. (3) (``J̄ = J⁻¹`` for n = 6).

        For n > 6 this is the task-space Coriolis matrix of the motion ``q̇ = J̄ ẋ`` without
        self-motion; with null-space velocity use :meth:`terms` (its ``Bx_xd`` is exact)."""
        q = self.joint._vec(q, "q")
        qd = self.joint._vec(qd, "qd", q.shape[0])
        J = self.kinematics.jacobian(q)
        Mx, J_bar = self._inverses(J, self.joint.mass_matrix_tensor(q))
        inner = J_bar.transpose(-1, -2) @ self.joint.coriolis_matrix_tensor(q, qd) - Mx @ jacobian_dot_from_jacobian(
            J, qd
        )
        return inner @ J_bar

    def coriolis_task(self, q: TensorLike, y: TensorLike) -> torch.Tensor:
        """``Bx(q, y) (B, 6, 6)`` as a function of a task velocity ``y (B, 6)`` (Property 3.2)."""
        q = self.joint._vec(q, "q")
        y = as_batch(y, "y", 6, dtype=self.dtype, device=self.joint.device, batch=q.shape[0])
        J = self.kinematics.jacobian(q)
        J_bar = self._inverses(J, self.joint.mass_matrix_tensor(q))[1]
        return self.coriolis(q, (J_bar @ y.unsqueeze(-1)).squeeze(-1))

    def gravity(self, q: TensorLike) -> torch.Tensor:
        """``gx(q) = J̄ᵀ g (B, 6)``, eq. (4)."""
        q = self.joint._vec(q, "q")
        J_bar = self._inverses(self.kinematics.jacobian(q), self.joint.mass_matrix_tensor(q))[1]
        return (J_bar.transpose(-1, -2) @ self.joint.gravity(q).unsqueeze(-1)).squeeze(-1)

    def terms_tensor(self, q: torch.Tensor, qd: torch.Tensor, J: torch.Tensor | None = None) -> TaskSpaceTerms:
        """All task-space terms at ``(q, q̇)``; ``Bx ẋ = J̄ᵀ B q̇ − Mx J̇ q̇`` (eq. 3 times ẋ = J q̇)."""
        if J is None:
            J = self.kinematics.fk_jacobian_tensor(q)[2]
        Mx, J_bar = self._inverses(J, self.joint.mass_matrix_tensor(q))
        J_bar_T = J_bar.transpose(-1, -2)
        Jdqd = (jacobian_dot_from_jacobian(J, qd) @ qd.unsqueeze(-1)).squeeze(-1)
        zero = torch.zeros_like(q)
        Bqd = self.joint.rnea_tensor(q, qd, zero, gravity=False)
        g = self.joint.rnea_tensor(q, zero, zero, gravity=True)

        def task(v: torch.Tensor) -> torch.Tensor:
            return (J_bar_T @ v.unsqueeze(-1)).squeeze(-1)

        Bx_xd = task(Bqd) - (Mx @ Jdqd.unsqueeze(-1)).squeeze(-1)
        return TaskSpaceTerms(Mx, Bx_xd, task(g), task(self.joint.friction_tensor(qd)), J)

    def terms(self, q: TensorLike, qd: TensorLike) -> TaskSpaceTerms:
        """:class:`TaskSpaceTerms` ``(Mx, Bx ẋ, gx, τx, J)`` at ``q (B,n) [rad]``, ``q̇ (B,n) [rad/s]``."""
        q = self.joint._vec(q, "q")
        return self.terms_tensor(q, self.joint._vec(qd, "qd", q.shape[0]))

    def inverse_dynamics(self, q: TensorLike, qd: TensorLike, xdd: TensorLike) -> torch.Tensor:
        """Task force ``F = Mx ẍ + Bx ẋ + gx + τx (B, 6)``, eq. (1), for ``ẍ (B, 6)``."""
        t = self.terms(q, qd)
        xdd = as_batch(xdd, "xdd", 6, dtype=self.dtype, device=self.joint.device, batch=t.J.shape[0])
        return (t.Mx @ xdd.unsqueeze(-1)).squeeze(-1) + t.Bx_xd + t.gx + t.tau_x
