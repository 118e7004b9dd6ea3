"""Road-homography metrics: the reprojection error of an H on a pair's correspondences, and (synthetic
data, exact H known) the mean distance between H_pred p and H_gt p over a dense grid of road pixels.

Every H here is s_H_t (H_{t->s}): p_s ~ H p_t, pixels in the project's convention (docs/DESIGN.md).
"""

from __future__ import annotations

import numpy as np


def _check_h(H, name: str) -> np.ndarray:
    H = np.asarray(H, dtype=np.float64)
    if H.shape != (3, 3):
        raise ValueError(f"{name} must have shape (3, 3), got {H.shape}")
    return H


def _check_points(p, name: str) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2) of (u, v) pixels, got {p.shape}")
    return p


def apply_homography(H: np.ndarray, points: np.ndarray) -> np.ndarray:
    """H (3, 3) applied to pixels (N, 2): (N, 2) dehomogenised; inf where the point maps to infinity."""
    H, points = _check_h(H, "H"), _check_points(points, "points")
    hom = np.concatenate([points, np.ones((len(points), 1))], axis=1) @ H.T
    with np.errstate(divide="ignore", invalid="ignore"):
        out = hom[:, :2] / hom[:, 2:3]
    out[~np.isfinite(out)] = np.inf
    return out


def reprojection_errors(s_H_t: np.ndarray, pts_t: np.ndarray, pts_s: np.ndarray) -> np.ndarray:
    """Per-correspondence error |H p_t - p_s| (N,) in pixels of frame s.

    s_H_t: (3, 3) H_{t->s}; pts_t, pts_s: (N, 2) matched (u, v) pixels in frames t and s.
    """
    pts_t, pts_s = _check_points(pts_t, "pts_t"), _check_points(pts_s, "pts_s")
    if len(pts_t) != len(pts_s):
        raise ValueError(f"pts_t and pts_s must have equal lengths, got {len(pts_t)} and {len(pts_s)}")
    return np.linalg.norm(apply_homography(s_H_t, pts_t) - pts_s, axis=1)


def reprojection_error(s_H_t: np.ndarray, pts_t: np.ndarray, pts_s: np.ndarray) -> dict[str, float]:
    """{mean_px, median_px} of `reprojection_errors` on one pair's correspondences."""
    e = reprojection_errors(s_H_t, pts_t, pts_s)
    return {"mean_px": float(np.mean(e)), "median_px": float(np.median(e))}


def dense_homography_error(H_pred: np.ndarray, H_gt: np.ndarray, road_mask: np.ndarray, stride: int = 1) -> float:
    """Mean |H_pred p - H_gt p| in pixels over the road pixels p of frame t (every `stride`-th row and column).

    road_mask: (H, W) bool of frame t. Exact-H metric of the synthetic world.
    """
    H_pred, H_gt = _check_h(H_pred, "H_pred"), _check_h(H_gt, "H_gt")
    road_mask = np.asarray(road_mask, dtype=bool)
    if road_mask.ndim != 2:
        raise ValueError(f"road_mask must be (H, W), got {road_mask.shape}")
    sub = np.zeros_like(road_mask)
    sub[::stride, ::stride] = True
    v, u = np.nonzero(road_mask & sub)
    if len(u) == 0:
        raise ValueError("road_mask holds no road pixel")
    p = np.stack([u, v], axis=1).astype(np.float64)
    return float(np.mean(np.linalg.norm(apply_homography(H_pred, p) - apply_homography(H_gt, p), axis=1)))


def summarise_pair_errors(per_pair_mean: list[float] | np.ndarray, all_errors: np.ndarray | None = None) -> dict:
    """{mean_px, median_px, pairs} of a method over the validation pairs.

    mean_px is the mean of per-pair mean errors (each pair weighs the same); median_px the median of all
    correspondence errors when `all_errors` is given, else of the per-pair means.
    """
    per_pair_mean = np.asarray(per_pair_mean, dtype=np.float64)
    if per_pair_mean.size == 0:
        return {"mean_px": None, "median_px": None, "pairs": 0}
    med = np.median(all_errors) if all_errors is not None and len(all_errors) else np.median(per_pair_mean)
    return {"mean_px": float(np.mean(per_pair_mean)), "median_px": float(med), "pairs": int(per_pair_mean.size)}
