"""Three-layer networks (eqs. 37-40) and the four dynamic-term estimators of eq. (17).

A network maps an input vector ``z`` whose first element is 1 (it carries the hidden
thresholds θ_k as V's first row) to a vector or a matrix:

    u = Wᵀ σ(Vᵀ z),   σ(s) = 1 / (1 + exp(−a s)),   σ' = a σ (1 − σ)           (38)
    U_ij = Σ_k W_kij σ_k                                                         (39-40)

Shapes, batch-first with **per-robot weights** (robot b adapts its own copy):
``z: (B, N1)``, ``V: (B, N1, N2)``, ``W: (B, N2, N3)`` (vector output) or
``W: (B, N2, N3, N4)`` (matrix output). The weights are buffers, not Parameters: they are
trained only by the Lyapunov update laws of :mod:`torch_nnosc.control.laws`, never by autograd.

Input features (the paper leaves them open; eq. 17 and section 4.5 name the arguments), for an
arm of n joints: ``M̂x(q)`` and ``ĝx(q)`` see ``[1, sin q, cos q]`` (N1 = 1 + 2n); ``B̂x(q, ẋ0)``
sees ``[1, sin q, cos q, ẋ0 / v_scale]`` (N1 = 7 + 2n) and ``τ̂x(q, q̂̇)`` sees
``[1, sin q, cos q, q̂̇ / qd_scale]`` (N1 = 1 + 3n). ``sin``/``cos`` keep the features bounded and
periodic in the joint angles; the velocity scales bring typical speeds to order one.

Initialisation: zero by default, as in the paper. With every weight zero, all hidden nodes get
the same update forever (σ_k = ½ for all k and W's columns stay equal), so the hidden layer
never differentiates: the network behaves as one hidden node with N2 times the gain.
``init="random"`` draws V from a seeded N(0, scale²) to break that symmetry; W still starts at
zero so the output starts at zero. The trade-off: the paper's stability argument (Proposition
4.1, condition 84) is written for zero initial weights; a small random V only moves ‖Z(0)‖ away
from zero by its norm, which must stay below the bound Z_M.
"""

from __future__ import annotations

import math
from typing import NamedTuple, cast

import torch
from torch import nn

from torch_nnosc._checks import (
    TensorLike,
    as_batch,
    check_device,
    check_dtype,
    check_memory,
    finite_number,
    positive_int,
)
from torch_nnosc.choices import InitMode, NetworkName, check_choice, options
from torch_nnosc.errors import ConfigError

__all__ = [
    "NetOutput",
    "ThreeLayerNetwork",
    "network_forward",
    "joint_features",
    "network_inputs",
    "TermOutputs",
    "TermNetworks",
    "NETWORKS",
]

NETWORKS: tuple[str, ...] = options(NetworkName)


class NetOutput(NamedTuple):
    """What one forward pass gives the update laws, so nothing is recomputed."""

    u: torch.Tensor  # (B, N3) or (B, N3, N4)
    sigma: torch.Tensor  # (B, N2) hidden activations σ(Vᵀz)
    sigma_prime: torch.Tensor  # (B, N2) σ' = a σ (1 − σ)
    z: torch.Tensor  # (B, N1) the input, leading 1 included


def network_forward(W: torch.Tensor, V: torch.Tensor, z: torch.Tensor, slope: float) -> NetOutput:
    """Eqs. (38)-(40): ``u = Wᵀ σ(a Vᵀ z)`` for ``W (B, N2, N3[, N4])``, ``V (B, N1, N2)``, ``z (B, N1)``."""
    sigma = torch.sigmoid(slope * (z.unsqueeze(1) @ V).squeeze(1))
    u = (sigma.unsqueeze(1) @ W.flatten(2)).view(W.shape[0], *W.shape[2:])
    return NetOutput(u, sigma, slope * sigma * (1.0 - sigma), z)


def joint_features(q: torch.Tensor) -> torch.Tensor:
    """``[1, sin q, cos q]``: ``q (..., n) [rad] -> (..., 1 + 2n)`` (a step's ``(B, n)``, a log's ``(B, N, n)``)."""
    return torch.cat([torch.ones_like(q[..., :1]), torch.sin(q), torch.cos(q)], dim=-1)


def network_inputs(
    q: torch.Tensor,
    x0_dot: torch.Tensor,
    qhat_dot: torch.Tensor,
    task_velocity_scale: float,
    joint_velocity_scale: float,
) -> dict[str, torch.Tensor]:
    """The input vectors ``z_p`` of eq. (17) (each with its leading 1), keyed by network."""
    zq = joint_features(q)
    return {
        "M": zq,
        "g": zq,
        "B": torch.cat([zq, x0_dot / task_velocity_scale], dim=-1),
        "tau": torch.cat([zq, qhat_dot / joint_velocity_scale], dim=-1),
    }


class ThreeLayerNetwork(nn.Module):
    """``u = Wᵀ σ(Vᵀ z)`` with per-robot weights (eqs. 37-40).

    Args:
        n_inputs: N1, the length of ``z`` including its leading 1.
        n_hidden: N2.
        out_shape: ``(N3,)`` for a vector output or ``(N3, N4)`` for a matrix output.
        batch_size: B, the number of robots (each with its own weights).
        slope: sigmoid slope ``a`` of eq. (38).
        init: ``"zero"`` (paper) or ``"random"`` (V ~ N(0, init_scale²), W = 0).
        seed: generator seed for ``init="random"``.
    """

    V: torch.Tensor  # (B, N1, N2) buffer
    W: torch.Tensor  # (B, N2, N3[, N4]) buffer

    def __init__(
        self,
        n_inputs: int,
        n_hidden: int,
        out_shape: tuple[int, ...],
        batch_size: int = 1,
        slope: float = 1.0,
        init: InitMode = "zero",
        init_scale: float = 0.1,
        seed: int = 0,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ):
        super().__init__()
        check_dtype(dtype)
        if device is not None:
            check_device(device)
        out_shape = tuple(int(s) for s in out_shape)
        if len(out_shape) not in (1, 2) or min(out_shape) < 1:
            raise ConfigError(f"out_shape must be (N3,) or (N3, N4) with positive sizes, got {out_shape}")
        self.n_inputs = positive_int(n_inputs, "n_inputs")
        self.n_hidden = positive_int(n_hidden, "n_hidden")
        self.batch_size = positive_int(batch_size, "batch_size")
        self.out_shape = out_shape
        self.slope = finite_number(slope, "slope")
        size = torch.empty((), dtype=dtype).element_size()
        check_memory(
            2 * batch_size * n_hidden * (n_inputs + math.prod(out_shape)) * size,
            f"a network of {batch_size} x {n_hidden} hidden nodes",
        )
        self.register_buffer("V", torch.zeros(batch_size, n_inputs, n_hidden, dtype=dtype, device=device))
        self.register_buffer("W", torch.zeros(batch_size, n_hidden, *out_shape, dtype=dtype, device=device))
        self.reset_weights(init, init_scale, seed)

    @property
    def is_matrix(self) -> bool:
        return len(self.out_shape) == 2

    @torch.no_grad()
    def reset_weights(self, init: InitMode = "zero", init_scale: float = 0.1, seed: int = 0) -> None:
        """Zero W; V zero (``"zero"``) or seeded N(0, init_scale²) (``"random"``)."""
        check_choice(init, InitMode, "init", ConfigError)
        self.W.zero_()
        if init == "zero":
            self.V.zero_()
        else:
            scale = finite_number(init_scale, "init_scale")
            gen = torch.Generator(device="cpu").manual_seed(positive_int(seed, "seed", minimum=0))
            self.V.copy_((torch.randn(self.V.shape, generator=gen, dtype=torch.float64) * scale).to(self.V))

    def forward_tensor(self, z: torch.Tensor) -> NetOutput:
        """Kernel: ``z (B, N1)`` of the buffers' dtype/device."""
        return network_forward(self.W, self.V, z, self.slope)

    def forward(self, z: TensorLike) -> NetOutput:
        z = as_batch(z, "z", self.n_inputs, dtype=self.W.dtype, device=self.W.device, batch=self.batch_size)
        return self.forward_tensor(z)

    def extra_repr(self) -> str:
        return (
            f"N1={self.n_inputs}, N2={self.n_hidden}, out={self.out_shape}, batch={self.batch_size}, slope={self.slope}"
        )


class TermOutputs(NamedTuple):
    """The four estimates of eq. (17) and the forward passes behind them."""

    M: torch.Tensor  # (B, 6, 6) M̂x [kg, kg m, kg m²]
    B: torch.Tensor  # (B, 6, 6) B̂x [kg/s, ...]
    g: torch.Tensor  # (B, 6) ĝx [N; N m]
    tau: torch.Tensor  # (B, 6) τ̂x [N; N m]
    nets: dict[str, NetOutput]


class TermNetworks(nn.Module):
    """The four estimators ``M̂x(q)``, ``B̂x(q, ẋ0)``, ``ĝx(q)``, ``τ̂x(q, q̂̇)`` of eq. (17).

    Args:
        n_dof: number of joints n (inputs); the task space has m = 6 rows (outputs).
        n_hidden: N2 for every network (as in the paper).
        slope: sigmoid slope a.
        task_velocity_scale: ``[m/s]`` divides ``ẋ0`` in B̂'s input.
        joint_velocity_scale: ``[rad/s]`` divides ``q̂̇`` in τ̂'s input.
    """

    TERMS = NETWORKS

    def net(self, term: str) -> ThreeLayerNetwork:
        """The estimator of one term (``"M"``, ``"B"``, ``"g"`` or ``"tau"``), typed."""
        return cast(ThreeLayerNetwork, self.nets[term])

    def __init__(
        self,
        n_dof: int = 6,
        n_hidden: int = 10,
        batch_size: int = 1,
        slope: float = 1.0,
        task_velocity_scale: float = 0.25,
        joint_velocity_scale: float = 0.5,
        init: InitMode = "zero",
        init_scale: float = 0.1,
        seed: int = 0,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ):
        super().__init__()
        self.task_velocity_scale = finite_number(task_velocity_scale, "task_velocity_scale")
        self.joint_velocity_scale = finite_number(joint_velocity_scale, "joint_velocity_scale")
        self.n_dof, self.m = positive_int(n_dof, "n_dof"), 6
        self.slope = finite_number(slope, "slope")
        n_q = 1 + 2 * self.n_dof
        inputs = {"M": n_q, "B": n_q + self.m, "g": n_q, "tau": n_q + self.n_dof}
        outputs = {"M": (self.m, self.m), "B": (self.m, self.m), "g": (self.m,), "tau": (self.m,)}
        self.nets = nn.ModuleDict(
            {
                t: ThreeLayerNetwork(
                    inputs[t], n_hidden, outputs[t], batch_size, slope, init, init_scale, seed + i, dtype, device
                )
                for i, t in enumerate(self.TERMS)
            }
        )

    @property
    def batch_size(self) -> int:
        return self.net("g").batch_size

    @property
    def n_hidden(self) -> int:
        return self.net("g").n_hidden

    def inputs(self, q: torch.Tensor, x0_dot: torch.Tensor, qhat_dot: torch.Tensor) -> dict[str, torch.Tensor]:
        """The input vectors ``z_p`` (each with its leading 1)."""
        return network_inputs(q, x0_dot, qhat_dot, self.task_velocity_scale, self.joint_velocity_scale)

    def forward_tensor(self, q: torch.Tensor, x0_dot: torch.Tensor, qhat_dot: torch.Tensor) -> TermOutputs:
        z = self.inputs(q, x0_dot, qhat_dot)
        outs = {t: self.net(t).forward_tensor(z[t]) for t in self.TERMS}
        return TermOutputs(outs["M"].u, outs["B"].u, outs["g"].u, outs["tau"].u, outs)

    def forward(self, q: TensorLike, x0_dot: TensorLike, qhat_dot: TensorLike) -> TermOutputs:
        """Estimates at ``q (B,n) [rad]``, ``ẋ0 (B,6) [m/s; rad/s]``, ``q̂̇ (B,n) [rad/s]``."""
        W = self.net("g").W
        dtype, device, batch = W.dtype, W.device, self.batch_size
        return self.forward_tensor(
            as_batch(q, "q", self.n_dof, dtype=dtype, device=device, batch=batch),
            as_batch(x0_dot, "x0_dot", self.m, dtype=dtype, device=device, batch=batch),
            as_batch(qhat_dot, "qhat_dot", self.n_dof, dtype=dtype, device=device, batch=batch),
        )

    @property
    def weight_norm_names(self) -> tuple[str, ...]:
        """The keys of :meth:`weight_norms`, in order: ``W_M, V_M, W_B, V_B, W_g, V_g, W_tau, V_tau``."""
        return tuple(f"{w}_{t}" for t in self.TERMS for w in ("W", "V"))

    def weight_norms_stacked(self) -> torch.Tensor:
        """``(8, B)``: the norms of :meth:`weight_norms` as one tensor, rows in
        :attr:`weight_norm_names` order (a recorder converts it once per sample)."""
        rows = []
        for t in self.TERMS:  # the buffers dict directly: nn.Module attribute lookups cost ~1 µs each
            buffers = self.nets[t]._buffers
            for w in ("W", "V"):  # vector_norm directly: Tensor.norm's dispatch costs more than the sum
                weights = cast(torch.Tensor, buffers[w])
                rows.append(torch.linalg.vector_norm(weights.flatten(1), dim=1))
        return torch.stack(rows)

    def weight_norms(self) -> dict[str, torch.Tensor]:
        """Frobenius norms ``‖Ŵ_p‖``, ``‖V̂_p‖`` per robot, ``(B,)`` each, keys ``W_M``, ``V_M``, ..."""
        return dict(zip(self.weight_norm_names, self.weight_norms_stacked(), strict=True))
