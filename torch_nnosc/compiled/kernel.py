"""Running a controller's pure step function: eagerly, or compiled ahead of time with AOTInductor.

A control step at B = 1 is a few hundred tiny tensor operations: its cost is per-operation
overhead, not arithmetic. :class:`Kernel` exports the step once (``torch.export``), decomposes its
batched matrix products and Cholesky factorisations into tensor arithmetic
(:mod:`torch_nnosc.compiled.decompositions`, so the step becomes one generated function with no
BLAS or LAPACK call), compiles and packages it with ``torch._inductor.aoti_compile_and_package``
and loads it with ``torch._inductor.aoti_load_package``: one C++ call per control step. Two
internals that make the call faster live in :mod:`torch_nnosc.compiled._aoti_internals`, used only
on the torch releases they were tested with.

The package is cached on disk (``$TORCH_NNOSC_CACHE``, default ``~/.cache/torch_nnosc``) under a key
of what determines its code (:func:`code_key`): the source of the modules the step is traced from
(their syntax tree: a docstring or comment edit recompiles nothing), the step's static
configuration and constants, argument shapes and dtypes, torch and pytorch-kinematics versions,
the C++ compiler, Inductor's environment flags (``TORCHINDUCTOR_*``; options set on
``torch._inductor.config`` from Python are not seen), the torch thread count, the CPU and the
instruction set torch dispatches to. A first compilation takes 20-60 s.

If a step cannot be compiled (no C++ compiler, an unsupported operation), it runs eagerly and
computes the same thing ~70x slower: :func:`availability` says so before anything runs, and a
failed compilation warns (``RuntimeWarning`` and the ``torch_nnosc`` logger) with the reason.
"""

from __future__ import annotations

import ast
import contextlib
import functools
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from torch_nnosc._io import cache_dir, current_umask
from torch_nnosc._machine import cpuinfo, distribution_version
from torch_nnosc.compiled import _aoti_internals
from torch_nnosc.compiled.decompositions import step_decompositions

__all__ = ["Kernel", "availability", "code_key", "compiler"]

log = logging.getLogger("torch_nnosc")

# the subpackages whose code a step is traced from; their syntax trees go into the cache key
_TRACED_PACKAGES = ("torch_nnosc.model", "torch_nnosc.control", "torch_nnosc.compiled", "torch_nnosc._checks")
_STACK_BELOW_BYTES = 256 * 1024  # steps whose arguments are smaller keep intermediates on the stack
_POOLED = {"memory_planning": True, "memory_pool": "intermediates"}  # without the stack internals
Runner = Callable[[list[torch.Tensor]], Sequence[torch.Tensor]]


@functools.lru_cache(maxsize=1)
def compiler() -> tuple[str | None, str]:
    """``(path, version line)`` of the C++ compiler Inductor uses (``$CXX``, else ``g++``), or
    ``(None, why)`` where there is none."""
    name = os.environ.get("CXX") or ("clang++" if sys.platform == "darwin" else "g++")
    path = shutil.which(name)
    if path is None:
        return None, f"no C++ compiler: {name!r} is not on PATH (set CXX)"
    try:
        out = subprocess.run([path, "--version"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError) as exc:
        return None, f"the C++ compiler {path} does not run ({exc})"
    if out.returncode != 0:
        return None, f"the C++ compiler {path} does not run ('{name} --version' exits {out.returncode})"
    return path, (out.stdout.splitlines() or ["?"])[0]


def availability(device: str | torch.device = "cpu") -> tuple[bool, str]:
    """``(can compile, why not)`` for a step on ``device`` (the same answer for CPU and CUDA today:
    AOTInductor needs a C++ compiler for either): checked before anything runs."""
    if not hasattr(torch._inductor, "aoti_compile_and_package"):
        return False, f"torch {torch.__version__} has no AOTInductor packaging (torch >= 2.6)"
    path, why = compiler()  # the host code of a CUDA step is C++ too
    if path is None:
        return False, why
    return True, ""


def _syntax_digest(source: str) -> str:
    """A digest of a module's code without its docstrings and comments (its syntax tree)."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (
            isinstance(body, list)
            and body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            body[0] = ast.Pass()
    return hashlib.sha256(ast.dump(tree, annotate_fields=False).encode()).hexdigest()


@functools.lru_cache(maxsize=1)
def _traced_source_digest() -> str:
    from importlib import resources

    h = hashlib.sha256()
    root = Path(str(resources.files("torch_nnosc")))
    for name in _TRACED_PACKAGES:
        rel = Path(*name.split(".")[1:])
        files = sorted((root / rel).rglob("*.py")) if (root / rel).is_dir() else [root / rel.with_suffix(".py")]
        for path in files:
            h.update(str(path.relative_to(root)).encode())
            h.update(_syntax_digest(path.read_text()).encode())
    return h.hexdigest()


def code_key() -> str:
    """What determines a compiled step's code besides its own configuration and arguments."""
    flags = cpuinfo("flags", "Features")  # x86, ARM: the generated code is specific to the instruction set
    # Inductor's flags by environment (its cache folders, which torch sets itself, change no code)
    inductor_env = sorted(
        (k, v)
        for k, v in os.environ.items()
        if k.startswith(("TORCHINDUCTOR_", "TORCH_COMPILE")) and not k.endswith("_DIR")
    )
    return "|".join(
        [
            _traced_source_digest(),
            torch.__version__,
            distribution_version("pytorch-kinematics") or "?",  # its FK and Jacobian are traced in
            compiler()[1],
            repr(inductor_env),
            platform.machine(),
            hashlib.sha256(flags.encode()).hexdigest()[:16] if flags is not None else platform.processor(),
            torch.backends.cpu.get_cpu_capability(),  # what Inductor vectorises for (ATEN_CPU_CAPABILITY)
            _aoti_internals.status("stack")[1],  # another library with the stack codegen
        ]
    )


class Kernel:
    """``kernel(variant, *tensors) -> tuple[Tensor, ...]`` through ``module.forward``, eagerly or compiled.

    Args:
        module: an ``nn.Module`` whose ``forward`` is a pure function of its tensor arguments
            (its own tensors are constants: they are baked into the compiled library).
        key: a string naming everything the module's computation depends on besides the
            argument shapes, dtypes and device (static configuration, robot constants).
        compile: compile ahead of time (AOTInductor) on the first call, else run eagerly.
    """

    def __init__(self, module: nn.Module, key: str, compile: bool):
        self.module = module
        self.key = key
        self.compile = bool(compile)
        self._runners: dict[Any, Runner] = {}
        self._views: dict[Any, list[int]] = {}
        self.failed: str | None = None
        if self.compile:
            ok, why = availability()
            if not ok:  # known before anything runs: commands say it as their first line
                self._fail(why, log_it=False)

    @property
    def compiled(self) -> bool:
        """Whether calls go through a compiled library (false when eager, asked or after a failure)."""
        return self.compile and self.failed is None

    def __call__(self, variant: Any, *args: torch.Tensor) -> Sequence[torch.Tensor]:
        """Run on ``args``. ``variant`` is a hashable the caller changes whenever an argument's shape,
        dtype or device may change (checking every argument would cost more than the step)."""
        runner = self._runners.get(variant) if self.compiled else None
        if runner is None and self.compiled:
            sig = tuple((tuple(a.shape), a.dtype, a.device.type, a.device.index) for a in args)
            runner = self._build(sig, args)
            if runner is not None:
                self._runners[variant] = runner
        if runner is None:  # eager (asked for, or after a failed compilation)
            with torch.no_grad():  # the compiled library records no graph either
                return self.module(*args)
        out = list(runner(list(args)))
        views = self._views.get(variant)
        if views is None:
            # outputs the generated code returns as views of a larger buffer (the pool of a small
            # step's intermediates, or a stacked result): static per library, copied on every call,
            # so that what the caller keeps or saves holds a storage of its own
            views = self._views[variant] = [i for i, t in enumerate(out) if t.untyped_storage().nbytes() != t.nbytes]
        for i in views:
            out[i] = out[i].clone()
        return out

    def _path(self, sig: tuple) -> Path:
        # Inductor builds its loops for the torch thread count of the compilation (one thread: none)
        threads = torch.get_num_threads()
        digest = hashlib.sha256(f"{code_key()}|{self.key}|{sig}|{threads}".encode()).hexdigest()[:24]
        return cache_dir() / "kernels" / f"{type(self.module).__name__}_{digest}.pt2"

    def _build(self, sig: tuple, args: tuple[torch.Tensor, ...], retry: bool = True) -> Runner | None:
        path = self._path(sig)
        try:
            if not path.is_file():
                self._compile(path, args)
            try:
                return self._load(path)
            except Exception:
                if retry:  # a damaged or foreign cached package: drop it and compile once more
                    path.unlink(missing_ok=True)
                    return self._build(sig, args, retry=False)
                raise
        except KeyboardInterrupt:
            raise
        except Exception as exc:  # any failure of export/compilation: the eager path computes the same
            self._fail(f"{type(exc).__name__}: {str(exc).splitlines()[0][:300] if str(exc) else ''}")
            return None

    def _compile(self, path: Path, args: tuple[torch.Tensor, ...]) -> None:
        """Export, decompose, compile and package the step into ``path`` (atomically)."""
        log.info("compiling the control step with AOTInductor (one-off, 20-60 s, cached in %s)", path.parent)
        with torch.no_grad():
            exported = torch.export.export(self.module, tuple(a.contiguous() for a in args), strict=False)
            with warnings.catch_warnings():  # a FutureWarning of torch's own pytree code
                warnings.simplefilter("ignore", FutureWarning)
                exported = exported.run_decompositions(step_decompositions())
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(suffix=".pt2", dir=path.parent)
        os.close(fd)
        try:
            small = sum(a.numel() * a.element_size() for a in args) < _STACK_BELOW_BYTES
            cpu = all(a.device.type == "cpu" for a in args)
            with _quiet_inductor(), self._codegen(small and cpu) as options:
                torch._inductor.aoti_compile_and_package(exported, package_path=tmp, inductor_configs=options)
            os.chmod(tmp, 0o644 & ~current_umask())  # mkstemp's 0600: another user of a shared cache could not load it
            os.replace(tmp, path)  # atomic: another process never loads half a package
        finally:
            Path(tmp).unlink(missing_ok=True)

    @staticmethod
    @contextlib.contextmanager
    def _codegen(small_cpu_step: bool) -> Iterator[dict[str, Any]]:
        if small_cpu_step and _aoti_internals.status("stack")[0]:
            with _aoti_internals.stack_codegen() as options:
                yield options
        else:
            yield dict(_POOLED) if small_cpu_step else {}

    @staticmethod
    def _load(path: Path) -> Runner:
        compiled = torch._inductor.aoti_load_package(str(path))
        if _aoti_internals.status("runner")[0]:
            return _aoti_internals.flat_runner(compiled)
        return lambda flat: compiled(*flat)  # the public call (flattens the arguments as given)

    def _fail(self, why: str, log_it: bool = True) -> None:
        self.failed = why
        message = f"the control step runs eagerly (about 70x slower): {why}"
        if log_it:
            log.warning(message)
        warnings.warn(message, RuntimeWarning, stacklevel=4)


@contextlib.contextmanager
def _quiet_inductor() -> Iterator[None]:
    inductor_log = logging.getLogger("torch._inductor")
    level = inductor_log.level
    inductor_log.setLevel(logging.ERROR)  # "missing c-shim, using proxy executor": expected
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        inductor_log.setLevel(level)
