"""A Franka Research 3 behind :class:`~torch_nnosc.hardware.interface.RobotInterface`, through
pylibfranka's torque control (``pip install torch-nnosc[franka]``; pylibfranka 0.21.3, libfranka's
own Python bindings).

:class:`FrankaRobot` connects in its constructor (a missing robot is a quick
:class:`~torch_nnosc.errors.RobotError`), sets the collision thresholds, and starts torque control
at the first :meth:`FrankaRobot.read`; every later ``read`` blocks until the robot's next 1 kHz
state (libfranka's ``ActiveControl.readOnce``), every ``write`` sends the torque for it
(``writeOnce(Torques(tau))``). :meth:`FrankaRobot.close` ends the motion (the last torque sent,
once more, with ``motion_finished``: no unshaped step); the robot then holds its pose on its own.
Every exception of libfranka (network, control, command, realtime) becomes a
:class:`~torch_nnosc.errors.RobotError` carrying libfranka's message.

What the robot does to a command, and what this module leaves to the safety layer:

* **Gravity.** The robot adds its own ``g(q)`` to every command (``gravity_compensated`` is always
  true), so the controller must not: the embedded ``fr3`` description says so
  (``gravity_compensated = 1``), and a description that does not is refused.
* **Torque limits.** A Franka exerts at most 87 N m (joints 1-4) and 12 N m (joints 5-7):
  :attr:`FrankaRobot.torque_limits`, from the description; franky-sim clips beyond them silently.
* **libfranka's rate limiter and low-pass are not applied.** In libfranka 0.21.3 the torque rate
  limiter (``franka::limitRate`` with ``kMaxTorqueRate`` = 1000 N m/s, i.e. 1 N m per tick) and the
  first-order low-pass (``cutoff_frequency``, default ``kDefaultCutoffFrequency`` = 100 Hz) run
  only inside the callback loop ``Robot::control(callback, limit_rate, cutoff_frequency)``
  (``ControlLoop::createControlCommand``). ``Robot::startTorqueControl`` (pylibfranka's
  ``start_torque_control()``, which takes no arguments) returns an ``ActiveTorqueControl`` whose
  ``writeOnce`` sends the torque as given: no rate limit, no filter (only a NaN or infinite torque
  is refused). So the safety layer (:mod:`torch_nnosc.hardware.safety`) does the rate limiting (a
  real FR3 aborts on torque steps beyond its 1000 N m/s rate limit, ``controller_torque_discontinuity``;
  franky-sim checks nothing); :meth:`write` only refuses a torque of the wrong shape or a non-finite
  one, before sending it.
* **Deadlines.** A real FR3 aborts the motion (``communication_constraints_violation``) when
  ticks go missing; franky-sim has no such watchdog: it keeps applying the last torque while the
  client is late, and the lateness shows only in ``Reading.period``. libfranka itself raises
  ``UDP receive: Timeout`` after about 1 s without a state.

Frames: the robot reports its own tool pose ``O_T_EE`` (flange frame F, then ``F_T_EE``: franky-sim's
default end effector is the Franka Hand, 0.1034 m along the flange's z, rotated -pi/4 about it);
the embedded ``fr3`` description's site ``ee`` is that frame, so
:meth:`FrankaRobot.ee_pose` checks the kinematics against the robot's own.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NoReturn

import numpy as np

from torch_nnosc.errors import ConfigError, ModelFileError, NonFiniteError, RobotError, ShapeError
from torch_nnosc.hardware.interface import Reading, RobotInterface
from torch_nnosc.model.robot import RobotDescription, load_robot

if TYPE_CHECKING:  # pylibfranka is optional: imported when a FrankaRobot is made
    import pylibfranka

__all__ = ["FrankaRobot", "INSTALL_HINT", "DEFAULT_COLLISION_TORQUE", "DEFAULT_COLLISION_FORCE"]

_log = logging.getLogger("torch_nnosc")

INSTALL_HINT = "pip install torch-nnosc[franka]"
#: [N m] per joint: contact and collision thresholds above every torque the arm can exert (87 N m),
#: so that the robot's reflex never stops a torque controller on its own commands (libfranka's
#: torque-control examples use the same 100 N m)
DEFAULT_COLLISION_TORQUE = 100.0
#: [N, N m] per Cartesian axis, the same for the external wrench
DEFAULT_COLLISION_FORCE = 100.0

_N_JOINTS = 7


def _import_pylibfranka() -> Any:
    """pylibfranka, or a :class:`RobotError` saying how to install it."""
    try:
        import pylibfranka
    except ImportError as exc:
        raise RobotError(f"a Franka needs pylibfranka, which is not installed ({exc}): {INSTALL_HINT}") from None
    return pylibfranka


def _thresholds(value: float | Sequence[float], size: int, name: str) -> list[float]:
    """One number for all, or ``size`` numbers, each finite and ≥ 0."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = np.empty(0)
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    if arr.shape != (size,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ConfigError(f"{name} must be one number or {size} finite numbers >= 0 [N m; N], got {value!r}")
    return arr.tolist()


_TOOL_TOLERANCE = 1e-4  # [m] FK against the reported O_T_EE (the embedded fr3 on franky-sim: 5e-8 m)


class FrankaRobot(RobotInterface):
    """A Franka arm in joint torque control at 1 kHz (the robot adds gravity itself).

    Args:
        host: the robot's (or franky-sim's) address, e.g. ``"172.16.0.2"`` or ``"127.0.0.1"``.
        description: the arm's kinematic description (default ``load_robot("fr3")``); 7 joints and
            ``gravity_compensated`` (the robot adds ``g(q)``, so the controllers must not).
        realtime: ask libfranka to enforce a realtime kernel (``RealtimeConfig.kEnforce``; it
            refuses to connect without one); default ``kIgnore`` (a normal kernel, franky-sim).
        collision_torque: ``[N m]`` the contact and collision thresholds of each joint (one number
            or 7); default above any torque the arm exerts, so that no reflex stops the controller.
        collision_force: ``[N, N m]`` the same for the Cartesian wrench (one number or 6).

    Raises:
        RobotError: pylibfranka is not installed (the message gives ``pip install
            torch-nnosc[franka]``), no robot answers at ``host``, or it refused a setting.
        ModelFileError: the description has not 7 joints or does not say ``gravity_compensated``.
        ConfigError: ``host``, ``description`` or a threshold is not what it must be.
    """

    def __init__(
        self,
        host: str,
        *,
        description: RobotDescription | None = None,
        realtime: bool = False,
        collision_torque: float | Sequence[float] = DEFAULT_COLLISION_TORQUE,
        collision_force: float | Sequence[float] = DEFAULT_COLLISION_FORCE,
    ):
        if not isinstance(host, str) or not host:
            raise ConfigError(f"host must be the robot's address (a non-empty string), got {host!r}")
        desc = load_robot("fr3") if description is None else description
        if not isinstance(desc, RobotDescription):
            raise ConfigError(f"description must be a RobotDescription (load_robot(...)), got {type(desc).__name__}")
        if desc.n_dof != _N_JOINTS:
            raise ModelFileError(f"{desc.path}: a Franka has {_N_JOINTS} joints; the description has {desc.n_dof}")
        if not desc.gravity_compensated:
            raise ModelFileError(
                f"{desc.path}: a Franka adds gravity to every command itself, but the description does not "
                "say so (custom numeric gravity_compensated = 1, as the embedded 'fr3' has): a controller "
                "built from it would add gravity a second time"
            )
        torque_thresholds = _thresholds(collision_torque, _N_JOINTS, "collision_torque")
        force_thresholds = _thresholds(collision_force, 6, "collision_force")
        self.description = desc
        self.host = host
        self.realtime = bool(realtime)
        self._pf = _import_pylibfranka()
        self._robot: pylibfranka.Robot | None = None
        self._control: pylibfranka.ActiveControlBase | None = None
        self._state: pylibfranka.RobotState | None = None
        self._q = np.zeros(_N_JOINTS)  # reused by every read (Reading.q)
        self._t0: float | None = None
        self._pending_write = False
        self._last_tau = [0.0] * _N_JOINTS  # the last torque sent: the finishing command repeats it
        self._closed = False
        self._ended: str | None = None  # why torque control ended (it is never restarted)
        self._exc = self._errors()
        config = self._pf.RealtimeConfig.kEnforce if self.realtime else self._pf.RealtimeConfig.kIgnore
        try:
            self._robot = self._pf.Robot(host, config)
        except self._exc as exc:
            hint = ""
            if isinstance(exc, self._pf.RealtimeException):
                hint = " (realtime=True needs a PREEMPT_RT kernel; realtime=False does without)"
            elif isinstance(exc, self._pf.NetworkException):
                hint = " (no robot, or no franky-sim, listens there; on a real robot enable FCI in Desk)"
            raise RobotError(f"cannot connect to a Franka at {host!r}: {exc}{hint}") from exc
        try:
            self._robot.set_collision_behavior(torque_thresholds, torque_thresholds, force_thresholds, force_thresholds)
        except self._exc as exc:
            self._robot = None
            raise RobotError(f"Franka at {host!r} refused the collision thresholds: {exc}") from exc
        self._check_tool_frame()

    def _check_tool_frame(self) -> None:
        """The description's tool frame must be the robot's own ``O_T_EE`` (the arm and the end
        effector configured in Desk): else the workspace and tracking rules would watch another
        point than the controller moves. Refused with :class:`RobotError` beyond ``_TOOL_TOLERANCE``."""
        import torch

        from torch_nnosc.model.kinematics import Kinematics

        assert self._robot is not None
        try:
            state = self._robot.read_once()
        except self._exc as exc:
            self._robot = None
            raise RobotError(f"Franka at {self.host!r}: cannot read the state: {exc}") from exc
        q = torch.as_tensor(np.asarray(state.q, dtype=np.float64)).unsqueeze(0)
        p, _ = Kinematics(self.description).forward_kinematics(q)
        reported = np.asarray(state.O_T_EE, dtype=np.float64).reshape(4, 4, order="F")[:3, 3]
        gap = float(np.linalg.norm(p[0].numpy() - reported))
        if gap > _TOOL_TOLERANCE:
            self._robot = None
            raise RobotError(
                f"Franka at {self.host!r}: its own tool position O_T_EE is {gap * 1e3:.1f} mm from the "
                f"description's {self.description.ee_site!r} ({self.description.path.name}) at the same joint "
                "angles: another arm, or another end effector set in Desk; give a description of this one"
            )

    def _errors(self) -> tuple[type[BaseException], ...]:
        pf = self._pf
        return (
            pf.FrankaException,
            pf.NetworkException,
            pf.ControlException,
            pf.CommandException,
            pf.RealtimeException,
            pf.InvalidOperationException,
        )

    def _fail(self, what: str, exc: BaseException) -> NoReturn:
        """Raise a :class:`RobotError` for a libfranka exception; torque control is over (libfranka
        ended the motion, or cancels it): it is not read again, nor restarted."""
        self._control = None
        self._ended = f"{what}: {exc}"
        raise RobotError(f"Franka at {self.host!r}: {what}: {exc}") from exc

    # --- RobotInterface ------------------------------------------------------------------------
    @property
    def rate_hz(self) -> float:
        return 1000.0

    @property
    def torque_limits(self) -> np.ndarray:
        """``(7,) [N m]``: 87 for joints 1-4, 12 for joints 5-7 (from the description; franky-sim
        clips beyond them)."""
        return self.description.torque_limit

    @property
    def gravity_compensated(self) -> bool:
        """Always true: a Franka adds ``g(q)`` to every torque command."""
        return True

    def initial_q(self) -> np.ndarray:
        """``(7,) [rad]``: the joint positions now, before torque control starts (one state read
        outside the control loop, ``Robot.read_once``); once it runs, those of the last read.

        Raises:
            RobotError: the robot is closed or the connection is lost.
        """
        if self._control is not None:
            return self._q.copy()
        if self._closed or self._robot is None:
            raise RobotError(f"Franka at {self.host!r}: closed")
        try:
            state = self._robot.read_once()
        except self._exc as exc:
            raise RobotError(f"Franka at {self.host!r}: cannot read the state: {exc}") from exc
        return np.asarray(state.q, dtype=np.float64)

    def read(self) -> Reading:
        """Block until the robot's next state (starting torque control at the first call).

        Returns :class:`Reading`: ``t [s]`` the robot's time since the first read (libfranka's
        ``RobotState.time``, which counts ticks of 1 ms), ``q (7,) [rad]`` the measured joint
        positions (one array, overwritten by the next read), ``period [s]`` libfranka's time since the
        previous state: 0 on the first read, 0.001 when nothing was late, more after a late client.

        Raises:
            RobotError: the connection is lost (libfranka times out after ~1 s without a state),
                the robot stopped the motion (a reflex, an error, the user stop), or the robot is
                closed.
        """
        control = self._control
        if control is None:
            control = self._start()
        try:
            state, duration = control.readOnce()
        except self._exc as exc:
            self._fail("lost during read", exc)
        self._state = state
        self._q[:] = state.q
        t = state.time.to_sec()
        if self._t0 is None:
            self._t0 = t
        self._pending_write = True
        return Reading(t - self._t0, self._q, duration.to_sec())

    def write(self, tau: np.ndarray) -> None:
        """Send ``tau (7,) [N m]`` (gravity excluded: the robot adds it) for the tick just read.

        Sent as given: libfranka applies no rate limit and no filter here (module docstring); the
        robot clips at :attr:`torque_limits`.

        Raises:
            ShapeError, NonFiniteError: ``tau`` is not 7 finite numbers (nothing is sent).
            RobotError: no tick was read since the last write, the robot is closed, or libfranka
                refused the command (the connection is lost, the motion was aborted).
        """
        control = self._control
        if control is None or not self._pending_write:
            why = "closed" if self._closed else (self._ended or "read a tick first")
            raise RobotError(f"Franka at {self.host!r}: write without a read: {why}")
        arr = np.asarray(tau, dtype=np.float64)
        if arr.shape != (_N_JOINTS,):
            raise ShapeError(f"tau must have shape ({_N_JOINTS},) [N m], got {arr.shape}")
        values = arr.tolist()
        if not all(map(math.isfinite, values)):
            raise NonFiniteError(f"tau holds NaN or Inf: {values}")
        try:
            control.writeOnce(self._pf.Torques(values))
        except self._exc as exc:
            self._fail("write refused", exc)
        self._pending_write = False
        self._last_tau = values

    def close(self) -> None:
        """End torque control (the last torque sent once more, with ``motion_finished``: no step
        that the safety layer did not shape; the robot then holds its pose with its own
        controller) and release the connection. Idempotent; errors while ending a motion that is
        already lost are logged, not raised."""
        if self._closed:
            return
        self._closed = True
        control, self._control = self._control, None
        if control is not None:
            final = self._pf.Torques(self._last_tau)
            final.motion_finished = True
            try:
                if not self._pending_write:
                    control.readOnce()  # a finish must answer a state, as every write does
                control.writeOnce(final)
            except self._exc as exc:
                _log.warning("Franka at %r: ending torque control: %s", self.host, exc)
        self._pending_write = False
        self._robot = None  # drops libfranka's connection

    # --- what the robot reports beside q ---------------------------------------------------------
    def _last(self) -> pylibfranka.RobotState:
        if self._state is None:
            raise RobotError(f"Franka at {self.host!r}: no state read yet")
        return self._state

    @property
    def last_state(self) -> pylibfranka.RobotState | None:
        """The full ``pylibfranka.RobotState`` of the last read (None before the first)."""
        return self._state

    def ee_pose(self) -> np.ndarray:
        """``(4, 4)``: the robot's own tool pose ``O_T_EE`` of the last read (metres; libfranka's
        column-major 16 numbers as a matrix): the description's ``ee`` site for the embedded fr3."""
        return np.asarray(self._last().O_T_EE, dtype=np.float64).reshape(4, 4, order="F")

    def dq(self) -> np.ndarray:
        """``(7,) [rad/s]``: the joint velocities the robot measured at the last read (for the
        recorder; the controllers use only ``q``)."""
        return np.asarray(self._last().dq, dtype=np.float64)

    def tau_J(self) -> np.ndarray:
        """``(7,) [N m]``: the joint torques the robot measured at the last read (franky-sim: the
        torque it applied, gravity included, after its clip)."""
        return np.asarray(self._last().tau_J, dtype=np.float64)

    def __enter__(self) -> FrankaRobot:
        return self

    # --- internals ----------------------------------------------------------------------------
    def _start(self) -> pylibfranka.ActiveControlBase:
        if self._closed or self._robot is None:
            raise RobotError(f"Franka at {self.host!r}: closed")
        if self._ended is not None:
            raise RobotError(
                f"Franka at {self.host!r}: torque control has ended ({self._ended}); make a new FrankaRobot"
            )
        try:
            self._control = self._robot.start_torque_control()
        except self._exc as exc:
            raise RobotError(f"Franka at {self.host!r}: cannot start torque control: {exc}") from exc
        return self._control

    def __repr__(self) -> str:
        state = "closed" if self._closed else ("in torque control" if self._control is not None else "connected")
        return f"FrankaRobot({self.host!r}, {self.description.name}, {state})"
