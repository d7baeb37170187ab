"""The two AOTInductor internals the compiled step uses for speed, gated on the torch versions they
were tested with. Everything else in :mod:`torch_nnosc.compiled` uses public calls only.

1. **Stack-allocated intermediates** (``_StackWrapper``, a subclass of Inductor's private
   ``CppWrapperCpuArrayRef``, installed in the process-wide CPU codegen registry for the duration
   of one compilation). A B = 1 step is a few hundred tiny operations whose intermediates, as heap
   tensors, cost more than their arithmetic.
2. **The loader's flat entry point** (``AOTICompiledModel.loader.run``). The public
   ``AOTICompiledModel.__call__`` parses the call's pytree specs from JSON on every call.

Measured with ``python scripts/bench.py --only steps`` (both paths in one run: docs/benchmarks.md);
outside :data:`TESTED_TORCH`, or with ``TORCH_NNOSC_AOTI_INTERNALS=0``, neither is used and
:func:`status` says why.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
from collections.abc import Callable, Iterator
from typing import Any

import torch

__all__ = ["TESTED_TORCH", "status", "stack_codegen", "flat_runner"]

# "major.minor" releases of torch these internals were tested with (CI: torch==2.13.0)
TESTED_TORCH = ("2.13",)
_STACK_BUDGET_BYTES = 256 * 1024  # of stack arrays per call; a step's other buffers go on the heap


def status(part: str = "") -> tuple[bool, str]:
    """``(used, why)``: whether the internals are used in this process, and the reason.

    ``part`` asks for one of them, ``"stack"`` or ``"runner"``: ``TORCH_NNOSC_AOTI_INTERNALS=stack``
    (or ``=runner``) keeps only that one, to measure each alone; ``=0`` turns both off."""
    setting = os.environ.get("TORCH_NNOSC_AOTI_INTERNALS", "1").strip().lower()
    if setting not in ("1", "on", "true", "yes", "stack", "runner"):  # 0, off, false, no, or unknown
        return False, f"off (TORCH_NNOSC_AOTI_INTERNALS={setting})"
    if part and setting in ("stack", "runner") and setting != part:
        return False, f"off (TORCH_NNOSC_AOTI_INTERNALS={setting})"
    release = ".".join(torch.__version__.split("+")[0].split(".")[:2])
    if release not in TESTED_TORCH:
        return False, f"off: torch {torch.__version__} is not a tested release ({', '.join(TESTED_TORCH)})"
    if _stack_wrapper() is None:
        return False, "off: this torch lacks CppWrapperCpuArrayRef"
    return True, f"on (torch {torch.__version__})"


@functools.lru_cache(maxsize=1)
def _stack_wrapper() -> type | None:
    """AOTInductor's stack-allocating CPU wrapper, told to keep graph outputs on the heap."""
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
        # (see stack_codegen), no intermediate's stack array can become an output either.
        @staticmethod
        def create(
            is_subgraph: bool,
            subgraph_name: str | None,
            parent_wrapper: object,  # Inductor's PythonWrapperCodegen | None, unused
            partition_signatures: ir.GraphPartitionSignature | None = None,
        ) -> _StackWrapper:
            return _StackWrapper()

        def can_stack_allocate_buffer(self, buffer: Any) -> bool:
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
            for output in V.graph.graph_outputs:
                node: object = output
                while isinstance(node, ir.IRNode):  # an output, the view it is, the buffer below
                    with contextlib.suppress(AttributeError, NotImplementedError):
                        names.add(node.get_name())
                    node = getattr(node, "data", None)
            return names

    return _StackWrapper


@contextlib.contextmanager
def stack_codegen() -> Iterator[dict[str, Any]]:
    """Within: compilations put a step's intermediates on the stack; yields the Inductor options
    that go with it (for ``aoti_compile_and_package(inductor_configs=...)``)."""
    from torch._inductor.codegen import common

    common.init_backend_registration()
    registered = common.device_codegens["cpu"]
    # the wrapper class is chosen per device from this registry: ours for this compilation only
    # (process-wide while it runs: the package compiles its steps one at a time)
    common.device_codegens["cpu"] = dataclasses.replace(registered, cpp_wrapper_codegen=_stack_wrapper())
    try:
        yield {
            "aot_inductor.allow_stack_allocation": True,
            "inplace_buffers": False,
            "allow_buffer_reuse": False,
            "fx_graph_cache": False,  # its key does not see the wrapper class
        }
    finally:
        common.device_codegens["cpu"] = registered


def flat_runner(compiled: Any) -> Callable[[list[torch.Tensor]], list[torch.Tensor]]:
    """The flat ``run(list_of_tensors) -> list_of_tensors`` of a loaded package."""
    return compiled.loader.run
