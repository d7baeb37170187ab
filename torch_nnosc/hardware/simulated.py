"""The simulated plant behind the robot interface: ``sim://`` in ``nnosc run``.

:class:`SimulatedRobot` steps a :class:`~torch_nnosc.sim.plant.Plant` of one arm one control
period per tick, as fast as it can or paced to the wall clock. Like a Franka it can add gravity
itself (``gravity_compensated``), so a warm-up in simulation sees what the real robot does. For
tests it injects the faults a real robot shows (:class:`Faults`): a late tick (the plant runs on
with the old torque while the client is stalled, and ``period`` says so), a stale reading (the
same ``q`` again) and a dropped write (the torque of the previous tick is held).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from torch_nnosc.errors import ConfigError, NonFiniteError, RobotError
from torch_nnosc.hardware.interface import Reading, RobotInterface
from torch_nnosc.model.robot import RobotDescription
from torch_nnosc.sim.plant import Plant

__all__ = ["SimulatedRobot", "Faults"]


@dataclass
class Faults:
    """Faults to inject, by tick (counted from the first :meth:`SimulatedRobot.read`, from 0).

    ``late``: tick -> seconds the tick comes late (the plant keeps stepping with the torque it
    had, in whole periods); ``stale``: ticks whose reading repeats the previous one; ``dropped``:
    ticks whose write is lost; ``disconnect_at``: the tick from which ``read`` raises
    :class:`~torch_nnosc.errors.RobotError` (a lost connection).
    """

    late: dict[int, float] = field(default_factory=dict)
    stale: set[int] = field(default_factory=set)
    dropped: set[int] = field(default_factory=set)
    disconnect_at: int | None = None


class SimulatedRobot(RobotInterface):
    """One simulated arm behind :class:`RobotInterface`.

    Args:
        robot: an embedded robot's name, a model path or a description (default the PUMA 560).
        rate_hz: ticks per second (the plant's control period is ``1 / rate_hz``).
        realtime: pace ticks to the wall clock (as a robot does); else step as fast as possible.
        gravity_compensated: add ``g(q)`` to every command, as a Franka does; default the robot's fact.
        q0: ``(n,) [rad]`` the start pose (default the ``home`` keyframe).
        faults: faults to inject (tests).
        **plant_kwargs: the rest of :class:`~torch_nnosc.sim.plant.Plant`'s arguments
            (friction, quantize, noise_std, payload_mass, ...).
    """

    def __init__(
        self,
        robot: RobotDescription | str | os.PathLike | None = None,
        *,
        rate_hz: float = 1000.0,
        realtime: bool = False,
        gravity_compensated: bool | None = None,
        q0: np.ndarray | None = None,
        faults: Faults | None = None,
        **plant_kwargs: Any,
    ):
        if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) or not 0 < rate_hz <= 1e5:
            raise ConfigError(f"rate_hz must be a number in (0, 100000] Hz, got {rate_hz!r}")
        self.plant = Plant(
            1,
            robot,
            control_period=1.0 / float(rate_hz),
            gravity_compensated=gravity_compensated,
            **plant_kwargs,
        )
        self.description = self.plant.robot
        self._rate = float(rate_hz)
        self.realtime = bool(realtime)
        self.faults = faults or Faults()
        self._tau = torch.zeros(1, self.n_joints, dtype=torch.float64)
        self._q = np.zeros(self.n_joints)  # the array handed out by read (reused)
        self._reading = self.plant.reset(q0).numpy()[0].copy()
        self.tick = -1
        self._closed = False
        self._next = 0.0
        self.writes = 0

    @property
    def rate_hz(self) -> float:
        return self._rate

    @property
    def paced(self) -> bool:
        return self.realtime

    @property
    def torque_limits(self) -> np.ndarray:
        return self.plant.torque_limit.copy()

    @property
    def gravity_compensated(self) -> bool:
        return self.plant.gravity_compensated

    def initial_q(self) -> np.ndarray:
        return self._reading.copy()

    def read(self) -> Reading:
        if self._closed:
            raise RobotError("the simulated robot is closed")
        self.tick += 1
        f = self.faults
        if f.disconnect_at is not None and self.tick >= f.disconnect_at:
            raise RobotError(f"the simulated robot dropped the connection at tick {self.tick} (injected)")
        periods = 1
        if self.tick > 0:
            late = f.late.get(self.tick, 0.0)
            periods += int(round(late * self._rate))
            try:
                for _ in range(periods):  # the robot runs on with the torque it has while the client stalls
                    self._reading = self.plant.step(self._tau).numpy()[0]
            except NonFiniteError as exc:  # a real arm would have stopped itself: the robot is gone
                self._closed = True
                raise RobotError(f"the simulated arm diverged at tick {self.tick}: {exc}") from exc
        if self.realtime:
            self._pace(periods)
        if self.tick not in f.stale:
            self._q[:] = self._reading
        return Reading(self.plant.time, self._q, periods / self._rate if self.tick > 0 else 0.0)

    def _pace(self, periods: int) -> None:
        now = time.perf_counter()
        if self.tick == 0:
            self._next = now
            return
        self._next += periods / self._rate
        while True:  # sleep most of the wait, spin the last 200 µs (sleep overshoots by ~60 µs here)
            left = self._next - time.perf_counter()
            if left <= 0:
                break
            if left > 2e-4:
                time.sleep(left - 2e-4)
        if time.perf_counter() - self._next > 0.1:  # far behind (a stalled client): do not catch up in a burst
            self._next = time.perf_counter()

    def write(self, tau: np.ndarray) -> None:
        if self._closed:
            raise RobotError("the simulated robot is closed")
        if self.tick in self.faults.dropped:
            return
        self._tau.numpy()[0] = tau
        self.writes += 1

    def close(self) -> None:
        self._closed = True

    def ground_truth_q(self) -> np.ndarray:
        """``(n,) [rad]`` the plant's true joint angles (tests)."""
        return self.plant.ground_truth().q.numpy()[0].copy()
