"""ELU (alpha = 1) as one fused, vectorised loop on CPUs: the Depth-CNN decoder's activation.

ATen's CPU ELU goes through expm1, which ran about 7 ns an element on the 2-core machines here (a 16-channel
640x192 batch of 8 took 110-130 ms, fp32 or bf16, against 5-30 ms for exp or a copy): a fifth of the
decoder's forward time. ELU(x) = max(x, exp(min(x, 0)) - 1) for every x (e^x >= 1 + x), and torch.compile
turns that into one loop over the vectorised exp. The backward is ATen's own ELU backward from the output,
as nn.ELU(inplace=True) computes it (BENCHMARKS.md, issue 10).
"""

from __future__ import annotations

import functools

import torch
import torch.nn.functional as F
from torch import nn


def elu_from_exp(x: torch.Tensor) -> torch.Tensor:
    """ELU with alpha 1 written with exp instead of expm1: max(x, exp(min(x, 0)) - 1), any shape.

    In float32 it differs from F.elu by at most about 6e-8 (the rounding of exp near 1).

    >>> elu_from_exp(torch.tensor([-1.0, 0.0, 2.0])).tolist()
    [-0.6321205496788025, 0.0, 2.0]
    """
    return torch.maximum(x, torch.exp(torch.clamp(x, max=0.0)) - 1.0)


@functools.cache
def _compiled_elu():
    # dynamic shapes: one graph for the decoder's ten activation sizes (a recompile per dtype and layout).
    return torch.compile(elu_from_exp, dynamic=True)


class _FusedELUFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        out = _compiled_elu()(x)
        ctx.save_for_backward(out)
        return out

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        (out,) = ctx.saved_tensors
        # alpha, scale, input_scale = 1; is_result: the derivative from the output, as in-place ELU's.
        return torch.ops.aten.elu_backward(grad, 1.0, 1.0, 1.0, True, out)


class ELU(nn.Module):
    """nn.ELU() with a fused CPU path (`fused=True`): the same values to float rounding and ATen's backward.

    The plain F.elu runs where the fused loop would not help or cannot go: off the CPU, under
    torch.jit tracing or scripting and in ONNX export (export.py). Inside an outer torch.compile the
    exp form is traced directly, so the outer compiler fuses it.
    """

    def __init__(self, fused: bool = True):
        super().__init__()
        self.fused = bool(fused)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.fused or x.device.type != "cpu" or torch.jit.is_scripting() or torch.jit.is_tracing() \
                or torch.onnx.is_in_onnx_export():
            return F.elu(x)
        if torch.compiler.is_compiling():
            return elu_from_exp(x)
        return _FusedELUFunction.apply(x)

    def extra_repr(self) -> str:
        return f"fused={self.fused}"
