"""The robot interface: what the online loop needs of an arm, and nothing more.

A robot clocks the loop: :meth:`RobotInterface.read` blocks until the robot's next tick and
returns the joint positions it measured then; :meth:`RobotInterface.write` sends the torque for
that tick. A Franka (:mod:`torch_nnosc.hardware.franka`), the simulated plant
(:mod:`torch_nnosc.hardware.simulated`) and, next, a 500 Hz Universal Robots adapter
(``ur_rtde``'s ``directTorque``) implement it. Only these modules talk to a robot; controllers
receive the reading (``controller(q_measured, target) -> torques``) and never fetch it.

Torques written are the controller's (after the safety layer,
:mod:`torch_nnosc.hardware.safety`). Where :attr:`RobotInterface.gravity_compensated` is true
the robot adds ``g(q)`` itself (a Franka does), so the command must not contain it.
"""

from __future__ import annotations

import abc
from types import TracebackType
from typing import NamedTuple

import numpy as np

from torch_nnosc.model.robot import RobotDescription

__all__ = ["Reading", "RobotInterface"]


class Reading(NamedTuple):
    """One tick of a robot.

    ``t [s]``: the robot's time since the connection started; ``q: (n,) [rad]`` the measured joint
    positions (a float64 array the robot may reuse on the next read: copy it to keep it);
    ``period [s]``: the robot's time since the previous tick (one nominal period when nothing was
    late; more after a late client or a lost packet).
    """

    t: float
    q: np.ndarray
    period: float


class RobotInterface(abc.ABC):
    """An arm driven in joint torque, one tick at a time. Use it as a context manager: leaving the
    ``with`` block (normally or on an error) calls :meth:`close`, which stops the robot safely."""

    #: the arm's kinematic description, used to build and check the controller
    description: RobotDescription

    @property
    @abc.abstractmethod
    def rate_hz(self) -> float:
        """The robot's control rate [Hz] (1000 for a Franka)."""

    @property
    def period(self) -> float:
        """The nominal tick [s], ``1 / rate_hz``."""
        return 1.0 / self.rate_hz

    @property
    def n_joints(self) -> int:
        return self.description.n_dof

    @property
    def paced(self) -> bool:
        """Ticks come at :attr:`rate_hz` in wall time (a robot), not as fast as the loop asks (a
        simulation stepped freely): only then does the loop busy-wait for the next one."""
        return True

    @property
    @abc.abstractmethod
    def torque_limits(self) -> np.ndarray:
        """``(n,) [N m]``: the largest torque magnitude the robot accepts per joint."""

    @property
    @abc.abstractmethod
    def gravity_compensated(self) -> bool:
        """True where the robot adds gravity to every command itself."""

    @abc.abstractmethod
    def initial_q(self) -> np.ndarray:
        """``(n,) [rad]`` the joint positions now, read before the control loop starts (the loop
        plans its motion from them without keeping the robot waiting)."""

    @abc.abstractmethod
    def read(self) -> Reading:
        """Block until the next tick; return its :class:`Reading`.

        Raises :class:`~torch_nnosc.errors.RobotError` when the connection is lost or the robot
        stopped on its own (a reflex, an emergency stop).
        """

    @abc.abstractmethod
    def write(self, tau: np.ndarray) -> None:
        """Command the joint torques ``tau: (n,) [N m]`` for the tick just read (gravity excluded
        where :attr:`gravity_compensated`)."""

    @abc.abstractmethod
    def close(self) -> None:
        """End torque control and release the robot (idempotent)."""

    def __enter__(self) -> RobotInterface:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
