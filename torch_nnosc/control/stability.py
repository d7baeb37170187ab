"""Proposition 4.1 of the paper, evaluated for a robot along a path (information, not a check).

    Λ1,min > C1 / Mx,min                                  (79)
    lD,min > (Mx,max Λ1,max + 3 C1) / Mx,min              (80)

with ``Mx,min / Mx,max`` the smallest / largest eigenvalue of ``Mx(q)`` over the motion and
``C1 > 0`` the unknown growth constant of the networks' approximation error (eq. 68). Since C1 is
not known, the report gives the largest C1 for which (79) holds and the lD that (80) needs at
the most favourable ``C1 → 0``: a lower bound on the observer gain the proof asks for. The
presets run with far smaller lD; their stability is shown by runs, not by this sufficient
condition (see the README).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from torch_nnosc._checks import gain_tensor, positive_int
from torch_nnosc.control.specs import ObserverGains
from torch_nnosc.model.dynamics import TaskSpaceDynamics
from torch_nnosc.model.robot import RobotDescription

__all__ = ["Proposition41", "proposition_4_1"]


@dataclass(frozen=True)
class Proposition41:
    """The numbers of conditions (79)-(80) along a path (worst robot of a per-robot gain batch)."""

    Mx_min: float  # smallest eigenvalue of Mx(q) on the path [kg or kg m², mixed units as in the paper]
    Mx_max: float  # largest eigenvalue
    lambda_1_min: float  # [1/s]
    lambda_1_max: float
    l_D_min: float  # [1/s]
    C1_max_for_79: float  # (79) holds for every C1 below this: Λ1,min · Mx,min
    l_D_needed_80: float  # (80) with C1 → 0: Mx,max Λ1,max / Mx,min
    holds_80: bool  # l_D_min > l_D_needed_80 (necessary for (80) at any C1 > 0)

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        verdict = "holds" if self.holds_80 else "does not hold"
        return (
            f"Proposition 4.1 along the path: eig(Mx) in [{self.Mx_min:.3g}, {self.Mx_max:.3g}]; "
            f"(79) holds for C1 < {self.C1_max_for_79:.3g}; (80) needs lD > {self.l_D_needed_80:.4g} 1/s "
            f"even at C1 -> 0, the gains have lD = {self.l_D_min:.4g} 1/s: it {verdict} "
            "(a sufficient condition; stability of the presets is shown by runs)"
        )


def proposition_4_1(
    robot: RobotDescription, q_path: torch.Tensor, gains: ObserverGains, batch: int = 1
) -> Proposition41:
    """Evaluate (79)-(80) for ``robot`` over the joint path ``q_path (K, n) [rad]``."""
    batch = positive_int(batch, "batch")
    model = TaskSpaceDynamics(robot, check_singular=False)
    q = torch.as_tensor(q_path, dtype=torch.float64).reshape(-1, robot.n_dof)
    eig = torch.linalg.eigvalsh(model.mass(q))
    lo, hi = float(eig.min()), float(eig.max())
    L1 = gain_tensor(gains.lambda_1, "lambda_1", batch, 6)
    lD = gain_tensor(gains.l_D, "l_D", batch, 6)
    L1_min, L1_max, lD_min = float(L1.min()), float(L1.max()), float(lD.min())
    needed = hi * L1_max / lo
    return Proposition41(lo, hi, L1_min, L1_max, lD_min, L1_min * lo, needed, lD_min > needed)
