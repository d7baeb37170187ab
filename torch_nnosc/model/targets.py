"""The plain tensor types that cross layers: an end-effector :class:`Pose` and a desired
:class:`TaskTarget`. They sit below everything that produces or consumes them (kinematics,
trajectories, controllers), so none of those depends on another for a type.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

__all__ = ["Pose", "TaskTarget"]


class Pose(NamedTuple):
    """End-effector pose: position ``p: (B, 3) [m]`` and rotation ``R: (B, 3, 3)`` whose columns
    are the tool axes in the base frame (eq. 113)."""

    p: torch.Tensor
    R: torch.Tensor


class TaskTarget(NamedTuple):
    """Desired task-space point: pose ``(p (…,3) [m], R (…,3,3))``, ``ẋd (…,6)``, ``ẍd (…,6)``
    with rows [linear (m/s, m/s²); angular (rad/s, rad/s²)]."""

    p: torch.Tensor
    R: torch.Tensor
    xd_dot: torch.Tensor
    xd_ddot: torch.Tensor

    def row(self, k: int, batch: int) -> TaskTarget:
        """Sample ``k`` of a sampled trajectory, expanded to ``batch`` robots."""
        return TaskTarget(
            self.p[k : k + 1].expand(batch, 3),
            self.R[k : k + 1].expand(batch, 3, 3),
            self.xd_dot[k : k + 1].expand(batch, 6),
            self.xd_ddot[k : k + 1].expand(batch, 6),
        )

    def to(self, dtype: torch.dtype, device: torch.device | str = "cpu") -> TaskTarget:
        return TaskTarget(*(x.to(dtype=dtype, device=device) for x in self))
