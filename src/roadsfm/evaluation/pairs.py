"""Homography validation pairs (METHOD.md): consecutive frames whose road keypoints, matched and fitted with
RANSAC at 0.5 px, leave more than 50 inliers spread evenly over the road. Built once, written to disk
(npz, atomic) and read back, so that every method is scored on the same correspondences.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Hashable, Iterable

import numpy as np

from roadsfm.atomic import atomic_path

from .baselines import fit_homography_ransac, match_features

# The paper (Sec. 4): RANSAC inlier threshold 0.5 px, pairs with more than 50 inlier correspondences.
PAIR_RANSAC_THRESHOLD_PX = 0.5
PAIR_MIN_INLIERS = 50
# "Spread evenly" (the paper gives no number; our definition): a SPREAD_GRID (rows, cols) grid over the
# bounding box of frame t's road mask; a cell is road when at least ROAD_CELL_FRACTION of it is road; the
# inliers must fall in at least MIN_OCCUPIED_FRACTION of the road cells.
SPREAD_GRID = (4, 4)
ROAD_CELL_FRACTION = 0.1
MIN_OCCUPIED_FRACTION = 0.5
# SIFT builds the pairs: sub-pixel keypoints, which a 0.5 px threshold needs.
PAIR_DETECTOR = "sift"
PAIRS_FORMAT_VERSION = 1


@dataclass
class HomographyPair:
    """One validation pair: frames (target t, source s), inlier correspondences pts_t, pts_s (N, 2) in
    (u, v) pixels, and the RANSAC fit s_H_t (3, 3) that selected them (p_s ~ H p_t)."""

    target: Hashable
    source: Hashable
    pts_t: np.ndarray
    pts_s: np.ndarray
    H_ransac: np.ndarray


def spread_cells(points: np.ndarray, road_mask: np.ndarray, grid=SPREAD_GRID,
                 road_fraction: float = ROAD_CELL_FRACTION) -> tuple[int, int]:
    """(road cells occupied by `points` (N, 2), road cells) of a grid over the road mask's bounding box."""
    road_mask = np.asarray(road_mask, dtype=bool)
    v, u = np.nonzero(road_mask)
    if len(u) == 0:
        return 0, 0
    top, bottom, left, right = v.min(), v.max() + 1, u.min(), u.max() + 1
    rows = np.linspace(top, bottom, grid[0] + 1)
    cols = np.linspace(left, right, grid[1] + 1)
    road = np.zeros(grid, dtype=bool)
    for i in range(grid[0]):
        for j in range(grid[1]):
            cell = road_mask[int(rows[i]):int(rows[i + 1]), int(cols[j]):int(cols[j + 1])]
            road[i, j] = cell.size > 0 and cell.mean() >= road_fraction
    occupied = np.zeros(grid, dtype=bool)
    if len(points):
        pu, pv = points[:, 0], points[:, 1]
        inside = (pv >= top) & (pv < bottom) & (pu >= left) & (pu < right)
        ri = np.clip(np.searchsorted(rows, pv[inside], side="right") - 1, 0, grid[0] - 1)
        ci = np.clip(np.searchsorted(cols, pu[inside], side="right") - 1, 0, grid[1] - 1)
        occupied[ri, ci] = True
    return int((occupied & road).sum()), int(road.sum())


def is_evenly_spread(points: np.ndarray, road_mask: np.ndarray, grid=SPREAD_GRID,
                     min_fraction: float = MIN_OCCUPIED_FRACTION) -> bool:
    """Whether `points` (N, 2) occupy at least min_fraction of the road cells (see SPREAD_GRID)."""
    occupied, road = spread_cells(points, road_mask, grid)
    return road > 0 and occupied >= min_fraction * road


def make_pair(target, source, image_t, image_s, road_mask_t, road_mask_s=None, detector: str = PAIR_DETECTOR,
              threshold_px: float = PAIR_RANSAC_THRESHOLD_PX, min_inliers: int = PAIR_MIN_INLIERS) -> HomographyPair | None:
    """The validation pair of frames t and s, or None when it fails the selection rules."""
    pts_t, pts_s = match_features(image_t, image_s, road_mask_t, road_mask_s, detector)
    fit = fit_homography_ransac(pts_t, pts_s, threshold_px)
    if not fit.ok or fit.inliers.sum() <= min_inliers:
        return None
    in_t, in_s = pts_t[fit.inliers], pts_s[fit.inliers]
    if not is_evenly_spread(in_t, road_mask_t):
        return None
    return HomographyPair(target, source, in_t, in_s, fit.H)


def build_homography_pairs(frames: Iterable[tuple[Hashable, np.ndarray, np.ndarray]], detector: str = PAIR_DETECTOR,
                           threshold_px: float = PAIR_RANSAC_THRESHOLD_PX, min_inliers: int = PAIR_MIN_INLIERS,
                           progress=None) -> list[HomographyPair]:
    """Validation pairs from consecutive frames.

    frames: iterable of (frame_id, image (H, W) or (H, W, 3) uint8, road_mask (H, W) bool), in temporal
    order. Each frame k >= 1 is a target t with the previous frame as its source s (s = t - 1, matching the
    Pose-CNN's T_{t->t-1}); keypoints are taken inside both frames' road masks.
    progress: optional callable(frame_id) called per frame.
    """
    pairs: list[HomographyPair] = []
    prev = None
    for frame_id, image, mask in frames:
        if prev is not None:
            pair = make_pair(frame_id, prev[0], image, prev[1], mask, prev[2], detector, threshold_px, min_inliers)
            if pair is not None:
                pairs.append(pair)
        prev = (frame_id, image, mask)
        if progress is not None:
            progress(frame_id)
    return pairs


def save_pairs(path: str | os.PathLike, pairs: list[HomographyPair]) -> Path:
    """Write pairs to an .npz (temporary file + os.replace): frame ids as strings, correspondences
    concatenated with per-pair offsets."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    counts = np.array([len(p.pts_t) for p in pairs], dtype=np.int64)
    arrays = {
        "version": np.array(PAIRS_FORMAT_VERSION),
        "target": np.array([str(p.target) for p in pairs], dtype=str),
        "source": np.array([str(p.source) for p in pairs], dtype=str),
        "offsets": np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        "pts_t": np.concatenate([p.pts_t for p in pairs]) if pairs else np.zeros((0, 2)),
        "pts_s": np.concatenate([p.pts_s for p in pairs]) if pairs else np.zeros((0, 2)),
        "H_ransac": np.stack([p.H_ransac for p in pairs]) if pairs else np.zeros((0, 3, 3)),
    }
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)  # a file object: np.savez would append .npz to a temporary name
    return path


def load_pairs(path: str | os.PathLike) -> list[HomographyPair]:
    """Read pairs written by `save_pairs` (frame ids come back as strings)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"homography pairs file not found: {path} (build it with build_homography_pairs + save_pairs)")
    with np.load(path, allow_pickle=False) as data:
        missing = {"version", "target", "source", "offsets", "pts_t", "pts_s", "H_ransac"} - set(data.files)
        if missing:
            raise ValueError(f"homography pairs file {path} lacks {sorted(missing)}")
        if int(data["version"]) != PAIRS_FORMAT_VERSION:
            raise ValueError(f"homography pairs file {path} has format version {int(data['version'])}, expected {PAIRS_FORMAT_VERSION}")
        off = data["offsets"]
        return [
            HomographyPair(str(t), str(s), data["pts_t"][off[k]:off[k + 1]].copy(), data["pts_s"][off[k]:off[k + 1]].copy(),
                           data["H_ransac"][k].copy())
            for k, (t, s) in enumerate(zip(data["target"], data["source"]))
        ]


def score_on_pairs(pairs: list[HomographyPair], homographies: list[np.ndarray | None]) -> tuple[dict, np.ndarray]:
    """A method's metrics.json entry on the validation pairs and its per-pair mean errors (P,).

    homographies: one s_H_t (3, 3) per pair, in the pairs' order; None where the method produced no
    homography (a RANSAC failure): that pair is scored with the identity (no motion) and counted in
    `failures`, so every method is averaged over the same pairs. Returns ({mean_px, median_px, pairs,
    failures}, per-pair mean errors).
    """
    from .homography import reprojection_errors, summarise_pair_errors

    if len(homographies) != len(pairs):
        raise ValueError(f"homographies must hold one H per pair ({len(pairs)}), got {len(homographies)}")
    per_pair, everything, failures = [], [], 0
    for pair, H in zip(pairs, homographies):
        if H is None:
            failures += 1
            H = np.eye(3)
        e = reprojection_errors(H, pair.pts_t, pair.pts_s)
        per_pair.append(float(e.mean()))
        everything.append(e)
    entry = summarise_pair_errors(per_pair, np.concatenate(everything) if everything else None)
    entry["failures"] = failures
    return entry, np.asarray(per_pair)


def pairs_file(directory: str | os.PathLike, sequence: str) -> Path:
    """Where the validation pairs of one sequence live inside a pairs folder."""
    return Path(directory) / f"homography_pairs_{sequence}.npz"


def main(argv: list[str] | None = None) -> int:
    """`python -m roadsfm.evaluation.pairs --root ODOMETRY_ROOT --sequences 09 10 --out DIR`.

    Builds the homography validation pairs of each sequence (road keypoints matched, RANSAC at
    0.5 px, more than 50 inliers spread over the road) from a KITTI odometry-layout tree with road
    masks, and writes DIR/homography_pairs_<seq>.npz, so that every method is scored on the same pairs
    (evaluate.py homography_pairs=DIR).
    """
    import argparse

    from tqdm.auto import tqdm

    from roadsfm.data.io import read_image, read_mask
    from roadsfm.data.kitti.odometry import KittiOdometryLayout
    from roadsfm.data.masks import MaskRule

    parser = argparse.ArgumentParser(prog="python -m roadsfm.evaluation.pairs", description=main.__doc__)
    parser.add_argument("--root", required=True, help="odometry root holding sequences/NN/ (synthetic: WORLD/odometry)")
    parser.add_argument("--sequences", nargs="+", default=["09", "10"])
    parser.add_argument("--out", required=True, help="folder for homography_pairs_<seq>.npz")
    parser.add_argument("--camera", default="color", choices=["color", "gray"])
    parser.add_argument("--mask-folder", default="road_{cam}", help="mask folder beside the image folder")
    parser.add_argument("--max-frames", type=int, default=None)
    args = parser.parse_args(argv)
    layout = KittiOdometryLayout(args.root, camera=args.camera)
    rule = MaskRule(folder=args.mask_folder)
    for seq in args.sequences:
        folder = layout.image_path(seq, 0, "l").parent
        if not folder.is_dir():
            parser.error(f"--sequences: {seq}: image folder {folder} does not exist")
        n = len([p for p in folder.iterdir() if p.suffix in (".png", ".jpg")])
        n = min(n, args.max_frames) if args.max_frames else n
        bar = tqdm(total=n, desc=f"pairs {seq}")
        missing = 0

        def frames():
            nonlocal missing
            for f in range(n):
                image_path = layout.image_path(seq, f, "l")
                mask_path = rule.mask_path(image_path, layout.root)
                bar.update(1)
                if not mask_path.is_file():
                    missing += 1
                    continue
                yield str(f), read_image(image_path), read_mask(mask_path) > 0

        pairs = build_homography_pairs(frames())
        bar.close()
        path = save_pairs(pairs_file(args.out, seq), pairs)
        print(f"sequence {seq}: {len(pairs)} pairs from {n} frames ({missing} without a road mask) -> {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
