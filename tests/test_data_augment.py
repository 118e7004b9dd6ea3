"""Monodepth2's colour jitter: parameter ranges and probability, and how the ops act on images."""

import numpy as np
import pytest
import torch

from roadsfm.data.augment import ColorJitterParams, apply_color_jitter, draw_color_jitter

IDENTITY = dict(brightness=1.0, contrast=1.0, saturation=1.0, hue=0.0, order=(0, 1, 2, 3))


def test_jitter_draws_follow_monodepth2_ranges_and_probability():
    rng = np.random.default_rng(0)
    draws = [draw_color_jitter(rng) for _ in range(4000)]
    used = [d for d in draws if d is not None]
    assert abs(len(used) / 4000 - 0.5) < 0.03  # binomial sd 0.008
    for key, lo, hi in (("brightness", 0.8, 1.2), ("contrast", 0.8, 1.2), ("saturation", 0.8, 1.2), ("hue", -0.1, 0.1)):
        v = np.array([getattr(d, key) for d in used])
        assert lo <= v.min() and v.max() <= hi
        assert v.mean() == pytest.approx((lo + hi) / 2, abs=0.01)  # uniform: sd of the mean about 0.0025
        assert v.std() == pytest.approx((hi - lo) / np.sqrt(12), rel=0.05)
    orders = {d.order for d in used}
    assert len(orders) == 24  # every order of the four ops occurs


def test_probability_zero_and_one():
    rng = np.random.default_rng(1)
    assert all(draw_color_jitter(rng, p=0.0) is None for _ in range(50))
    assert all(draw_color_jitter(rng, p=1.0) is not None for _ in range(50))


def test_brightness_scales_and_clamps():
    x = torch.full((2, 3, 4, 5), 0.5)
    x[1] = 0.9
    out = apply_color_jitter(x, ColorJitterParams(**{**IDENTITY, "brightness": 1.2}))
    torch.testing.assert_close(out[0], torch.full((3, 4, 5), 0.6))
    torch.testing.assert_close(out[1], torch.ones(3, 4, 5))  # 1.08 clamped


def test_saturation_and_hue_leave_gray_images_gray():
    gray = torch.rand(1, 1, 6, 6).expand(1, 3, 6, 6).clone()
    out = apply_color_jitter(gray, ColorJitterParams(**{**IDENTITY, "saturation": 0.8, "hue": 0.1}))
    torch.testing.assert_close(out, gray, atol=1e-4, rtol=0)  # HSV round trip in float32


def test_hue_shift_rotates_red_towards_green():
    red = torch.zeros(1, 3, 2, 2)
    red[:, 0] = 1.0
    out = apply_color_jitter(red, ColorJitterParams(**{**IDENTITY, "hue": 0.1}))
    # hue 0.1 of the circle = 36 degrees: R stays 1, G rises to 0.6 (HSV), B stays 0
    torch.testing.assert_close(out[0, :, 0, 0], torch.tensor([1.0, 0.6, 0.0]), atol=1e-4, rtol=0)


def test_the_same_draw_acts_on_every_frame_alike():
    g = torch.Generator().manual_seed(0)
    frames = torch.rand(3, 3, 8, 8, generator=g)
    params = ColorJitterParams(brightness=1.1, contrast=0.85, saturation=1.15, hue=-0.05, order=(3, 1, 0, 2))
    together = apply_color_jitter(frames, params)
    for f in range(3):
        torch.testing.assert_close(together[f], apply_color_jitter(frames[f:f + 1], params)[0])


def test_no_params_returns_an_equal_copy():
    x = torch.rand(2, 3, 4, 4)
    out = apply_color_jitter(x, None)
    assert torch.equal(out, x) and out.data_ptr() != x.data_ptr()


def test_bad_shape_is_a_value_error():
    with pytest.raises(ValueError, match=r"\(F, 3, H, W\)"):
        apply_color_jitter(torch.rand(3, 8, 8), None)
