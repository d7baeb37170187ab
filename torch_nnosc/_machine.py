"""What a figure was measured on: the library versions and the CPU, its vector instruction set included.

The maxima of Table 1 (and of any long adaptive run) depend on the order of floating-point
summation, and that order depends on the instruction set that torch's CPU kernels dispatch to and
that the compiled control step is generated for (AVX2, AVX-512, ...): the same code and libraries
gave 1.28 mm / 0.043° on one machine and 1.24 mm / 0.052° on an AVX2-only one (README, "On the
printed digits"). Results files (``metrics.json`` of ``nnosc train`` and ``nnosc eval``, ``nnosc
compare --json``, ``scripts/bench.py --json``) record :func:`describe` beside their figures.
"""

from __future__ import annotations

import importlib.metadata
import os
import platform

__all__ = ["describe"]


def _version(distribution: str) -> str | None:
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return None


def _cpu_model() -> str:
    """The CPU's model name from ``/proc/cpuinfo`` (Linux), else what ``platform`` knows."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith(("model name", "Model")):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def describe() -> dict:
    """Plain data (JSON-ready): Python, torch, MuJoCo, pytorch-kinematics, NumPy and torch_nnosc
    versions; the CPU model, architecture and count; ``cpu_capability``, the vector instruction set
    torch dispatches its CPU kernels to (``torch.backends.cpu.get_cpu_capability()``: ``"AVX2"``,
    ``"AVX512"``, ``"DEFAULT"``, ...); torch's CPU thread count."""
    import torch  # here, not at module level: layer 0 stays importable without torch

    from . import __version__

    return {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "mujoco": _version("mujoco"),
        "pytorch_kinematics": _version("pytorch-kinematics"),
        "numpy": _version("numpy"),
        "torch_nnosc": __version__,
        "cpu": _cpu_model(),
        "architecture": platform.machine(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "cpus": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
    }
