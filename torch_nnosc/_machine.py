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

__all__ = ["cpuinfo", "describe", "distribution_version"]


def distribution_version(distribution: str) -> str | None:
    """The installed version of ``distribution`` (a pip name), or None if it is not installed."""
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return None


def cpuinfo(*keys: str) -> str | None:
    """The value of the first ``/proc/cpuinfo`` line that starts with one of ``keys``; None where
    there is no such line or file (not Linux)."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith(keys):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def describe() -> dict:
    """Plain data (JSON-ready): Python, torch, MuJoCo, pytorch-kinematics, NumPy and torch_nnosc
    versions; the CPU model, architecture and count; ``cpu_capability``, the vector instruction set
    torch dispatches its CPU kernels to (``torch.backends.cpu.get_cpu_capability()``: ``"AVX2"``,
    ``"AVX512"``, ``"DEFAULT"``, ...); torch's CPU thread count."""
    import torch  # here, not at module level: layer 0 stays importable without torch

    from torch_nnosc import __version__

    return {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "mujoco": distribution_version("mujoco"),
        "pytorch_kinematics": distribution_version("pytorch-kinematics"),
        "numpy": distribution_version("numpy"),
        "torch_nnosc": __version__,
        "cpu": cpuinfo("model name", "Model") or platform.processor() or platform.machine(),
        "architecture": platform.machine(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "cpus": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
    }
