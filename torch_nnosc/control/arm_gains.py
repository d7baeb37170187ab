"""Gains from the arm: the presets' rule, scaled to a robot's own inertia (issue 24, item 1).

The presets were tuned on the PUMA 560 and carried over unchanged to the UR5e, the Panda and the
FR3. What the four share is their inertia, not their size: every one carries rotor inertia
(``armature`` 0.07-2.3 kg m²), so along their paths

* the translational task-space inertia (eigenvalues of the 3×3 block of Mx) is at least
  ``REFERENCE.translation`` = 3.9 kg (the UR5e),
* the rotational one at least ``REFERENCE.rotation`` = 0.07 kg m² (the FR3), and
* every joint's own inertia ``M_jj`` at least ``REFERENCE.joint`` = 0.075 kg m² (the FR3's wrist: 0.0759),

all with the joint damping over one control period added (``M + D dt``, :func:`arm_inertia`).

An arm published without armature (a Menagerie xArm7, an example-robot-data URDF) sits 10-1000×
below that: its wrist weighs 1e-4-1e-2 kg m².

**Why that breaks the presets.** The learning controllers' force is the networks' output,
``F = M̂x F* + B̂x ẋr + ĝx + τ̂x`` (17), and the laws (71-78) move each output weight at a rate
proportional to the network gain ``F`` (and ``F_rows`` per task axis). On a task axis of inertia
``m`` the weight rate becomes an acceleration rate ``∝ F/m``: the same gains on an axis 500×
lighter close a loop 500× faster, which at 1 kHz is past forward Euler's reach (torque chatter,
then divergence). The posture term of a redundant arm, ``τ₀ = Kp (q_home − q) − Kv q̇_f``, is a
fixed torque per joint: on a joint of inertia ``m`` its discrete loop has ``Kv·dt/m``, 4e-3/0.076
≈ 0.05 on the FR3 but 40 on a 1e-4 kg m² wrist (unstable above ~2; the Lagrangian baseline has the
same term and fails the same way).

**The rule.** Keep the time constants the presets were validated with: scale each task axis's
adaptation rate by its inertia relative to the reference, and each joint's posture gains by its
joint inertia, never up (a heavier arm keeps the presets, as the PUMA's did):

    F_rows[axis] ×= min(1, λ_min(Mx block of the axis) / REFERENCE[block])
    Kp_j, Kv_j  ×= min(1, M_jj / REFERENCE.joint)

The observer (Λ1, Λ2, lD, ẋM) and the task gains of the Lagrangian baseline are rates and
accelerations [1/s, 1/s²]: they do not depend on the inertia and are kept. The inertia is taken at
the home pose and 15 poses around it (within ±0.05 rad per joint), where the presets' paths run.

**Validated range.** The rule was run on four published arms (docs/robots.md: UR10e, xArm7, the
UR10 and Panda URDFs of example-robot-data), down to ``VALIDATED`` (the smallest inertias among
them); an arm below it gets the rule and a warning naming the joint and the figure.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch

from torch_nnosc.model.dynamics import RigidBodyDynamics
from torch_nnosc.model.kinematics import Kinematics
from torch_nnosc.model.robot import RobotDescription

__all__ = ["ArmInertia", "ArmScaling", "REFERENCE", "VALIDATED", "arm_inertia", "arm_scaling"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ArmInertia:
    """The smallest inertias of an arm near its home pose: task-space translation [kg] and rotation
    [kg m²] (eigenvalues of the blocks of Mx), and each joint's own ``M_jj`` [kg m²] ``(n,)``."""

    translation: float
    rotation: float
    joint: np.ndarray


# the embedded arms' smallest values (tests/control/test_arm_gains.py measures them again)
REFERENCE = ArmInertia(translation=3.9, rotation=0.07, joint=np.array([0.075]))
# the smallest the rule was run on (xArm7: 2.53 kg, 0.0021 kg m² at joint 7; UR10 URDF: 5.3e-4 kg m²)
VALIDATED = ArmInertia(translation=2.5, rotation=5e-4, joint=np.array([5e-4]))
_POSES, _SPREAD = 16, 0.1  # poses around home [rad], where the presets' paths run


def arm_inertia(robot: RobotDescription, dt: float = 1e-3, poses: int = _POSES, spread: float = _SPREAD) -> ArmInertia:
    """:class:`ArmInertia` of ``robot`` for a control period ``dt`` [s], at its ``home`` pose and
    ``poses − 1`` seeded poses within ``±spread/2`` rad of it (float64, the model's own M(q), J(q)).

    The joint inertia is ``M(q) + D dt`` (``D`` the joint damping): over one period a joint whose
    viscous friction dominates its inertia answers a torque like a heavier one (its velocity
    settles at ``τ/D`` within the step), which is what the discrete loop sees."""
    kin, dyn = Kinematics(robot), RigidBodyDynamics(robot)
    home = torch.as_tensor(robot.keyframe("home"), dtype=torch.float64)
    gen = torch.Generator().manual_seed(0)
    q = home + spread * (torch.rand(poses, robot.n_dof, generator=gen, dtype=torch.float64) - 0.5)
    q[0] = home
    M = dyn.mass_matrix_tensor(q) + torch.diag(torch.as_tensor(robot.viscous, dtype=torch.float64) * dt)
    J = kin.fk_jacobian_tensor(q)[2]
    Mx = torch.linalg.inv(J @ torch.linalg.solve(M, J.transpose(-1, -2)))
    Mx = 0.5 * (Mx + Mx.transpose(-1, -2))
    return ArmInertia(
        translation=float(torch.linalg.eigvalsh(Mx[:, :3, :3]).min()),
        rotation=float(torch.linalg.eigvalsh(Mx[:, 3:, 3:]).min()),
        joint=torch.diagonal(M, dim1=-2, dim2=-1).min(dim=0).values.numpy(),
    )


@dataclass(frozen=True)
class ArmScaling:
    """What the rule does to the presets for one arm: ``rows (6,)`` multiplies every network's
    ``F_rows``, ``joints (n,)`` the posture gains ``Kp``, ``Kv``; all 1 for an arm within the reference."""

    inertia: ArmInertia
    rows: np.ndarray
    joints: np.ndarray

    @property
    def changes(self) -> bool:
        return bool(np.any(self.rows < 1) or np.any(self.joints < 1))

    def summary(self, name: str, networks: bool = True) -> str:
        """One line for the log: the inertias against the reference and the factors applied (the
        networks' only where the controller has networks)."""
        i, r = self.inertia, REFERENCE
        light = int(np.argmin(i.joint))
        return (
            f"gains from the arm ({name}): task-space inertia ≥ {i.translation:.3g} kg / {i.rotation:.3g} kg m² "
            f"(presets: {r.translation:g} / {r.rotation:g}), lightest joint {light + 1} {i.joint[light]:.3g} kg m² "
            f"({r.joint[0]:g})"
            + (
                f"; networks' F_rows × [{self.rows[0]:.3g}, {self.rows[3]:.3g}] (translation, rotation)"
                if networks
                else ""
            )
            + (
                f"; posture Kp, Kv × [{', '.join(f'{v:.3g}' for v in self.joints)}]"
                if len(self.joints) > 6 and np.any(self.joints < 1)
                else ""
            )
        )


def arm_scaling(robot: RobotDescription, dt: float = 1e-3, inertia: ArmInertia | None = None) -> ArmScaling:
    """The rule of this module for ``robot`` at the control period ``dt`` [s] (module docstring)."""
    inertia = inertia or arm_inertia(robot, dt)
    _warn_outside(robot, inertia)
    t = min(1.0, inertia.translation / REFERENCE.translation)
    r = min(1.0, inertia.rotation / REFERENCE.rotation)
    joints = np.minimum(1.0, inertia.joint / REFERENCE.joint[0])
    return ArmScaling(inertia, np.array([t, t, t, r, r, r]), joints)


def _warn_outside(robot: RobotDescription, inertia: ArmInertia) -> None:
    """One warning per figure below the range the rule was run on, naming it (and the joint)."""
    v = VALIDATED
    if inertia.translation < v.translation:
        log.warning(
            "%s: translational task-space inertia %.3g kg is below the %g kg the gains rule was validated on "
            "(docs/robots.md); check the first passes",
            robot.name,
            inertia.translation,
            v.translation,
        )
    if inertia.rotation < v.rotation:
        log.warning(
            "%s: rotational task-space inertia %.3g kg m² is below the %g kg m² the gains rule was validated on "
            "(docs/robots.md); check the first passes",
            robot.name,
            inertia.rotation,
            v.rotation,
        )
    for j in np.flatnonzero(inertia.joint < v.joint[0]):
        log.warning(
            "%s: joint %d (%s) inertia %.3g kg m² is below the %g kg m² the gains rule was validated on "
            "(docs/robots.md); check the first passes",
            robot.name,
            j + 1,
            robot.joint_names[j],
            inertia.joint[j],
            v.joint[0],
        )
