"""Input checks used at the public boundary (the strict kernels below it assume clean input).

:func:`as_batch` shapes tensors; :func:`finite_number`, :func:`positive_int` and
:func:`gain_tensor` are the one implementation of "a gain must be a finite positive number (or a
vector of them, or one per robot)" that the constructors and the config share.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import TypeAlias

import numpy as np
import torch
from numpy.typing import ArrayLike

from torch_nnosc.errors import ConfigError, DeviceError, NonFiniteError, ShapeError

__all__ = [
    "TensorLike",
    "as_batch",
    "finite_number",
    "positive_int",
    "gain_tensor",
    "check_gain",
    "check_memory",
    "check_dtype",
    "check_device",
    "check_bool",
    "ROTATION_TOLERANCE",
    "rotation_defect",
    "rotation_problem",
    "check_rotation",
]

TensorLike: TypeAlias = torch.Tensor | ArrayLike
"""What the public methods accept for a state or a target: a tensor, a numpy array, a (nested) list or a number."""


def as_batch(
    x: TensorLike,
    name: str,
    width: int | tuple[int, ...],
    *,
    dtype: torch.dtype,
    device: torch.device,
    batch: int | None = None,
    finite: bool = True,
) -> torch.Tensor:
    """Return ``x`` as a ``(B, *width)`` tensor of ``dtype`` on ``device``.

    Accepts tensors, numpy arrays and nested lists; an unbatched ``width``-shaped input becomes
    batch 1. Raises :class:`ShapeError` naming ``name`` and the expected shape, and
    :class:`NonFiniteError` when ``finite`` and the input holds NaN/Inf.
    """
    tail = (width,) if isinstance(width, int) else tuple(width)
    if (
        torch.is_tensor(x)
        and x.dtype == dtype
        and x.device == device
        and x.ndim == len(tail) + 1
        and tuple(x.shape[1:]) == tail
        and (batch is None or x.shape[0] == batch)
    ):
        if finite and not bool(torch.isfinite(x).all()):
            _raise_non_finite(x, name)
        return x
    if not torch.is_tensor(x):
        try:
            x = torch.as_tensor(x, dtype=dtype)
        except (TypeError, ValueError, RuntimeError) as exc:
            raise ShapeError(f"{name}: cannot convert {type(x).__name__} to a tensor ({exc})") from None
    if not (x.is_floating_point() or x.dtype in (torch.int32, torch.int64)):
        raise ShapeError(f"{name}: expected a real floating-point tensor, got dtype {x.dtype}")
    if x.device.type == "meta":
        raise ShapeError(f"{name}: a tensor on the 'meta' device holds no values")
    if tuple(x.shape) == tail:
        x = x.unsqueeze(0)
    expected = f"({'B' if batch is None else batch}, {', '.join(map(str, tail))})"
    if x.ndim != len(tail) + 1 or tuple(x.shape[1:]) != tail:
        raise ShapeError(f"{name}: expected shape {expected}, got {tuple(x.shape)}")
    if batch is not None and x.shape[0] != batch:
        raise ShapeError(f"{name}: expected shape {expected} (batch {batch}), got {tuple(x.shape)}")
    x = x.to(dtype=dtype, device=device)
    if finite and not bool(torch.isfinite(x).all()):
        _raise_non_finite(x, name)
    return x


def _raise_non_finite(x: torch.Tensor, name: str) -> None:
    rows = torch.nonzero(~torch.isfinite(x).reshape(x.shape[0], -1).all(dim=1)).flatten().tolist()
    raise NonFiniteError(f"{name}: non-finite values in batch rows {rows[:8]}")


def finite_number(
    value: object, name: str, *, positive: bool = True, allow_zero: bool = False, error: type[Exception] = ConfigError
) -> float:
    """``float(value)`` if it is a finite real number (and ``> 0``, or ``>= 0`` with ``allow_zero``)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        if torch.is_tensor(value) and value.numel() == 1:
            value = float(value)
        else:
            raise error(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise error(f"{name} must be finite, got {value!r}")
    if positive and not (value >= 0 if allow_zero else value > 0):
        raise error(f"{name} must be {'non-negative' if allow_zero else 'positive'}, got {value!r}")
    return value


def positive_int(
    value: object, name: str, *, minimum: int = 1, maximum: int | None = None, error: type[Exception] = ConfigError
) -> int:
    """``value`` if it is an integer in ``[minimum, maximum]``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise error(f"{name} must be an integer, got {value!r}")
    if value < minimum or (maximum is not None and value > maximum):
        upper = f" and <= {maximum}" if maximum is not None else ""
        raise error(f"{name} must be >= {minimum}{upper}, got {value!r}")
    return value


def gain_tensor(
    value: object,
    name: str,
    batch: int,
    width: int = 1,
    *,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
    allow_zero: bool = False,
) -> torch.Tensor:
    """A gain as a finite, positive ``(batch, width)`` tensor: the one parser of gain values.

    ``value`` may be a number (every robot, every axis), a sequence of ``width`` numbers (every
    robot), or a tensor / nested sequence shaped ``()``, ``(width,)``, ``(batch, width)`` or, for
    per-robot values of a ``width``-1 gain, ``(batch,)``. A per-robot vector gain is always 2-D,
    so ``(6,)`` means six axes even when ``batch == 6``. Raises :class:`ConfigError` naming ``name``.
    """
    try:
        t = torch.as_tensor(value if torch.is_tensor(value) else _plain(value), dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError):
        raise ConfigError(f"{name} must be a number or a list of numbers, got {value!r}") from None
    if t.ndim == 0 or t.ndim == 1 and t.shape[0] == width:
        t = t.expand(batch, width)
    elif t.ndim == 1 and width == 1 and t.shape[0] == batch:
        t = t.unsqueeze(1)
    elif t.ndim == 2 and t.shape == (batch, width):
        pass
    elif t.ndim == 2 and t.shape == (batch, 1):
        t = t.expand(batch, width)
    else:
        per_axis = f" or {width} values" if width > 1 else ""
        raise ConfigError(
            f"{name} must be one value{per_axis}, or one per robot "
            f"(shape ({batch}, {width})), got shape {tuple(t.shape)}"
        )
    if not bool(torch.isfinite(t).all()):
        raise ConfigError(f"{name} must be finite, got {t.flatten()[:6].tolist()}")
    if not bool((t >= 0).all() if allow_zero else (t > 0).all()):
        raise ConfigError(
            f"{name} must be {'non-negative' if allow_zero else 'positive'}, got {t.flatten()[:6].tolist()}"
        )
    return t.to(dtype=dtype, device=device).contiguous().clone()  # contiguous: compiled kernels assume it


def _plain(value: object) -> object:
    if isinstance(value, bool):
        raise TypeError
    if isinstance(value, Sequence) and not isinstance(value, str):
        return [_plain(v) for v in value]
    return value


def check_gain(value: object, name: str, *, allow_zero: bool = False) -> None:
    """Refuse a gain that is not made of finite, positive (``allow_zero``: non-negative) numbers, whatever
    its shape (the shape is checked against the robot and the batch where the gain is used)."""
    try:
        t = torch.as_tensor(value if torch.is_tensor(value) else _plain(value), dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError):
        raise ConfigError(f"{name} must be a number or a list of numbers, got {_short(value)}") from None
    if t.numel() == 0:
        raise ConfigError(f"{name} must not be empty")
    if not bool(torch.isfinite(t).all()):
        raise ConfigError(f"{name} must be finite, got {t.flatten()[:6].tolist()}")
    if not bool((t >= 0).all() if allow_zero else (t > 0).all()):
        raise ConfigError(
            f"{name} must be {'non-negative' if allow_zero else 'positive'}, got {t.flatten()[:6].tolist()}"
        )


def _short(value: object, limit: int = 120) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + f"... ({len(text)} characters)"


def physical_memory() -> int | None:
    """This machine's physical memory [bytes], or ``None`` where the OS does not say."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def check_memory(nbytes: int, what: str, *, error: type[Exception] = ConfigError) -> None:
    """Refuse, before anything is allocated, what would need more than this machine's physical memory
    (an absurd size would otherwise end in the OOM killer or a swap storm, not in an error)."""
    have = physical_memory()
    if have is not None and nbytes > have:
        raise error(f"{what} needs about {nbytes / 2**30:.1f} GiB of memory, this machine has {have / 2**30:.1f} GiB")


_DTYPES = (torch.float32, torch.float64)


def check_dtype(dtype: object, what: str = "dtype") -> torch.dtype:
    """``dtype`` if it is ``torch.float32`` or ``torch.float64`` (what the controllers and plant compute in)."""
    if not isinstance(dtype, torch.dtype) or dtype not in _DTYPES:
        raise ConfigError(f"{what} must be torch.float32 or torch.float64, got {_short(dtype)}")
    return dtype


def check_device(device: object, what: str = "device", *, error: type[Exception] = DeviceError) -> torch.device:
    """``device`` as a ``torch.device`` on which the package runs: the CPU, or a CUDA device that is there."""
    if device is not None and not isinstance(device, (str, int, torch.device)):
        raise error(f"{what}: not a torch device: {_short(device)}")
    try:
        dev = torch.device("cpu" if device is None else device)
    except (RuntimeError, TypeError, ValueError):
        raise error(f"{what}: not a torch device: {_short(device)}") from None
    if dev.type not in ("cpu", "cuda"):
        raise error(f"{what} {str(dev)!r}: torch_nnosc runs on 'cpu' or 'cuda'")
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise error(f"{what} {str(dev)!r}: no CUDA device is available (torch {torch.__version__})")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise error(f"{what} {str(dev)!r}: only {torch.cuda.device_count()} CUDA device(s)")
    return dev


def check_bool(value: object, name: str) -> bool:
    """``value`` if it is a bool (numpy's included): ``"no"`` or ``1`` are refused, not read as true."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise ConfigError(f"{name} must be True or False, got {_short(value)}")


# loose on purpose: a rotation typed with four decimals is ~2e-4 off RᵀR = I, while what this guards
# against (zeros, a scaled matrix, a reflection, swapped axes) is off by 0.5 or more
ROTATION_TOLERANCE = 1e-3


def rotation_defect(R: torch.Tensor) -> torch.Tensor:
    """How far each ``R (..., 3, 3)`` is from a rotation, ``(...)``: 0 for a rotation, NaN where R is
    not finite. A rotation is the matrix equal to its cofactor matrix (columns ``c2 × c3``,
    ``c3 × c1``, ``c1 × c2``) with ``‖R‖²_F = 3`` (then ``R Rᵀ = det R · I`` and ``det R = 1``), so the
    defect is ``max |cof R − R| + |‖R‖²_F − 3|``: 2 for a reflection, 3 for zeros. A few tensor ops,
    no Python per entry (the controllers' step runs it, compiled too)."""
    cofactor = torch.linalg.cross(R.roll(-1, dims=-1), R.roll(-2, dims=-1), dim=-2)
    return (cofactor - R).abs().amax(dim=(-2, -1)) + (R.square().sum(dim=(-2, -1)) - 3.0).abs()


def rotation_problem(R: torch.Tensor) -> str:
    """What is wrong with one ``R (3, 3)`` that :func:`rotation_defect` flags, in words (for messages)."""
    R = R.detach().to("cpu", torch.float64)
    if not bool(torch.isfinite(R).all()):
        return "it holds NaN or Inf"
    off = float((R.T @ R - torch.eye(3, dtype=torch.float64)).abs().max())
    return f"max |RᵀR − I| = {off:.3g}, det R = {float(torch.linalg.det(R)):.3g} (a rotation has 0 and +1)"


def check_rotation(R: object, name: str, *, error: type[Exception] = ShapeError) -> torch.Tensor:
    """``R`` as a real floating tensor ``(..., 3, 3)`` of finite rotation matrices (``RᵀR = I`` and
    ``det R = +1`` within :data:`ROTATION_TOLERANCE`), else ``error`` naming ``name`` and the first bad one."""
    if not torch.is_tensor(R):
        try:
            R = torch.as_tensor(R, dtype=torch.float64)
        except (TypeError, ValueError, RuntimeError):
            raise error(f"{name} must be a (3, 3) rotation matrix of numbers, got {_short(R)}") from None
    if R.ndim < 2 or tuple(R.shape[-2:]) != (3, 3):
        raise error(f"{name} must be a (3, 3) rotation matrix (or a batch of them), got shape {tuple(R.shape)}")
    if not R.is_floating_point():
        raise error(f"{name} must be a real floating-point tensor, got dtype {R.dtype}")
    if R.device.type == "meta":
        raise error(f"{name} is on the 'meta' device (it holds no values)")
    flat = R.reshape(-1, 3, 3)
    bad = ~(rotation_defect(flat) <= ROTATION_TOLERANCE)  # NaN counts as bad
    if bool(bad.any()):
        i = int(torch.nonzero(bad)[0])
        where = f" (matrix {i} of {flat.shape[0]})" if flat.shape[0] > 1 else ""
        raise error(f"{name} is not a rotation matrix{where}: {rotation_problem(flat[i])}")
    return R
