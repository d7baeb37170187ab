"""``nnosc doctor``: what a bug report needs, and what runs fast here and what does not (and why)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

__all__ = ["report", "format_report"]


def _folder_size(path: Path) -> tuple[int, int]:
    """``(files, bytes)`` below ``path`` (0, 0 where it does not exist)."""
    files = size = 0
    if path.is_dir():
        for entry in path.rglob("*"):
            if entry.is_file():
                files += 1
                size += entry.stat().st_size
    return files, size


def report() -> dict[str, Any]:
    """Plain data (JSON-ready): versions and CPU (:func:`torch_nnosc._machine.describe`), the compiled
    step, the C friction helper, the cache folder."""
    import torch

    from torch_nnosc._io import cache_dir
    from torch_nnosc._machine import describe, distribution_version
    from torch_nnosc.compiled import _aoti_internals
    from torch_nnosc.compiled.kernel import availability, compiler
    from torch_nnosc.sim.plant import friction_helper_status

    can_compile, why_not = availability("cpu")
    internals, internals_why = _aoti_internals.status()
    friction, friction_why = friction_helper_status()
    cache = cache_dir()
    files, size = _folder_size(cache)
    return {
        **describe(),
        "tensorboard": distribution_version("tensorboard"),
        "optuna": distribution_version("optuna"),
        "cuda_available": torch.cuda.is_available(),
        "compiled_step": {
            "available": can_compile,
            "why_not": why_not or None,
            "cxx": compiler()[0],
            "cxx_version": compiler()[1] if compiler()[0] else None,
            "aoti_internals": internals,
            "aoti_internals_why": internals_why,
        },
        "friction_helper": {"available": friction, "why_not": friction_why or None},
        "cache": {
            "path": str(cache),
            "set_by": "TORCH_NNOSC_CACHE" if os.environ.get("TORCH_NNOSC_CACHE") else "default",
            "files": files,
            "bytes": size,
            "kernels": len(list((cache / "kernels").glob("*.pt2"))) if (cache / "kernels").is_dir() else 0,
        },
    }


def format_report(r: dict[str, Any]) -> str:
    """The report as aligned ``key: value`` lines."""
    step, fric, cache = r["compiled_step"], r["friction_helper"], r["cache"]
    rows = [
        ("torch_nnosc", r["torch_nnosc"]),
        ("python", r["python"]),
        ("torch", f"{r['torch']} (CUDA {'available' if r['cuda_available'] else 'not available'})"),
        ("mujoco", r["mujoco"]),
        ("pytorch-kinematics", r["pytorch_kinematics"]),
        ("numpy", r["numpy"]),
        ("tensorboard", r["tensorboard"]),
        ("optuna", r["optuna"]),
        ("cpu", f"{r['cpu']} ({r['architecture']}, {r['cpus']} CPUs, capability {r['cpu_capability']})"),
        ("torch threads", r["torch_threads"]),
        (
            "compiled step",
            f"yes ({step['cxx']}: {step['cxx_version']})" if step["available"] else f"no: {step['why_not']}; eager",
        ),
        ("AOTInductor internals", step["aoti_internals_why"]),
        ("C friction helper", "yes" if fric["available"] else f"no: {fric['why_not']}"),
        (
            "cache",
            f"{cache['path']} ({cache['set_by']}): {cache['kernels']} compiled steps, {cache['files']} files, "
            f"{cache['bytes'] / 2**20:.1f} MiB",
        ),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def run(as_json: bool) -> int:
    r = report()
    print(json.dumps(r, indent=2) if as_json else format_report(r))
    return 0
