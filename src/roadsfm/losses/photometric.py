"""Monodepth2's photometric loss: SSIM + L1 per pixel, minimum over source frames, auto-masking.

SSIM is kornia's definition (`kornia.metrics.ssim(x, y, 3)`: a sampled Gaussian window with
sigma 1.5, reflect padding "same", c1 = 0.01^2, c2 = 0.03^2), computed here by `ssim_map` as ONE
depthwise 3x3 convolution over the five stacked moments, which with gradients runs about 2.5x
faster on CPU than kornia's separable path (and faster than Monodepth2's five average pools);
tests/test_losses.py checks it against kornia.metrics.ssim. Monodepth2 averages a uniform 3x3
window instead; kornia's 3 taps are (0.307, 0.386, 0.307) per axis instead of (1/3, 1/3, 1/3),
so the centre pixel counts about 16 % more. The loss ranks pixels alike and stays within a few
percent of Monodepth2's (also tested), which is acceptable for a training loss.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from kornia.filters import get_gaussian_kernel1d

# Weight of the SSIM term against L1 (METHOD.md, Monodepth2, the paper: alpha = 0.85).
SSIM_WEIGHT = 0.85
SSIM_WINDOW = 3  # METHOD.md: SSIM 3x3
SSIM_SIGMA = 1.5  # kornia.metrics.ssim's Gaussian, whatever the window size
SSIM_C1 = 0.01**2  # SSIM's stabilisers for a data range of 1 (Wang et al. 2004, kornia, Monodepth2)
SSIM_C2 = 0.03**2
# Scale of the random tie-breaker added to the identity error (Monodepth2: 1e-5), so that on
# textureless areas where warped and unwarped errors tie exactly, neither wins systematically.
IDENTITY_TIE_BREAK = 1e-5

# The 3 taps (side, centre, side) of that Gaussian, as floats for `_gaussian_blur`.
_SSIM_TAPS = get_gaussian_kernel1d(SSIM_WINDOW, SSIM_SIGMA, dtype=torch.float64)[0].tolist()
assert SSIM_WINDOW == 3 and len(_SSIM_TAPS) == 3, "_gaussian_blur is written for a 3x3 window"

# error_fn(pred, target, alpha) -> (B, 1, H, W); photometric_error or e.g. torch.compile(photometric_error).
ErrorFn = Callable[[torch.Tensor, torch.Tensor, float], torch.Tensor]


def _check(x: torch.Tensor, name: str, shape: tuple) -> None:
    """ValueError naming `name` unless x.shape matches `shape` (None = any size)."""
    if x.dim() != len(shape) or any(s is not None and s != d for s, d in zip(shape, x.shape)):
        raise ValueError(f"{name} must have shape {tuple('*' if s is None else s for s in shape)}, got {tuple(x.shape)}")


def photometric_error(pred: torch.Tensor, target: torch.Tensor, alpha: float = SSIM_WEIGHT) -> torch.Tensor:
    """Per-pixel alpha (1 - SSIM) / 2 + (1 - alpha) |pred - target|, averaged over channels.

    Args:
        pred, target: (B, C, H, W) images in [0, 1]; computed in float32 (or float64 if given),
            with autocast off, whatever precision the networks ran in.
        alpha: weight of the SSIM term.

    Returns:
        (B, 1, H, W) error, 0 where the images agree.

    >>> x = torch.rand(1, 3, 8, 8)
    >>> float(photometric_error(x, x).abs().max()) < 1e-6
    True
    """
    _check(pred, "pred", (None, None, None, None))
    if target.shape != pred.shape:
        raise ValueError(f"target must have the shape of pred {tuple(pred.shape)}, got {tuple(target.shape)}")
    # Losses stay in float32 even when the networks run under bf16 autocast (METHOD.md).
    with torch.autocast(device_type=pred.device.type, enabled=False):
        dtype = torch.promote_types(torch.promote_types(pred.dtype, target.dtype), torch.float32)
        pred, target = pred.to(dtype), target.to(dtype)
        l1 = (pred - target).abs()
        dssim = ssim_map(pred, target).neg_().add_(1.0).mul_(0.5).clamp_(0.0, 1.0)
        return dssim.mul_(alpha).add_(l1, alpha=1.0 - alpha).mean(dim=1, keepdim=True)


def ssim_map(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Per-pixel SSIM (B, C, H, W) of images x, y (B, C, H, W) in [0, 1]; equals kornia.metrics.ssim(x, y, 3).

    The five local moments (x, y, x^2, y^2, xy) are stacked along channels and filtered by one
    depthwise convolution with kornia's 3x3 Gaussian over a reflect-padded border.
    """
    _check(x, "x", (None, None, None, None))
    if y.shape != x.shape:
        raise ValueError(f"y must have the shape of x {tuple(x.shape)}, got {tuple(y.shape)}")
    c = x.shape[1]
    kernel_1d = get_gaussian_kernel1d(SSIM_WINDOW, SSIM_SIGMA, device=x.device, dtype=x.dtype)[0]
    kernel = torch.outer(kernel_1d, kernel_1d).expand(5 * c, 1, SSIM_WINDOW, SSIM_WINDOW)
    pad = SSIM_WINDOW // 2
    moments = F.pad(torch.cat([x, y, x * x, y * y, x * y], dim=1), (pad, pad, pad, pad), mode="reflect")
    mu_x, mu_y, xx, yy, xy = F.conv2d(moments, kernel, groups=5 * c).split(c, dim=1)
    mu_xy, mu_xx, mu_yy = mu_x * mu_y, mu_x * mu_x, mu_y * mu_y
    num = (2 * mu_xy + SSIM_C1) * (2 * (xy - mu_xy) + SSIM_C2)
    den = (mu_xx + mu_yy + SSIM_C1) * ((xx - mu_xx) + (yy - mu_yy) + SSIM_C2)
    return num / den


def _gaussian_blur(x: torch.Tensor) -> torch.Tensor:
    """kornia's 3x3 SSIM Gaussian over each channel of x (..., H, W), reflect-padded to the same size.

    Written as two passes of shifted sums rather than a depthwise convolution: the same window,
    and elementwise work that torch.compile fuses with the SSIM around it (oneDNN's depthwise
    backward alone cost about a second a step at 320x96).
    """
    side, centre = _SSIM_TAPS[0], _SSIM_TAPS[1]
    p = F.pad(x.reshape(-1, *x.shape[-3:]), (1, 1, 1, 1), mode="reflect")  # reflect padding takes 4-D input
    rows = (p[..., :, :-2] + p[..., :, 2:]) * side + p[..., :, 1:-1] * centre
    return ((rows[..., :-2, :] + rows[..., 2:, :]) * side + rows[..., 1:-1, :] * centre).view(x.shape)


def photometric_errors(images: torch.Tensor, target: torch.Tensor, alpha: float = SSIM_WEIGHT) -> torch.Tensor:
    """`photometric_error` of K images per sample (B, K, C, H, W) against its target (B, C, H, W) -> (B, K, H, W).

    The target's local mean and variance are filtered once for all K images, so each image costs three
    filtered moments (x, x^2, x y) instead of five. The same numbers as `photometric_error` image by
    image, to float rounding (tests/test_losses.py). Float32 whatever the autocast state.
    """
    _check(target, "target", (None, None, None, None))
    b, c, h, w = target.shape
    _check(images, "images", (b, None, c, h, w))
    k = images.shape[1]
    with torch.autocast(device_type=images.device.type, enabled=False):
        dtype = torch.promote_types(torch.promote_types(images.dtype, target.dtype), torch.float32)
        x, y = images.to(dtype), target.to(dtype)
        mu_y, yy = _gaussian_blur(y).unsqueeze(1), _gaussian_blur(y * y).unsqueeze(1)
        y = y.unsqueeze(1)
        mu_x, xx, xy = _gaussian_blur(x), _gaussian_blur(x * x), _gaussian_blur(x * y)
        mu_xy, mu_xx, mu_yy = mu_x * mu_y, mu_x * mu_x, mu_y * mu_y
        num = (2 * mu_xy + SSIM_C1) * (2 * (xy - mu_xy) + SSIM_C2)
        den = (mu_xx + mu_yy + SSIM_C1) * ((xx - mu_xx) + (yy - mu_yy) + SSIM_C2)
        dssim = (num / den).neg_().add_(1.0).mul_(0.5).clamp_(0.0, 1.0)
        return dssim.mul_(alpha).add_((x - y).abs(), alpha=1.0 - alpha).mean(dim=2)


def min_reprojection_losses(
    target: torch.Tensor, warped: torch.Tensor, identity: torch.Tensor | None, alpha: float = SSIM_WEIGHT,
    error_fn: Callable = photometric_errors,
) -> torch.Tensor:
    """`reprojection_loss` (without a validity mask) of N sets of warped sources at once -> (N,) losses.

    Args:
        target: (B, 3, H, W) the target frame.
        warped: (B, N, S, 3, H, W) the S sources warped with each of N depths (`geometry.warp_by_depths`).
        identity: (B, S, H, W) `identity_error(target, sources)` for auto-masking, or None (no auto-masking).
        error_fn: `photometric_errors` or a compiled version of it.

    Returns:
        (N,): per set, the mean over pixels of the per-pixel minimum over its sources (and the
        unwarped sources' identity error).
    """
    _check(target, "target", (None, 3, None, None))
    b, _, h, w = target.shape
    _check(warped, "warped", (b, None, None, 3, h, w))
    n, s = warped.shape[1:3]
    error = error_fn(warped.view(b, n * s, 3, h, w), target, alpha).view(b, n, s, h, w)
    if identity is not None:
        _check(identity, "identity", (b, s, h, w))
        error = torch.cat([identity.to(error.dtype).unsqueeze(1).expand(-1, n, -1, -1, -1), error], dim=2)
    return error.min(dim=2).values.mean(dim=(0, 2, 3))  # min, not amin: one winner per pixel, as in reprojection_loss


def _stacked_error(target: torch.Tensor, images: torch.Tensor, alpha: float, error_fn: ErrorFn) -> torch.Tensor:
    """error_fn of each of S images (B, S, 3, H, W) against target (B, 3, H, W) -> (B, S, H, W), in one call."""
    b, s = images.shape[:2]
    flat = images.reshape(b * s, *images.shape[2:])
    repeated = target.unsqueeze(1).expand_as(images).reshape(b * s, *target.shape[1:])
    return error_fn(flat, repeated, alpha).view(b, s, *images.shape[-2:])


def identity_error(
    target: torch.Tensor,
    sources: torch.Tensor,
    alpha: float = SSIM_WEIGHT,
    generator: torch.Generator | None = None,
    error_fn: ErrorFn = photometric_error,
) -> torch.Tensor:
    """Auto-masking's competitor: the error of the unwarped sources, plus the 1e-5 tie-breaker.

    It does not depend on depth or pose, so compute it once per batch and pass it to
    `reprojection_loss` for every scale (Monodepth2 recomputes it per scale).

    Args:
        target: (B, 3, H, W); sources: (B, S, 3, H, W), images in [0, 1].
        generator: torch generator of the tie-breaker noise (None: torch's default generator,
            so torch.manual_seed makes it reproducible).
        error_fn: the per-pixel error (see `reprojection_loss`); `photometric_error` is computed
            as `photometric_errors`, its batched form that filters the target's moments once.

    Returns:
        (B, S, H, W) error, without gradient.
    """
    _check(target, "target", (None, 3, None, None))
    _check(sources, "sources", (target.shape[0], None, 3, *target.shape[-2:]))
    with torch.no_grad():
        if error_fn is photometric_error:
            error = photometric_errors(sources, target, alpha)
        else:
            error = _stacked_error(target, sources, alpha, error_fn)
        noise = torch.randn(error.shape, generator=generator, dtype=error.dtype, device=error.device)
        return error.add_(noise, alpha=IDENTITY_TIE_BREAK)


def reprojection_loss(
    target: torch.Tensor,
    warped: torch.Tensor,
    sources: torch.Tensor | None = None,
    alpha: float = SSIM_WEIGHT,
    automask: bool = True,
    valid: torch.Tensor | None = None,
    identity: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
    error_fn: ErrorFn = photometric_error,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Monodepth2's photometric loss at one scale: per-pixel minimum over sources, auto-masked.

    Args:
        target: (B, 3, H, W) the target frame I_t.
        warped: (B, S, 3, H, W) the S source frames warped into the target view.
        sources: (B, S, 3, H, W) the unwarped source frames (needed for automask unless
            `identity` is given).
        alpha: SSIM weight.
        automask: let the unwarped sources' errors compete in the minimum; pixels they win
            (static scenes, objects moving with the camera) then carry no gradient.
        valid: optional (B, S, 1, H, W) or (B, S, H, W) mask (bool or {0,1}) of where each warp is
            valid; an invalid warped pixel cannot win the minimum, and pixels with no valid
            candidate at all are left out of the mean.
        identity: optional precomputed `identity_error(target, sources)` (B, S, H, W).
        generator: generator of the tie-breaker when `identity` is computed here.
        error_fn: the per-pixel error, `photometric_error` by default. Passing
            `torch.compile(photometric_error)` fuses its elementwise chain: about 4x faster
            forward + backward on this CPU (640x192), after a one-off compilation.

    Returns:
        loss: scalar, the mean of the per-pixel minimum over the pixels used.
        info: "min_error" (B, 1, H, W) the per-pixel minimum (0 where unused),
              "automask" (B, 1, H, W) bool, True where a warped source won (the pixel trains
              depth and pose), "used" (B, 1, H, W) bool, pixels in the mean.
    """
    _check(target, "target", (None, 3, None, None))
    b, _, h, w = target.shape
    _check(warped, "warped", (b, None, 3, h, w))
    s = warped.shape[1]
    error = _stacked_error(target, warped, alpha, error_fn)
    if valid is not None:
        if valid.dim() == 5:
            _check(valid, "valid", (b, s, 1, h, w))
            valid = valid[:, :, 0]
        _check(valid, "valid", (b, s, h, w))
        error = torch.where(valid.bool(), error, torch.full_like(error, float("inf")))
    if automask:
        if identity is None:
            if sources is None:
                raise ValueError("automask needs sources (B, S, 3, H, W) or a precomputed identity error")
            _check(sources, "sources", (b, s, 3, h, w))
            identity = identity_error(target, sources, alpha, generator, error_fn)
        _check(identity, "identity", (b, s, h, w))
        candidates = torch.cat([identity.to(error.dtype), error], dim=1)
    else:
        candidates = error
    min_error, index = candidates.min(dim=1, keepdim=True)
    # +inf marks pixels with no valid candidate; NaN is not filtered: a non-finite input must surface
    used = ~torch.isposinf(min_error)
    min_error = torch.where(used, min_error, torch.zeros_like(min_error))
    loss = min_error.sum() / used.sum().clamp(min=1)
    mask = index >= s if automask else used
    return loss, {"min_error": min_error, "automask": mask & used, "used": used}
