"""glibc's allocator tuned for the control loop: the process re-executes itself once, at start.

A compiled control step (AOTInductor) creates and frees ~300 small tensor handles per call. With
glibc's default per-thread cache (7 freed chunks per size class) most of those frees go to the
fastbins, and the step's one larger allocation (its pooled intermediates, 14 KB at B = 1) then
consolidates them all, every call: malloc and free were half of the call's profile. A larger cache
(``glibc.malloc.tcache_count``) keeps them out of the fastbins. Measured in one session on the
PUMA's observer step at B = 1: 72 µs per call with the default, 45-47 µs with a cache of 1000-2000;
the closed loop 0.17-0.20 against 0.12-0.15 s per simulated second (runs alternated). That was
with the pooled kernel; small steps now keep their intermediates on the stack, the wrapper makes
~45 handles per call, and the tuning no longer shows (36-37 µs either way, 2026-12-18).

glibc reads its tunables only when a process starts, hence the re-execution (same pid, same
arguments, the environment plus ``GLIBC_TUNABLES``). ``nnosc`` and ``scripts/bench.py`` call
:func:`exec_with_tuned_malloc` before they import torch; a script of your own can do the same, or
be started with ``GLIBC_TUNABLES=glibc.malloc.tcache_count=1000``. It does nothing off glibc, when
``GLIBC_TUNABLES`` already sets the cache, or with ``TORCH_NNOSC_TUNE_MALLOC=0``.
"""

from __future__ import annotations

import os
import sys

__all__ = ["TUNABLE", "exec_with_tuned_malloc", "malloc_tunables"]

TUNABLE = "glibc.malloc.tcache_count=1000"
OPT_OUT = "TORCH_NNOSC_TUNE_MALLOC"


def _glibc() -> bool:
    try:
        return os.confstr("CS_GNU_LIBC_VERSION").startswith("glibc")  # type: ignore[union-attr]
    except (AttributeError, ValueError, OSError):  # not glibc, or not a POSIX system
        return False


def malloc_tunables() -> str | None:
    """The ``GLIBC_TUNABLES`` this process was started with (``None``: unset)."""
    return os.environ.get("GLIBC_TUNABLES")


def _tuned_environ() -> dict[str, str] | None:
    """The environment to re-execute with, or ``None`` where nothing is to be done."""
    if os.environ.get(OPT_OUT, "1") == "0" or not _glibc():
        return None
    current = os.environ.get("GLIBC_TUNABLES", "")
    if "malloc.tcache_count" in current:  # already tuned (by us, after the re-execution, or by the user)
        return None
    return {**os.environ, "GLIBC_TUNABLES": f"{current}:{TUNABLE}" if current else TUNABLE}


def exec_with_tuned_malloc() -> None:
    """Re-execute this process (``sys.orig_argv``, same pid) with glibc's per-thread cache enlarged;
    returns only where nothing is to be done or the re-execution failed (the process goes on as it is).

    Call it first thing, before torch is imported and before any output (the process image is replaced)."""
    env = _tuned_environ()
    if env is None:
        return
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], env)
    except OSError:  # no executable to re-run (embedded interpreter): untuned, still correct
        return
