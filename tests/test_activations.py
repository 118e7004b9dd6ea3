"""Specifications of roadsfm.models.activations: the fused ELU equals ATen's ELU, forward and backward."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from roadsfm.models import DepthNet
from roadsfm.models.activations import ELU, elu_from_exp


pytestmark = pytest.mark.usefixtures("one_thread")


def _inputs(dtype=torch.float32, channels_last=False):
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 5, 7, 9, generator=g) * 3.0
    x[0, 0, 0, :6] = torch.tensor([0.0, -1e-9, 1e-9, -30.0, 30.0, -1e-3])
    x = x.to(dtype)
    return x.contiguous(memory_format=torch.channels_last) if channels_last else x


def test_exp_form_equals_elu_in_float64():
    x = _inputs(torch.float64)
    torch.testing.assert_close(elu_from_exp(x), F.elu(x), rtol=0, atol=1e-15)


@pytest.mark.parametrize("channels_last", [False, True])
def test_fused_forward_equals_aten_elu_in_float32(channels_last):
    x = _inputs(channels_last=channels_last)
    out = ELU(fused=True)(x)
    assert out.dtype == x.dtype and out.shape == x.shape
    # exp rounds to 2^-24 near 1: at most about 6e-8 from ATen's expm1
    assert (out - F.elu(x)).abs().max().item() < 1.2e-7


def test_fused_forward_in_bfloat16_is_within_one_rounding_of_aten():
    x = _inputs(torch.bfloat16)
    out, ref = ELU(fused=True)(x), F.elu(x)
    assert out.dtype == torch.bfloat16
    exact = F.elu(x.double())
    # both round the float32 result to bfloat16 once: each within half a bfloat16 ulp (2^-9 relative) of the truth
    assert ((out.double() - exact).abs() <= exact.abs() * 2.0 ** -8 + 1e-6).all()
    assert ((ref.double() - exact).abs() <= exact.abs() * 2.0 ** -8 + 1e-6).all()


def test_fused_backward_is_atens_elu_backward():
    x = _inputs().requires_grad_()
    grad_out = torch.randn_like(x)
    out = ELU(fused=True)(x)
    assert type(out.grad_fn).__name__ == "_FusedELUFunctionBackward"  # the fused path ran, not a fallback
    (g_fused,) = torch.autograd.grad(out, x, grad_out)
    x_ref = x.detach().clone().requires_grad_()
    (g_ref,) = torch.autograd.grad(F.elu(x_ref), x_ref, grad_out)
    torch.testing.assert_close(g_fused, g_ref, rtol=1e-6, atol=1e-7)


def test_unfused_module_is_plain_elu():
    x = _inputs()
    assert torch.equal(ELU(fused=False)(x), F.elu(x))


def test_traced_module_records_atens_elu():
    """export.py traces the networks: the graph must hold aten::elu, not the compiled function."""
    traced = torch.jit.trace(ELU(fused=True), (_inputs(),))
    assert "aten::elu" in str(traced.graph)
    torch.testing.assert_close(traced(_inputs()), F.elu(_inputs()))


def test_depth_net_with_fused_elu_gives_the_same_disparities_and_gradients():
    torch.manual_seed(0)
    fused = DepthNet(fused_elu=True, init_depth=10.0)
    plain = DepthNet(fused_elu=False, init_depth=10.0)
    plain.load_state_dict(fused.state_dict())
    image = torch.rand(2, 3, 64, 128, generator=torch.Generator().manual_seed(1))
    outs = [net(image) for net in (fused, plain)]
    for a, b in zip(*outs):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    for net, out in zip((fused, plain), outs):
        sum(d.mean() for d in out).backward()
    for (name, p_fused), p_plain in zip(fused.named_parameters(), plain.parameters()):
        rel = (p_fused.grad - p_plain.grad).norm() / p_plain.grad.norm().clamp(min=1e-12)
        assert rel < 1e-4, name
