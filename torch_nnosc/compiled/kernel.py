"""Running a controller's pure step function: eagerly, or compiled ahead of time with AOTInductor.

A control step at B = 1 is a few hundred tiny tensor operations: its cost is per-operation
overhead, not arithmetic. ``torch.compile`` removes most of it but keeps Python on the call path
(guards, a Python wrapper around the generated kernels). :class:`Kernel` instead exports the step
once (``torch.export``), compiles it with AOTInductor into a shared library and calls that
library directly: one C++ call per control step. Before compilation the exported program's
batched matrix products and Cholesky factorisations are decomposed into tensor arithmetic
(:mod:`torch_nnosc.compiled.decompositions`), so the whole step becomes one generated function with no
BLAS or LAPACK call in it. The library depends on the step's static
configuration and constants (robot, batch size, dtype, device, network size, bound mode, ...),
all of which go into its cache key with the torch thread count; it is cached on disk
(``$TORCH_NNOSC_CACHE``, default ``~/.cache/torch_nnosc``), so only the first run of a
configuration pays the compilation (about 20-40 s on a laptop-class CPU).

If export or compilation fails (no C++ compiler, an unsupported operation), the step runs
eagerly, with a warning, and computes the same thing.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import logging
import os
import platform
import tempfile
import warnings
from importlib import resources
from pathlib import Path

import torch
from torch import nn

from torch_nnosc import __version__
from torch_nnosc._io import cache_dir
from torch_nnosc._machine import cpuinfo, distribution_version
from torch_nnosc.compiled.decompositions import step_decompositions

__all__ = ["Kernel"]

log = logging.getLogger(__name__)


def _cpu_flags() -> str:
    flags = cpuinfo("flags", "Features")  # x86, ARM
    return hashlib.sha256(flags.encode()).hexdigest()[:16] if flags is not None else platform.processor()


@functools.lru_cache(maxsize=1)
def _source_digest() -> str:
    """A digest of the package's source: any change to the code invalidates every cached kernel."""
    pk_version = distribution_version("pytorch-kinematics") or "?"  # its FK and Jacobian are traced in
    # the compiled code is specific to the instruction set too: a cache shared between machines
    h = hashlib.sha256(f"{torch.__version__}|{__version__}|{pk_version}|{platform.machine()}|{_cpu_flags()}".encode())
    root = Path(str(resources.files("torch_nnosc")))
    for path in sorted(root.glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


# At B = 1 a step's cost was mostly its buffers, not its arithmetic: ~100 intermediates and ~120
# views of them, each a heap tensor made and freed per call (the PUMA observer step's bare call:
# 62-84 µs with them in one pooled allocation, 35 µs with them on the stack and 29 heap outputs,
# 19 µs with the 4 outputs the step has now, 15 µs with the outputs on the stack too). Small steps
# therefore take their intermediates as stack arrays (AOTInductor's ArrayRefTensor); the outputs
# stay heap tensors of their own (see _StackWrapper). Large steps keep Inductor's per-buffer heap
# allocations, which the allocator recycles (and a stack of their size would overflow).
_STACK_BELOW_BYTES = 256 * 1024
_STACK_BUDGET_BYTES = 256 * 1024  # of stack arrays per call; the rest of a step's buffers go on the heap
_POOLED = {"memory_planning": True, "memory_pool": "intermediates"}  # if the stack wrapper is missing


@functools.lru_cache(maxsize=1)
def _stack_wrapper():
    """AOTInductor's stack-allocating CPU wrapper, told to keep graph outputs on the heap, or None
    where this torch lacks the internals it builds on (then small steps pool their intermediates)."""
    try:
        from torch._inductor import ir
        from torch._inductor.codegen.cpp_wrapper_cpu_array_ref import CppWrapperCpuArrayRef
        from torch._inductor.virtualized import V
    except ImportError:
        return None

    class _StackWrapper(CppWrapperCpuArrayRef):
        # Inductor returns a stack-allocated output through a thread-local tensor that the next
        # call overwrites: a torque kept by the caller would change under it. Outputs (and every
        # buffer they view) are therefore heap tensors; with in-place and freed-buffer reuse off
        # (see _stack_codegen), no intermediate's stack array can become an output either.
        @staticmethod
        def create(is_subgraph, subgraph_name, parent_wrapper, partition_signatures=None):
            return _StackWrapper()

        def can_stack_allocate_buffer(self, buffer):
            if not super().can_stack_allocate_buffer(buffer) or buffer.get_name() in self._output_storages():
                return False
            # every intermediate is live at once (no reuse): a budget keeps a thread's stack safe
            try:
                size = int(buffer.get_numel()) * buffer.get_dtype().itemsize
            except (TypeError, AttributeError):
                return False
            used = getattr(self, "_stack_bytes", 0)
            if used + size > _STACK_BUDGET_BYTES:
                return False
            self._stack_bytes = used + size
            return True

        def _output_storages(self) -> set[str]:
            names: set[str] = set()
            for node in V.graph.graph_outputs:
                while isinstance(node, ir.IRNode):  # an output, the view it is, the buffer below
                    with contextlib.suppress(AttributeError, NotImplementedError):
                        names.add(node.get_name())
                    node = getattr(node, "data", None)
            return names

    return _StackWrapper


@contextlib.contextmanager
def _stack_codegen():
    """Compile with the step's intermediates on the stack (outputs on the heap), or pooled."""
    wrapper = _stack_wrapper()
    try:
        from torch._inductor.codegen import common

        common.init_backend_registration()
        registered = common.device_codegens["cpu"]
        ours = dataclasses.replace(registered, cpp_wrapper_codegen=wrapper) if wrapper is not None else None
    except (ImportError, AttributeError, KeyError, TypeError):
        ours = None
    if ours is None:
        with torch._inductor.config.patch(_POOLED):
            yield
        return
    # the wrapper class is chosen per device from this registry: ours for this compilation only
    # (process-wide while it runs: the package compiles its steps one at a time)
    common.device_codegens["cpu"] = ours
    try:
        with torch._inductor.config.patch(
            {
                "aot_inductor.allow_stack_allocation": True,
                "inplace_buffers": False,
                "allow_buffer_reuse": False,
                "fx_graph_cache": False,  # its key does not see the wrapper class
            }
        ):
            yield
    finally:
        common.device_codegens["cpu"] = registered


class Kernel:
    """``kernel(*tensors) -> tuple[Tensor, ...]`` through ``module.forward``, eagerly or compiled.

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
        self._runners: dict[tuple, object] = {}
        self._views: dict[tuple, list[int]] = {}
        self.failed: str | None = None

    @property
    def compiled(self) -> bool:
        """Whether calls go through a compiled library (false after an eager fallback)."""
        return self.compile and self.failed is None

    def __call__(self, variant, *args: torch.Tensor) -> tuple:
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
        out = runner(list(args))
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
        digest = hashlib.sha256(f"{_source_digest()}|{self.key}|{sig}|{threads}".encode()).hexdigest()[:24]
        return cache_dir() / "kernels" / f"{type(self.module).__name__}_{digest}.pt2"

    def _build(self, sig: tuple, args: tuple, retry: bool = True):
        path = self._path(sig)
        try:
            if not path.is_file():
                log.info("compiling the control step with AOTInductor (one-off, cached in %s)", path.parent)
                with torch.no_grad():
                    exported = torch.export.export(self.module, tuple(a.contiguous() for a in args), strict=False)
                    with warnings.catch_warnings():  # a FutureWarning of torch's own pytree code
                        warnings.simplefilter("ignore", FutureWarning)
                        exported = exported.run_decompositions(step_decompositions())
                path.parent.mkdir(parents=True, exist_ok=True)
                fd, tmp = tempfile.mkstemp(suffix=".pt2", dir=path.parent)
                os.close(fd)
                try:
                    inductor_log = logging.getLogger("torch._inductor")
                    level = inductor_log.level
                    inductor_log.setLevel(logging.ERROR)  # "missing c-shim, using proxy executor": expected
                    try:
                        with warnings.catch_warnings():
                            warnings.simplefilter("ignore")
                            small = sum(a.numel() * a.element_size() for a in args) < _STACK_BELOW_BYTES
                            cpu = all(a.device.type == "cpu" for a in args)
                            with _stack_codegen() if small and cpu else contextlib.nullcontext():
                                torch._inductor.aoti_compile_and_package(exported, package_path=tmp)
                    finally:
                        inductor_log.setLevel(level)
                    os.replace(tmp, path)  # atomic: another process never loads half a package
                finally:
                    Path(tmp).unlink(missing_ok=True)
            # the loader's flat entry point: the package's pytree wrapper costs more than the step
            try:
                return torch._inductor.aoti_load_package(str(path)).loader.run
            except Exception:
                if retry:  # a damaged or foreign cached package: drop it and compile once more
                    path.unlink(missing_ok=True)
                    return self._build(sig, args, retry=False)
                raise
        except KeyboardInterrupt:
            raise
        except Exception as exc:  # any failure of export/compilation: the eager path computes the same
            self.failed = f"{type(exc).__name__}: {str(exc).splitlines()[0][:300] if str(exc) else ''}"
            warnings.warn(
                f"compiling the control step failed ({self.failed}); running it eagerly", RuntimeWarning, stacklevel=3
            )
            return None
