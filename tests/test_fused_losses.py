"""The fused photometric path (all scales and sources at once) gives the plain path's numbers.

The two paths are the same function written with float operations in another order. In float64
they agree to rounding (1e-10 relative, losses and gradients). In float32, the precision of the
training losses (METHOD.md), the losses agree to 1e-5 relative and each network's gradient to 1e-3
(relative norm): the pixel coordinates K (R D K^-1 p + t) carry float32 rounding of about 1e-4 px
in either path, and the gradient through a sampled pixel depends on where in its pixel cell the
sample falls, so a few samples per image differ at the 1e-2 level in both directions. Neither
path is the more exact one; float64 shows that they compute the same thing.
"""

from __future__ import annotations

import pytest
import torch

from roadsfm.bench import build_module, make_batch
from roadsfm.geometry import invert_intrinsics, kitti_like_intrinsics, pose_vec_to_transform, warp_by_depth, warp_by_depths
from roadsfm.losses import identity_error, min_reprojection_losses, photometric_error, photometric_errors, reprojection_loss

RELATIVE_TOLERANCE = 1e-4  # function-level agreement in float32 (image errors, per-scale losses)
FLOAT64_TOLERANCE = 1e-10
LOSS_TOLERANCE = 1e-5  # whole-model float32 losses
GRADIENT_TOLERANCE = 1e-3  # whole-model float32 gradient of each network, relative norm
B, S, N, H, W = 2, 2, 4, 32, 80


def _scene(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    K = torch.as_tensor(kitti_like_intrinsics(W, H), dtype=torch.float32).expand(B, 3, 3).clone()
    sources = torch.rand(B, S, 3, H, W, generator=g)
    target = torch.rand(B, 3, H, W, generator=g)
    depths = 2.0 + 20.0 * torch.rand(B, N, 1, H, W, generator=g)
    pose = torch.cat([0.02 * torch.randn(B * S, 3, generator=g), 0.5 * torch.randn(B * S, 3, generator=g)], dim=1)
    s_T_t = pose_vec_to_transform(pose[:, :3], pose[:, 3:]).view(B, S, 4, 4)
    return target, sources, depths, K, invert_intrinsics(K), s_T_t


def _relative(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max().clamp(min=1e-12))


def test_warp_by_depths_equals_warp_by_depth_for_every_depth_and_source():
    target, sources, depths, K, inv_K, s_T_t = _scene()
    fused = warp_by_depths(sources, depths, K, inv_K, s_T_t)
    assert fused.shape == (B, N, S, 3, H, W)
    for n in range(N):
        for j in range(S):
            plain, _ = warp_by_depth(sources[:, j], depths[:, n], K, inv_K, s_T_t[:, j])
            assert (fused[:, n, j] - plain).abs().max() < 1e-4  # image values in [0, 1]


def test_warp_by_depths_names_misshapen_depths():
    target, sources, depths, K, inv_K, s_T_t = _scene()
    with pytest.raises(ValueError, match="depths must have shape"):
        warp_by_depths(sources, depths[:, :, :, :-1], K, inv_K, s_T_t)


def test_photometric_errors_equal_photometric_error_image_by_image():
    target, sources, *_ = _scene()
    fused = photometric_errors(sources, target)
    for j in range(S):
        assert _relative(fused[:, j], photometric_error(sources[:, j], target)[:, 0]) < RELATIVE_TOLERANCE


def test_photometric_errors_is_zero_for_the_target_itself():
    target, *_ = _scene()
    assert photometric_errors(target[:, None], target).abs().max() < 1e-6


def test_min_reprojection_losses_equal_reprojection_loss_depth_by_depth():
    target, sources, depths, K, inv_K, s_T_t = _scene()
    warped = warp_by_depths(sources, depths, K, inv_K, s_T_t)
    torch.manual_seed(2)
    identity = identity_error(target, sources)
    fused = min_reprojection_losses(target, warped, identity)
    for n in range(N):
        plain, _ = reprojection_loss(target, warped[:, n], identity=identity)
        assert abs(float(fused[n]) - float(plain)) / float(plain) < RELATIVE_TOLERANCE
    without_mask = min_reprojection_losses(target, warped, None)
    plain, _ = reprojection_loss(target, warped[:, 0], automask=False)
    assert abs(float(without_mask[0]) - float(plain)) / float(plain) < RELATIVE_TOLERANCE


def _losses_and_gradients(model, batch, fused: bool):
    model.fused_photometric = fused
    model.zero_grad(set_to_none=True)
    torch.manual_seed(7)  # the auto-masking tie-breaker draws from torch's generator
    terms = model.compute_losses(batch, model(batch["image_aug"]))
    terms["total"].backward()
    grads = {name: p.grad.clone() for name, p in model.named_parameters() if p.grad is not None}
    return {k: float(v.detach()) for k, v in terms.items()}, grads


def test_fused_and_plain_photometric_losses_and_gradients_agree_to_rounding_in_float64():
    target, sources, depths, K, inv_K, s_T_t = (x.double() for x in _scene())
    torch.manual_seed(2)
    identity = identity_error(target, sources)
    results = []
    for fused in (False, True):
        d, T = depths.clone().requires_grad_(), s_T_t.clone().requires_grad_()
        if fused:
            loss = min_reprojection_losses(target, warp_by_depths(sources, d, K, inv_K, T), identity).mean()
        else:
            per_scale = []
            for n in range(N):
                warped = torch.stack([warp_by_depth(sources[:, j], d[:, n], K, inv_K, T[:, j])[0] for j in range(S)], dim=1)
                per_scale.append(reprojection_loss(target, warped, identity=identity)[0])
            loss = torch.stack(per_scale).mean()
        results.append((loss, *torch.autograd.grad(loss, (d, T))))
    (plain, plain_d, plain_T), (fused, fused_d, fused_T) = results
    assert abs(float(fused - plain)) < FLOAT64_TOLERANCE * float(plain)
    assert _norm_relative(fused_d, plain_d) < FLOAT64_TOLERANCE and _norm_relative(fused_T, plain_T) < FLOAT64_TOLERANCE


def _norm_relative(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).norm() / b.norm())


def test_fused_and_plain_paths_give_the_same_losses_and_gradients_in_float32():
    torch.manual_seed(0)
    model, _ = build_module(["model.compile_photometric=false"])
    batch = make_batch(2, 64, 96, smooth=True)
    plain_terms, plain_grads = _losses_and_gradients(model, batch, fused=False)
    fused_terms, fused_grads = _losses_and_gradients(model, batch, fused=True)
    for name, value in plain_terms.items():
        assert abs(fused_terms[name] - value) <= LOSS_TOLERANCE * abs(value), name
    assert plain_grads.keys() == fused_grads.keys()
    for net in ("depth_net", "pose_net", "ground_net"):
        names = [name for name in plain_grads if name.startswith(net)]
        assert names, net
        plain = torch.cat([plain_grads[name].flatten() for name in names])
        fused = torch.cat([fused_grads[name].flatten() for name in names])
        assert _norm_relative(fused, plain) < GRADIENT_TOLERANCE, net


@pytest.mark.parametrize("fused", [True, False])
def test_a_precomputed_identity_error_gives_the_photometric_loss_it_would_compute(fused):
    # diagnose yaw scores many poses of one batch with one photometric_identity
    torch.manual_seed(0)
    model, _ = build_module(["model.compile_photometric=false"])
    model.fused_photometric = fused
    target, sources, depths, K, inv_K, s_T_t = _scene()
    out = {"depth": list(depths.unbind(1)), "s_T_t": s_T_t}
    with torch.no_grad():
        torch.manual_seed(7)  # the auto-mask's tie-breaker noise on the identity error draws from torch's generator
        computed = model.photometric_loss(target, sources, K, inv_K, out)
        torch.manual_seed(7)
        identity = model.photometric_identity(target, sources)
        assert identity.shape == (B, S, H, W)
        given = model.photometric_loss(target, sources, K, inv_K, out, identity=identity)
        masked_out = model.photometric_loss(target, sources, K, inv_K, out, identity=torch.zeros_like(identity))
    assert float(given) == float(computed)
    assert float(masked_out) < float(computed)  # a zero identity error masks every pixel: the identity is used
