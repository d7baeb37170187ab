"""The plain tensor types that cross layers: an end-effector :class:`Pose` and a desired
:class:`TaskTarget`. They sit below everything that produces or consumes them (kinematics,
trajectories, controllers), so none of those depends on another for a type.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from torch_nnosc._checks import check_rotation
from torch_nnosc.errors import ShapeError

__all__ = ["Pose", "TaskTarget"]


class Pose(NamedTuple):
    """End-effector pose: position ``p: (B, 3) [m]`` and rotation ``R: (B, 3, 3)`` whose columns
    are the tool axes in the base frame (eq. 113)."""

    p: torch.Tensor
    R: torch.Tensor


class TaskTarget(NamedTuple):
    """Desired task-space point: pose ``(p (…,3) [m], R (…,3,3))``, ``ẋd (…,6)``, ``ẍd (…,6)``
    with rows [linear (m/s, m/s²); angular (rad/s, rad/s²)].

    A plain named tuple: making one checks nothing (loops make one per tick, and a preallocated
    target is filled in place after it is made). :meth:`hold` and the trajectories check what they
    are given, and a controller's step refuses a target whose ``R`` is not a rotation.
    """

    p: torch.Tensor
    R: torch.Tensor
    xd_dot: torch.Tensor
    xd_ddot: torch.Tensor

    @classmethod
    def hold(cls, p: torch.Tensor, R: torch.Tensor) -> TaskTarget:
        """A resting target: hold the pose ``p (3,) or (B, 3) [m]``, ``R (3, 3) or (B, 3, 3)`` with
        ``ẋd = ẍd = 0``; one pose is given a batch of 1 (a controller broadcasts it to its robots).

        Raises :class:`ShapeError` for shapes that do not fit, non-floating or non-finite values, or an
        ``R`` that is not a rotation (``RᵀR = I``, ``det R = +1``).
        """
        try:
            p, R = torch.as_tensor(p), torch.as_tensor(R)
        except (TypeError, ValueError, RuntimeError) as exc:
            raise ShapeError(f"TaskTarget.hold: p and R must be numbers (tensors or arrays): {exc}") from None
        if p.ndim == 1:
            p = p.unsqueeze(0)
        if R.ndim == 2:
            R = R.unsqueeze(0)
        batches = {p.shape[0], R.shape[0]} if p.ndim == 2 and R.ndim == 3 else {0, -1}
        if p.ndim != 2 or p.shape[1] != 3 or R.shape[1:] != (3, 3) or (len(batches) > 1 and 1 not in batches):
            raise ShapeError(
                f"TaskTarget.hold: p must be (3,) or (B, 3) [m] and R (3, 3) or (B, 3, 3) (one B, or 1), "
                f"got p {tuple(p.shape)} and R {tuple(R.shape)}"
            )
        if not (p.is_floating_point() and R.is_floating_point()) or p.dtype != R.dtype or p.device != R.device:
            raise ShapeError(
                f"TaskTarget.hold: p and R must be floating point of one dtype and device, got {p.dtype} on "
                f"{p.device} and {R.dtype} on {R.device}"
            )
        check_rotation(R, "TaskTarget.hold: R")
        if p.device.type == "meta" or not bool(torch.isfinite(p).all()):
            raise ShapeError(f"TaskTarget.hold: p must be finite, got {p.flatten()[:6].tolist()}")
        zeros = torch.zeros(p.shape[0], 6, dtype=p.dtype, device=p.device)
        return cls(p, R, zeros, zeros.clone())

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
