"""Tables in the paper's layout (markdown) and the evaluation figures (matplotlib Agg, PNGs written atomically).

Tables read the nested metrics of metrics.json (metrics_io): depth.<mode>.<metric>, vo.<seq>.<align>.* for
our model and vo.<seq>.<method>.<align>.* for the other methods (orb_vo, xi0, ...), homography.<method>.*,
ground.*.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import matplotlib

matplotlib.use("Agg")  # files only, no display: safe on servers and in tests
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from roadsfm.atomic import atomic_path  # noqa: E402

from .depth import DEPTH_METRICS  # noqa: E402
from .homography import apply_homography  # noqa: E402
from .odometry import ALIGN_MODES  # noqa: E402

DEPTH_HEADERS = ("Abs Rel", "Sq Rel", "RMSE", "RMSE log", "δ<1.25", "δ<1.25²", "δ<1.25³")
SCALE_MODE_LABELS = {"median": "median scaling (GT)", "height": "predicted camera height (metric)", "none": "no scaling"}
STEPS_KEY = "steps"  # vo.<seq>[.<method>].steps: odometry.frame_pair_errors, not an alignment
ALIGN_LABELS = {"none": "metric (predicted height)", "scale": "scale-aligned", "7dof": "7-DoF aligned"}
METHOD_LABELS = {"ours": "ours", "orb": "ORB + RANSAC", "sift": "SIFT + RANSAC (stands in for SURF)",
                 "orb_vo": "ORB-VO", "xi0": "ours, xi = 0 (Monodepth2-equivalent)",
                 "road_step": "ours, road step lengths (road_step)"}
FIGURE_DPI = 110


def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "–"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return f"{value:.{digits}f}"


def _table(headers, rows) -> list[str]:
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join(" --- " for _ in headers) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


def _depth_table(depth: dict) -> list[str]:
    rows = []
    for mode in ("median", "height", "none"):
        if mode not in depth:
            continue
        d = depth[mode]
        ratio = f"{_fmt(d.get('ratio_median'))} ± {_fmt(d.get('ratio_std'))}" if mode == "median" else "1 (metric)"
        rows.append([f"ours, {SCALE_MODE_LABELS[mode]}", *(_fmt(d.get(m)) for m in DEPTH_METRICS), ratio, _fmt(d.get("images"))])
    processed = ", flip post-processed (post_process=true)" if depth.get("post_process") else ""
    return [f"### Table 1: depth (Eigen split protocol: Garg crop, 1e-3..80 m{processed})", "",
            *_table(["method", *DEPTH_HEADERS, "scale ratio (median ± std)", "images"], rows)]


def _vo_rows(vo: dict) -> tuple[list[str], dict]:
    """Sequences and {(method, align): {seq: entry}}; our entries sit at vo.<seq>.<align>."""
    seqs = sorted(vo)
    table: dict = {}
    for seq in seqs:
        for key, entry in vo[seq].items():
            if key in ALIGN_MODES:
                table.setdefault(("ours", key), {})[seq] = entry
            elif isinstance(entry, dict) and key != STEPS_KEY:
                for align, e in entry.items():
                    if align != STEPS_KEY:
                        table.setdefault((key, align), {})[seq] = e
    return seqs, table


def _steps_table(vo: dict) -> list[str]:
    """Frame-to-frame errors (odometry.frame_pair_errors) of each method that has them."""
    rows = []
    for seq in sorted(vo):
        methods = {"ours": vo[seq]} | {k: v for k, v in vo[seq].items() if isinstance(v, dict) and STEPS_KEY in v}
        for method, node in methods.items():
            e = node.get(STEPS_KEY)
            if e:
                rows.append([seq, METHOD_LABELS.get(method, method), _fmt(e.get("step_scale")), _fmt(e.get("rpe_t_m")),
                             _fmt(e.get("rpe_r_deg")), _fmt(e.get("yaw_gain")), _fmt(e.get("pairs"))])
    if not rows:
        return []
    return ["", "Frame to frame (moving pairs): the step length's scale (median |t| / |t_gt|; 1 is metric), the relative "
            "pose error, and the yaw gain (slope of the predicted on the true yaw over turning pairs; 1 is right). ORB-VO's "
            "steps have unit length, so its step scale is only 1 / the GT's median step.", "",
            *_table(["sequence", "method", "step scale", "RPE t m", "RPE r °", "yaw gain", "pairs"], rows)]


def _vo_table(vo: dict) -> list[str]:
    seqs, table = _vo_rows(vo)
    headers = ["method"] + [f"{s} {c}" for s in seqs for c in ("t_err %", "r_err °/100m", "ATE m")]
    order = {m: i for i, m in enumerate(["ours", "road_step", "xi0", "orb_vo"])}
    rows = []
    for (method, align) in sorted(table, key=lambda k: (order.get(k[0], 99), k[0], ALIGN_MODES.index(k[1]) if k[1] in ALIGN_MODES else 9)):
        label = f"{METHOD_LABELS.get(method, method)}, {ALIGN_LABELS.get(align, align)}"
        cells = []
        for s in seqs:
            e = table[(method, align)].get(s, {})
            cells += [_fmt(e.get("t_err"), 2), _fmt(e.get("r_err"), 2), _fmt(e.get("ate"), 2)]
        rows.append([label, *cells])
    notes = [f"- {s} {m}: {e['note']}" for (m, _a), per in table.items() for s, e in per.items() if e.get("note")]
    return ["### Table 2: visual odometry (KITTI devkit segments 100..800 m)", "", *_table(headers, rows),
            *([""] + sorted(set(notes)) if notes else []), *_steps_table(vo)]


def _homography_table(hom: dict) -> list[str]:
    rows = []
    for method in sorted(hom, key=lambda m: {"ours": 0, "road_step": 1, "orb": 2, "sift": 3}.get(m, 9)):
        e = hom[method]
        rows.append([METHOD_LABELS.get(method, method), _fmt(e.get("mean_px")), _fmt(e.get("median_px")),
                     _fmt(e.get("pairs")), _fmt(e.get("failures")), _fmt(e.get("dense_px")),
                     _fmt(e.get("dense_median_px")), _fmt(e.get("dense_pairs")), _fmt(e.get("dense_failures"))])
    return ["### Road homography error (px)", "",
            *_table(["method", "pairs: mean px", "pairs: median px", "pairs", "pairs: RANSAC failures",
                     "exact H, road grid: mean px", "median px", "frame pairs", "RANSAC failures"], rows),
            "", "Pairs: the validation pairs' RANSAC inlier correspondences (METHOD.md). Exact H: synthetic data "
            "only, distance to the exact road homography over the road pixels; a RANSAC failure counts as no motion.",
            "SURF is not in free OpenCV builds; SIFT + RANSAC stands in for the paper's SURF baseline."]


def _ground_table(g: dict) -> list[str]:
    lines = ["### Ground normal error (degrees)", "",
             *_table(["method", "mean °", "median °", "frames", "mean ° without the constant offset"],
                     [[name, _fmt(r.get("mean_deg"), 2), _fmt(r.get("median_deg"), 2), _fmt(r.get("frames")),
                       _fmt(r.get("offset_removed_mean_deg"), 2)]
                      for name, r in (("ours", g), ("calibrated prior (training starts here)", g.get("prior")),
                                      ("vertical vanishing point (geometry, E_v's label)", g.get("verticals"))) if r])]
    tilts = [(name, g[name]) for name in ("pitch", "roll") if g.get(name)]
    if tilts:
        lines += ["", *_table(["tilt", "bias °", "rmse °", "error sd °", "spread ° (ours / GT)", "correlation"],
                              [[name, _fmt(t.get("bias_deg"), 2), _fmt(t.get("rmse_deg"), 2), _fmt(t.get("error_std_deg"), 2),
                                f"{_fmt(t.get('pred_std_deg'), 2)} / {_fmt(t.get('gt_std_deg'), 2)}", _fmt(t.get("corr"), 2)]
                               for name, t in tilts]),
                  "", "Pitch: atan2(N_z, -N_y), the normal's tilt towards the optical axis; roll: atan2(N_x, -N_y). "
                  "Bias is the mean of ours - GT, error sd the standard deviation of ours - GT (the per-frame error "
                  "without the constant offset; the calibrated prior's is the GT spread); spread the standard "
                  "deviation over frames. Without the constant offset: the mean angle once ours are turned back by "
                  "the pitch and roll biases (what calibrating a fixed offset away would leave)."]
    return lines


def format_tables(metrics: dict) -> str:
    """Markdown tables of the evaluations present in `metrics` (metrics.json layout), in the paper's order."""
    parts = []
    if metrics.get("depth"):
        parts.append(_depth_table(metrics["depth"]))
    if metrics.get("vo"):
        parts.append(_vo_table(metrics["vo"]))
    if metrics.get("homography"):
        parts.append(_homography_table(metrics["homography"]))
    if metrics.get("ground"):
        parts.append(_ground_table(metrics["ground"]))
    if not parts:
        return "(no evaluation results)\n"
    return "\n\n".join("\n".join(p) for p in parts) + "\n"


# ----------------------------------------------------------------------------------------------- figures


def save_figure(fig, path: str | os.PathLike) -> Path:
    """Save a matplotlib figure as PNG through a temporary file + os.replace, close it, return the path."""
    path = Path(path)
    try:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, format="png", dpi=FIGURE_DPI, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path


def _rgb(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    if image.dtype != np.uint8:
        image = np.clip(image * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return image


def plot_trajectories(gt_poses: np.ndarray, trajectories: dict[str, np.ndarray], path, title: str = "") -> Path:
    """Top view (x right, z forward, metres) of the GT and each method's camera-to-world poses (N, 4, 4)
    (Fig. 2 style). Trajectories should already be aligned as reported."""
    fig, ax = plt.subplots(figsize=(6, 6))
    gt = np.asarray(gt_poses)
    ax.plot(gt[:, 0, 3], gt[:, 2, 3], "k-", lw=2, label="ground truth")
    for name, poses in trajectories.items():
        poses = np.asarray(poses)
        ax.plot(poses[:, 0, 3], poses[:, 2, 3], "-", lw=1.3, label=METHOD_LABELS.get(name, name))
    ax.plot(gt[0, 0, 3], gt[0, 2, 3], "ko", ms=6, label="start")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or "trajectories (top view)")
    return save_figure(fig, path)


def plot_homography_points(image_s: np.ndarray, pts_t: np.ndarray, pts_s: np.ndarray, homographies: dict[str, np.ndarray],
                           path, max_points: int = 150) -> Path:
    """Fig. 3 style, one panel per method on frame s: matched points p_s (green), H-mapped points H p_t (red)
    and the line between them (blue): its length is the method's error at that point."""
    names = list(homographies)
    fig, axes = plt.subplots(len(names), 1, figsize=(10, 3.2 * len(names)), squeeze=False)
    step = max(1, len(pts_t) // max_points)
    pt, ps = np.asarray(pts_t)[::step], np.asarray(pts_s)[::step]
    for ax, name in zip(axes[:, 0], names):
        mapped = apply_homography(homographies[name], pt)
        err = np.linalg.norm(apply_homography(homographies[name], np.asarray(pts_t)) - np.asarray(pts_s), axis=1)
        ax.imshow(_rgb(image_s))
        for a, b in zip(ps, mapped):
            ax.plot([a[0], b[0]], [a[1], b[1]], "-", color="#1f77ff", lw=1.0)
        ax.scatter(ps[:, 0], ps[:, 1], s=9, c="lime", label="target points (matched)")
        ax.scatter(mapped[:, 0], mapped[:, 1], s=9, c="red", label="source points mapped by H")
        ax.set_title(f"{METHOD_LABELS.get(name, name)}: mean {err.mean():.2f} px, median {np.median(err):.2f} px", fontsize=10)
        ax.set_xlim(0, image_s.shape[1] - 1)
        ax.set_ylim(image_s.shape[0] - 1, 0)
        ax.axis("off")
    axes[0, 0].legend(loc="upper right", fontsize=7)
    return save_figure(fig, path)


def warp_with_homography(image_s: np.ndarray, s_H_t: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(warped image, valid (H, W) bool): out(p) = image_s(H p) for pixels p of frame t, bilinear (OpenCV,
    whose pixel centres are at integers like the project's)."""
    h, w = size
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP  # the matrix maps output pixels into the source
    warped = cv2.warpPerspective(_rgb(image_s), np.asarray(s_H_t, dtype=np.float64), (w, h), flags=flags)
    valid = cv2.warpPerspective(np.ones(image_s.shape[:2], np.uint8), np.asarray(s_H_t, dtype=np.float64), (w, h),
                                flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP) > 0
    return warped, valid


def plot_homography_error_maps(image_t: np.ndarray, image_s: np.ndarray, road_mask_t: np.ndarray,
                               homographies: dict[str, np.ndarray], path) -> Path:
    """Fig. 4 style: for each method the road of frame t reconstructed from frame s through H (above) and
    the photometric error |I_t - I_s(H p)| on the road, black (small) to red (large), on a shared scale."""
    names = list(homographies)
    h, w = image_t.shape[:2]
    target = _rgb(image_t).astype(np.float32) / 255.0
    road = np.asarray(road_mask_t, dtype=bool)
    recons, errors = [], []
    for name in names:
        warped, valid = warp_with_homography(image_s, homographies[name], (h, w))
        err = np.abs(warped.astype(np.float32) / 255.0 - target).mean(axis=2)
        keep = road & valid
        errors.append(np.where(keep, err, np.nan))
        recons.append(np.where(keep[..., None], warped, (0.35 * _rgb(image_t)).astype(np.uint8)))
    finite = [e[np.isfinite(e)] for e in errors]
    vmax = max([np.percentile(f, 99) for f in finite if f.size] + [1e-3])
    fig, axes = plt.subplots(2 * len(names), 1, figsize=(10, 2.6 * 2 * len(names)), squeeze=False)
    cmap = matplotlib.colors.LinearSegmentedColormap.from_list("black_red", ["black", "red", "yellow"]).with_extremes(bad="0.8")
    for k, name in enumerate(names):
        ax_r, ax_e = axes[2 * k, 0], axes[2 * k + 1, 0]
        ax_r.imshow(recons[k])
        ax_r.set_title(f"{METHOD_LABELS.get(name, name)}: road reconstructed from the source frame", fontsize=9)
        im = ax_e.imshow(errors[k], cmap=cmap, vmin=0, vmax=vmax)
        mean = np.nanmean(errors[k]) if np.isfinite(errors[k]).any() else float("nan")
        ax_e.set_title(f"photometric error on the road (mean {mean:.3f})", fontsize=9)
        for ax in (ax_r, ax_e):
            ax.axis("off")
    # one colour bar for all panels keeps every panel the same width
    fig.colorbar(im, ax=axes.ravel().tolist(), fraction=0.02, pad=0.01, label="mean |RGB difference| (0..1)")
    return save_figure(fig, path)


def _project(K: np.ndarray, P: np.ndarray) -> np.ndarray:
    p = P @ np.asarray(K, dtype=np.float64).T
    return p[:, :2] / p[:, 2:3]


def plot_normal_arrows(image: np.ndarray, K: np.ndarray, gt_plane: tuple[np.ndarray, float], normals: dict[str, np.ndarray],
                       path, arrow_m: float = 1.0, exaggerate: float = 10.0) -> Path:
    """Fig. 5 style: GT (green) and predicted normals drawn as 3D arrows standing on the GT road plane and
    projected into the image. Each predicted normal's deviation from GT is magnified `exaggerate` times
    (stated in the title) so that a one-degree error is visible; anchors lie on the road 8..20 m ahead."""
    n_gt, h_gt = np.asarray(gt_plane[0], dtype=np.float64), float(gt_plane[1])
    n_gt = n_gt / np.linalg.norm(n_gt)
    anchors = []
    for z in (8.0, 12.0, 20.0):
        for x in (-2.5, 0.0, 2.5):
            # the point of the plane N^T P + h = 0 at (x, ., z): solve for y
            y = -(h_gt + n_gt[0] * x + n_gt[2] * z) / n_gt[1]
            anchors.append([x, y, z])
    anchors = np.array(anchors)
    fig, ax = plt.subplots(figsize=(10, 3.6))
    ax.imshow(_rgb(image))
    colours = ["red", "deepskyblue", "orange", "magenta"]
    entries = [("ground truth", n_gt, "lime")]
    for k, (name, n) in enumerate(normals.items()):
        n = np.asarray(n, dtype=np.float64)
        n = n / np.linalg.norm(n)
        shown = n_gt + exaggerate * (n - n_gt)
        entries.append((f"{METHOD_LABELS.get(name, name)} ({np.degrees(np.arccos(np.clip(n @ n_gt, -1, 1))):.2f}°)",
                        shown / np.linalg.norm(shown), colours[k % len(colours)]))
    for label, n, colour in entries:
        base, tip = _project(K, anchors), _project(K, anchors + arrow_m * n)
        for b, t in zip(base, tip):
            ax.annotate("", xy=t, xytext=b, arrowprops=dict(arrowstyle="->", color=colour, lw=1.8))
        ax.plot([], [], color=colour, lw=2, label=label)
    ax.set_xlim(0, image.shape[1] - 1)
    ax.set_ylim(image.shape[0] - 1, 0)
    ax.axis("off")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(f"road normals, predicted deviation from GT magnified {exaggerate:g}x", fontsize=10)
    return save_figure(fig, path)


def plot_reprojection_errors(per_pair_errors: dict[str, np.ndarray], path,
                             title: str = "road homography reprojection error on the validation pairs") -> Path:
    """Fig. 6 style: mean reprojection error per method (bars, median marked) and each method's per-pair
    mean errors sorted (how often a method fails badly), log scale."""
    names = list(per_pair_errors)
    fig, (ax_b, ax_c) = plt.subplots(1, 2, figsize=(11, 3.8))
    means = [float(np.mean(per_pair_errors[n])) for n in names]
    medians = [float(np.median(per_pair_errors[n])) for n in names]
    labels = [METHOD_LABELS.get(n, n).replace(" (stands in for SURF)", "\n(for SURF)") for n in names]
    bars = ax_b.bar(range(len(names)), means, color=[f"C{k}" for k in range(len(names))])
    ax_b.scatter(range(len(names)), medians, color="k", zorder=3, s=18, label="median of pairs")
    for b, m in zip(bars, means):
        ax_b.text(b.get_x() + b.get_width() / 2, m, f"{m:.2f}", ha="center", va="bottom", fontsize=8)
    ax_b.set_xticks(range(len(names)), labels, fontsize=8)
    ax_b.set_ylabel("mean reprojection error (px)")
    ax_b.legend(fontsize=8)
    for k, n in enumerate(names):
        e = np.sort(np.asarray(per_pair_errors[n], dtype=np.float64))
        ax_c.plot(np.arange(1, len(e) + 1) / len(e) * 100, e, color=f"C{k}", label=labels[k].replace("\n", " "))
    ax_c.set_yscale("log")
    ax_c.set_xlabel("pairs (%), sorted by error")
    ax_c.set_ylabel("per-pair mean error (px)")
    ax_c.grid(alpha=0.3, which="both")
    ax_c.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)


def plot_depth_maps(images: list[np.ndarray], depths: list[np.ndarray], path, titles: list[str] | None = None) -> Path:
    """Each image beside its predicted depth as a disparity colour map (magma, normalised per image at the
    95th percentile as Monodepth2 shows it; near = bright)."""
    n = len(images)
    if n != len(depths) or n == 0:
        raise ValueError(f"images and depths must be non-empty lists of equal length, got {len(images)} and {len(depths)}")
    fig, axes = plt.subplots(n, 2, figsize=(12, 2.1 * n), squeeze=False)
    for k, (img, d) in enumerate(zip(images, depths)):
        disp = 1.0 / np.maximum(np.asarray(d, dtype=np.float64), 1e-6)
        axes[k, 0].imshow(_rgb(img))
        im = axes[k, 1].imshow(disp, cmap="magma", vmin=disp.min(), vmax=np.percentile(disp, 95))
        axes[k, 0].set_title(titles[k] if titles else f"frame {k}", fontsize=9)
        axes[k, 1].set_title(f"predicted depth {np.min(d):.1f}..{np.max(d):.1f} m (as disparity)", fontsize=9)
        for ax in axes[k]:
            ax.axis("off")
        fig.colorbar(im, ax=axes[k, 1], fraction=0.015, pad=0.01, label="1/m")
    return save_figure(fig, path)
