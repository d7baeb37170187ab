"""The package's small C helpers (``csrc/<name>.c``), compiled once per machine and cached.

Each helper is optional: without a C compiler, or when one fails, :func:`load` returns ``None``
and the caller runs the same arithmetic in Python (the plant's numpy path).
The cached library is keyed by the source, the compiler's name and flags, the platform and
machine, and what the caller adds (the MuJoCo version the plant's helpers are built against), so
an edited helper never loads a stale library (an upgraded compiler of the same name does).
A library that does not load (damaged, another architecture's, a ``noexec`` cache) counts as
unavailable, like one that does not compile.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import platform
import shlex
import subprocess
import sys
import sysconfig
import tempfile
import threading
from collections.abc import Sequence
from importlib import resources
from pathlib import Path

from torch_nnosc._io import cache_dir

__all__ = ["build", "load", "why_unavailable"]

log = logging.getLogger(__name__)

_LOADED: dict[tuple, ctypes.CDLL | None] = {}
_LOCK = threading.Lock()
_WHY: dict[str, str] = {}  # helper name -> why its last build or load failed


_FLAGS = ("-O2", "-shared", "-fPIC")


def build(name: str, include: Sequence[Path] = (), key: str = "") -> Path | None:
    """Compile ``csrc/<name>.c`` into the cache (``nnosc_<name>_<digest>.so``) unless it is there;
    ``None`` where it does not compile. Atomic: concurrent processes never load half a library."""
    tmp = None
    try:
        # $CC may be a command line ("ccache gcc"); Python's own CC only by its program, as always
        env_cc = shlex.split(os.environ.get("CC", ""))
        cc = env_cc or [(sysconfig.get_config_var("CC") or "cc").split()[0]]
        source = Path(str(resources.files("torch_nnosc.sim") / "csrc" / f"{name}.c"))
        ident = "|".join([key, *cc, *_FLAGS, sys.platform, platform.machine()])
        digest = hashlib.sha256(source.read_bytes() + ident.encode()).hexdigest()[:16]
        target = cache_dir() / f"nnosc_{name}_{digest}.so"
        if target.is_file():
            return target
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
        os.close(fd)
        cmd = [*cc, *_FLAGS, *(f"-I{p}" for p in include), str(source), "-o", tmp, "-lm"]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        if done.returncode != 0:
            _WHY[name] = f"{cc[0]} failed: {done.stderr.strip()[:300]}"
            log.info("the C helper %s did not compile (%s)", name, done.stderr.strip()[:300])
            return None
        os.chmod(tmp, 0o755)  # mkstemp's 0600: other users of a shared cache could not load it
        os.replace(tmp, target)
        return target
    except (OSError, ValueError, subprocess.SubprocessError) as exc:  # ValueError: a $CC shlex cannot split
        _WHY[name] = f"no C compiler ({exc})"
        log.info("no C compiler for the helper %s (%s)", name, exc)
        return None
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)  # after os.replace there is nothing left to remove


def load(name: str, include: Sequence[Path] = (), key: str = "") -> ctypes.CDLL | None:
    """The helper ``name`` loaded once per process and arguments (built on first use), or ``None``."""
    ident = (name, tuple(str(p) for p in include), key)
    if ident not in _LOADED:
        with _LOCK:
            if ident not in _LOADED:
                path = build(name, include, key)
                lib = None
                if path is not None:
                    try:
                        lib = ctypes.CDLL(str(path))
                    except OSError as exc:
                        _WHY[name] = f"{path} does not load ({exc})"
                        log.info("the C helper %s did not load (%s)", name, exc)
                _LOADED[ident] = lib
    return _LOADED[ident]


def why_unavailable(name: str) -> str | None:
    """Why the helper ``name`` did not build or load in this process (None if it did, or was not tried)."""
    return _WHY.get(name)
