"""Typed exceptions of torch_nnosc.

Every error the library raises on purpose derives from :class:`NNOSCError`, so a caller can
catch the library's complaints without catching bugs. Each subclass also derives from the
built-in exception a Python user would expect (``ValueError`` for bad values, ``OSError`` for a
file that cannot be written, ...), so ``except ValueError`` keeps working. ``nnosc`` turns every
one of them into a one-line message and exit status 2.
"""

from __future__ import annotations

__all__ = [
    "NNOSCError",
    "ShapeError",
    "NonFiniteError",
    "ModelFileError",
    "SingularityError",
    "ConfigError",
    "StabilityError",
    "TrajectoryError",
    "CheckpointError",
    "DivergenceError",
    "OutputError",
    "TuneError",
    "NativeLibraryError",
    "DeviceError",
    "RobotError",
    "SafetyTrip",
]


class NNOSCError(Exception):
    """Base class of every error raised by torch_nnosc.

    ``rows``: for an error of a batched step, the batch rows (robots) it concerns, else ``None``.
    """

    rows: list[int] | None = None


class ShapeError(NNOSCError, ValueError):
    """A tensor has the wrong shape; the message names the argument and the expected shape."""


class NonFiniteError(NNOSCError, ValueError):
    """A tensor holds NaN or Inf (a joint reading, a torque, a weight, a gain)."""


class ModelFileError(NNOSCError, ValueError):
    """The robot description (MJCF/URDF) is missing, does not compile, or is not a serial arm."""


class SingularityError(NNOSCError, ValueError):
    """A Jacobian is too close to singular to be inverted safely."""


class ConfigError(NNOSCError, ValueError):
    """A configuration key is unknown, has the wrong type or an invalid value."""


class StabilityError(ConfigError):
    """A discrete-time gain product (dt * gain) is outside the stable range of forward Euler."""


class TrajectoryError(NNOSCError, ValueError):
    """A desired trajectory leaves the workspace, exceeds joint limits or nears a singularity."""


class CheckpointError(NNOSCError, ValueError):
    """A checkpoint is truncated, corrupt, or does not match the controller it is loaded into."""


class DivergenceError(NNOSCError, RuntimeError):
    """A closed-loop run exceeded its error bound or produced non-finite values."""


class OutputError(NNOSCError, OSError):
    """An output file or folder cannot be created or written (checked before any work)."""


class TuneError(NNOSCError, ValueError):
    """A gain search cannot start or continue: a bad search space, storage or study."""


class NativeLibraryError(NNOSCError, RuntimeError):
    """A native library the package needs (MuJoCo's shared library) cannot be found or loaded."""


class DeviceError(NNOSCError, ValueError):
    """A device this build or machine does not have (CUDA on a CPU build), or one the package does not run on."""


class RobotError(NNOSCError, RuntimeError):
    """The robot cannot be reached, refused a command, or stopped on its own (connection lost, a
    reflex, an emergency stop); the message says which and what the robot reported."""


class SafetyTrip(NNOSCError, RuntimeError):
    """A safety rule tripped during an online run: the robot got its fallback and was stopped.

    ``rule``: the rule's name (``"deadline"``, ``"joint_limit"``, ...); ``tick``: the control tick
    (from 0) it tripped on; ``values``: what it saw (per rule, plain numbers).
    """

    def __init__(self, message: str, rule: str = "", tick: int = -1, values: dict | None = None):
        super().__init__(message)
        self.rule, self.tick, self.values = rule, tick, dict(values or {})
