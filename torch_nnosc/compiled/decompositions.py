"""Decompositions used when a control step is compiled: small dense linear algebra as tensor arithmetic.

A control step multiplies and factors tiny blocks (4x4 transforms, 6x6 ``J Jᵀ``). Eagerly, one
BLAS/LAPACK call per block batch is the fastest way. In a compiled kernel each such call is an
opaque library call that loops over the batch one small matrix at a time, at a cost far above its
arithmetic (at B = 1024: 1.5 ms for the forward kinematics' 4x4 products, 0.8 ms for one 6x6
Cholesky and inverse). Written as broadcast multiplies, sums and a fixed sequence of scalar
operations per entry, they fuse into the generated loops instead. :func:`step_decompositions`
is the table handed to ``ExportedProgram.run_decompositions`` before AOTInductor compiles the step;
the eager step keeps ``torch.bmm`` and ``torch.linalg``, and computes the same to rounding.
"""

from __future__ import annotations

import torch

__all__ = [
    "bmm_as_sum",
    "cholesky_ex_unrolled",
    "cholesky_inverse_unrolled",
    "cumsum_unrolled",
    "step_decompositions",
]


def bmm_as_sum(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a @ b`` for ``a (B, m, k)``, ``b (B, k, n)`` as ``Σ_k a_ik b_kj``: a multiply and a sum."""
    return (a.unsqueeze(-1) * b.unsqueeze(-3)).sum(dim=-2)


def _matrix(rows: list[list[torch.Tensor]]) -> torch.Tensor:
    return torch.stack([torch.stack(row, dim=-1) for row in rows], dim=-2)


def cholesky_ex_unrolled(
    A: torch.Tensor, upper: bool = False, check_errors: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """``torch.linalg.cholesky_ex`` for a batch of small real ``A (..., m, m)``, column by column.

    Returns ``(L, info)`` as torch does: ``info (...) int32`` is 0 where ``A`` is positive definite,
    else the order of the first leading minor that is not (a NaN pivot counts as not); ``L`` is
    unspecified where ``info ≠ 0``. Only the lower (``upper``: the upper) triangle of ``A`` is read.
    ``NotImplemented`` (the decomposition table then keeps torch's op) for ``check_errors=True``,
    a complex or an empty ``A``.
    """
    m = A.shape[-1]
    if check_errors or A.is_complex() or m == 0:
        return NotImplemented
    if upper:  # factor Uᵀ U from the upper triangle: the lower factor of Aᵀ, transposed
        A = A.transpose(-1, -2)
    a = [[A[..., i, j] for j in range(m)] for i in range(m)]
    L: dict[tuple[int, int], torch.Tensor] = {}  # L[i, j], j <= i
    info = torch.zeros(A.shape[:-2], dtype=torch.int32, device=A.device)
    for j in range(m):
        d = a[j][j]
        for k in range(j):
            d = d - L[j, k] * L[j, k]
        info = torch.where((info == 0) & ~(d > 0), torch.full_like(info, j + 1), info)
        pivot = torch.sqrt(d)
        L[j, j] = pivot
        for i in range(j + 1, m):
            s = a[i][j]
            for k in range(j):
                s = s - L[i, k] * L[j, k]
            L[i, j] = s / pivot
    zero = torch.zeros_like(a[0][0])
    out = _matrix([[L[i, j] if j <= i else zero for j in range(m)] for i in range(m)])
    return (out.transpose(-1, -2) if upper else out), info


def cholesky_inverse_unrolled(L: torch.Tensor, upper: bool = False) -> torch.Tensor:
    """``torch.cholesky_inverse``: ``(L Lᵀ)⁻¹`` from a lower (or, ``upper``, upper) Cholesky factor
    ``(..., m, m)``, by forward substitution for ``X = L⁻¹`` and then ``Xᵀ X``. ``NotImplemented``
    (torch's op is kept) for a complex or an empty factor."""
    if L.is_complex() or L.shape[-1] == 0:
        return NotImplemented
    if upper:
        L = L.transpose(-1, -2)
    m = L.shape[-1]
    ell = [[L[..., i, j] for j in range(m)] for i in range(m)]
    X: dict[tuple[int, int], torch.Tensor] = {}  # X[i, j], j <= i
    for i in range(m):
        X[i, i] = 1.0 / ell[i][i]
        for j in range(i):
            s = ell[i][j] * X[j, j]
            for k in range(j + 1, i):
                s = s + ell[i][k] * X[k, j]
            X[i, j] = -s * X[i, i]
    inv: dict[tuple[int, int], torch.Tensor] = {}
    for i in range(m):
        for j in range(i + 1):
            s = X[i, i] * X[i, j]
            for k in range(i + 1, m):
                s = s + X[k, i] * X[k, j]
            inv[i, j] = inv[j, i] = s
    return _matrix([[inv[i, j] for j in range(m)] for i in range(m)])


_CUMSUM_UNROLL_MAX = 32


def cumsum_unrolled(x: torch.Tensor, dim: int, dtype: torch.dtype | None = None) -> torch.Tensor:
    """``torch.cumsum`` of a floating ``x`` along a short dimension (at most 32 entries: a chain's
    joints) as a running sum of its slices, in torch's order and accumulate type. Compiled, torch's op is a
    library call, and a step with one keeps all its intermediates on the heap (the Jacobian
    derivative of the Lagrangian step: 119 µs a call with it, at B = 1). ``NotImplemented`` for an
    integer, complex, half-precision, 0-d or empty ``x``, a longer dimension or a change of dtype."""
    if (
        x.ndim == 0
        or x.dtype not in (torch.float32, torch.float64)  # half and bfloat16 accumulate in float32
        or (dtype is not None and dtype != x.dtype)
    ):
        return NotImplemented
    dim = dim % x.ndim
    if not 0 < x.shape[dim] <= _CUMSUM_UNROLL_MAX:
        return NotImplemented
    # torch's CPU kernel accumulates float32 in float64 (its accumulate type): so does this sum
    acc = torch.float64 if x.dtype == torch.float32 and x.device.type == "cpu" else x.dtype
    parts = x.to(acc).unbind(dim)
    out = [parts[0]]
    for part in parts[1:]:
        out.append(out[-1] + part)
    return torch.stack(out, dim=dim).to(x.dtype)


def step_decompositions() -> dict:
    """Export's default decompositions plus the four above (``aten.bmm``, ``aten.linalg_cholesky_ex``,
    ``aten.cholesky_inverse``, ``aten.cumsum``), for ``ExportedProgram.run_decompositions``."""
    table = torch.export.default_decompositions()
    aten = torch.ops.aten
    table[aten.bmm.default] = bmm_as_sum
    table[aten.linalg_cholesky_ex.default] = cholesky_ex_unrolled
    table[aten.cholesky_inverse.default] = cholesky_inverse_unrolled
    table[aten.cumsum.default] = cumsum_unrolled
    return table
