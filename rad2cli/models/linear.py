"""Linear layers and two-layer MLPs on oneDNN's CPU matmul.

Why: torch's CPU ``addmm`` calls MKL's sgemm, which on the AMD EPYC (Zen 5, AVX-512)
machines of this kind runs a 1024³ product at 184 of the 449 GFLOP/s two cores can do
(``cpu_peak.py``), where oneDNN, which dispatches on the instruction set rather than the
vendor, runs it at 408; the skinny products of a decision batch (2048 × 128 × 256) alike.
oneDNN also adds the bias and the GELU inside the matmul, a memory pass saved each. A
decision batch of the paper's setting runs 1.39× faster (``benchmarks/generator_throughput.py
--linear aten onednn``; docs/performance.md).

Where: float32 CPU tensors. Without autograd (``torch.no_grad``, ``torch.inference_mode``:
planning in rollouts, ``rad2 eval``, ``curate``, RL collection) the op runs as is, with the
GELU of an :class:`MLP` fused in; with autograd (pretraining, RL updates) a
:class:`torch.autograd.Function` runs the forward and both backward products on it too
(1.22× per training step of G or of D).

Results: the same products summed in oneDNN's order, so outputs and gradients can differ
from ``F.linear``'s by float32 rounding (none on the shapes ``tests/models/test_linear.py`` checks; 1e-4 on
sums of 512 terms of magnitude ~20). Each backend is deterministic for a fixed thread count.
``RAD2_LINEAR=aten`` (read at import) or :func:`linear_backend` selects torch's path.
"""

from __future__ import annotations

import os
from contextlib import contextmanager

import torch
import torch.nn.functional as F
from torch import nn

from rad2cli.errors import Rad2InputError

LINEAR_BACKENDS = ("onednn", "aten")
"""``onednn``: oneDNN's op where it applies (the default where torch has it); ``aten``:
always ``F.linear``."""


def _onednn_op():
    if not torch.backends.mkldnn.is_available():
        return None
    try:
        return torch.ops.mkldnn._linear_pointwise
    except (AttributeError, RuntimeError):  # a torch built without it
        return None


_OP = _onednn_op()
_backend = os.environ.get("RAD2_LINEAR", "onednn")
if _backend not in LINEAR_BACKENDS:
    raise Rad2InputError(f"RAD2_LINEAR={_backend!r} must be one of {', '.join(LINEAR_BACKENDS)}",
                         field="RAD2_LINEAR")


def onednn_op():
    """torch's oneDNN linear op (x (..., K), W (N, K), b (N) or None, attr, scalars,
    algorithm) → (..., N), or None where this torch lacks it."""
    return _OP


def active_backend() -> str:
    """The backend in force now: "onednn" only where torch has the op."""
    return "onednn" if _backend == "onednn" and _OP is not None else "aten"


@contextmanager
def linear_backend(name: str):
    """Use ``name`` (one of :data:`LINEAR_BACKENDS`) inside the block (benchmarks, tests)."""
    global _backend
    if name not in LINEAR_BACKENDS:
        raise ValueError(f"linear backend {name!r} must be one of {', '.join(LINEAR_BACKENDS)}")
    old, _backend = _backend, name
    try:
        yield
    finally:
        _backend = old


def _usable(x: torch.Tensor, weight: torch.Tensor) -> bool:
    """oneDNN applies: it is the backend in force, and float32 on the CPU."""
    return (active_backend() == "onednn" and x.device.type == "cpu" and x.dtype == torch.float32
            and weight.dtype == torch.float32)


def _records_grad(*tensors: torch.Tensor | None) -> bool:
    return torch.is_grad_enabled() and any(t is not None and t.requires_grad for t in tensors)


class _OneDNNLinear(torch.autograd.Function):
    """y = x Wᵀ + b with every product on oneDNN: dx = dy W, dW = dyᵀ x, db = Σ dy."""

    @staticmethod
    def forward(ctx, x, weight, bias):
        ctx.save_for_backward(x, weight)
        ctx.has_bias = bias is not None
        return _OP(x, weight, bias, "none", [], "")

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, dy):
        x, weight = ctx.saved_tensors
        dy2 = dy.reshape(-1, dy.shape[-1])
        dx = _OP(dy, weight.t().contiguous(), None, "none", [], "") if ctx.needs_input_grad[0] else None
        dw = (_OP(dy2.t().contiguous(), x.reshape(-1, x.shape[-1]).t().contiguous(), None, "none", [], "")
              if ctx.needs_input_grad[1] else None)
        db = dy2.sum(0) if ctx.has_bias and ctx.needs_input_grad[2] else None
        return dx, dw, db


def linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """``F.linear(x, weight, bias)`` on oneDNN where it applies (module docstring)."""
    if not _usable(x, weight):
        return F.linear(x, weight, bias)
    if _records_grad(x, weight, bias):
        return _OneDNNLinear.apply(x, weight, bias)
    return _OP(x, weight, bias, "none", [], "")


class Linear(nn.Linear):
    """``nn.Linear`` (same parameters and state dict) on oneDNN where it applies."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return linear(x, self.weight, self.bias)


class MLP(nn.Sequential):
    """Two-layer GELU MLP: children Linear, GELU, Dropout, Linear (the state-dict keys of
    the ``nn.Sequential`` it replaces); without autograd, the bias and GELU are fused into
    the first matmul."""

    def __init__(self, d_in: int, d_hidden: int, d_out: int, dropout: float = 0.0):
        super().__init__(Linear(d_in, d_hidden), nn.GELU(), nn.Dropout(dropout), Linear(d_hidden, d_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        first, drop, last = self[0], self[2], self[3]
        if (_usable(x, first.weight) and not _records_grad(x, first.weight, first.bias)
                and not (self.training and drop.p > 0)):
            return last(_OP(x, first.weight, first.bias, "gelu", [], "none"))
        return super().forward(x)
