"""The up direction in the camera frame from the image's vertical structures: their vanishing point.

Walls, poles, tree trunks and car corners stand along the world's up direction n, so their image lines
meet at the vanishing point v ~ K n. With a homogeneous image line l (unit normal (a, b)), the
constraint is l^T K n = 0: linear in n, solved by weighted least squares with iteratively reweighted
(Tukey) robust weights, over the near-vertical line segments (OpenCV's LSD) outside the road.

On flat ground n is the road plane's normal (METHOD.md: N^T P + h = 0, N up), which is what it is used
for: a self-supervised label of the Ground-CNN's normal (losses.vertical), from the frame alone. On a
road with a grade or crossfall the plane's normal leans off gravity by that angle (a few degrees at
most), which this estimate does not see.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

# Segments leaning more than this from the image's vertical are left out: under a few degrees of camera
# pitch and roll a world vertical leans by less (by about its column offset / f x pitch, <= 3 deg here).
MAX_LEAN_DEG = 10.0
# Shortest segment used, as a fraction of the image height (15 px at 192 rows): short segments are
# mostly texture, and their direction is poorly resolved.
MIN_LENGTH_FRACTION = 15.0 / 192.0
# Fewest segments an estimate is made from, and the most it may lean from (0, -1, 0) to be trusted.
MIN_SEGMENTS = 8
MAX_TILT_DEG = 10.0
# Road pixels are dilated by this many pixels before segments on them are dropped: lane markings and
# road edges are not vertical in the world.
ROAD_MARGIN_PX = 2
IRLS_ITERATIONS = 5
TUKEY_C = 4.0  # in robust standard deviations (1.4826 x MAD)
UP = np.array([0.0, -1.0, 0.0])


@dataclass(frozen=True)
class VerticalEstimate:
    """normal (3,) float64 unit, pointing up (n_y < 0), in the camera frame; segments: how many segments
    the fit used; valid: at least MIN_SEGMENTS of them and within MAX_TILT_DEG of (0, -1, 0)."""

    normal: np.ndarray
    segments: int
    valid: bool


def _segments(gray: np.ndarray) -> np.ndarray:
    """LSD line segments (N, 4) float64 x0, y0, x1, y1 in pixels (pixel centres at integers)."""
    found = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD).detect(gray)[0]
    return np.zeros((0, 4)) if found is None else found.reshape(-1, 4).astype(np.float64)


def _near_vertical_lines(segs: np.ndarray, height: int, exclude: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Homogeneous lines (N, 3), unit (a, b), and lengths (N,) of the segments that may be world verticals."""
    x0, y0, x1, y1 = segs.T
    dx, dy = x1 - x0, y1 - y0
    length = np.hypot(dx, dy)
    lean = np.degrees(np.arctan2(np.abs(dx), np.abs(dy)))
    keep = (lean <= MAX_LEAN_DEG) & (length >= MIN_LENGTH_FRACTION * height)
    if exclude is not None:
        h, w = exclude.shape
        um = np.clip(np.rint(0.5 * (x0 + x1)).astype(int), 0, w - 1)
        vm = np.clip(np.rint(0.5 * (y0 + y1)).astype(int), 0, h - 1)
        keep &= ~exclude[vm, um]
    x0, y0, dx, dy, length = x0[keep], y0[keep], dx[keep], dy[keep], length[keep]
    a, b = dy / length, -dx / length
    return np.stack([a, b, -(a * x0 + b * y0)], 1), length


def _weighted_null_vector(A: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The unit n minimising sum w (A n)^2: the smallest eigenvector of A^T W A."""
    _, vecs = np.linalg.eigh((A * w[:, None]).T @ A)
    return vecs[:, 0]


def vertical_normal(gray: np.ndarray, K: np.ndarray, exclude: np.ndarray | None = None) -> VerticalEstimate:
    """The world's up direction in the camera frame of image `gray` (H, W) uint8 with intrinsics K (3, 3).

    exclude: (H, W) bool, pixels whose segments are not used (the road mask), or None.

    >>> import numpy as np
    >>> img = np.zeros((96, 320), np.uint8); img[:, 100:140] = 200; img[:, 200:230] = 120
    >>> K = np.array([[185.6, 0, 159.5], [0, 184.3, 47.5], [0, 0, 1]])
    >>> est = vertical_normal(img, K)
    >>> est.segments, est.valid
    (4, False)
    """
    if gray.ndim != 2 or gray.dtype != np.uint8:
        raise ValueError(f"gray must be an (H, W) uint8 image, got {gray.shape} {gray.dtype}")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must be (3, 3), got {K.shape}")
    if exclude is not None:
        if exclude.shape != gray.shape:
            raise ValueError(f"exclude must have the image's shape {gray.shape}, got {exclude.shape}")
        if ROAD_MARGIN_PX > 0:
            kernel = np.ones((2 * ROAD_MARGIN_PX + 1,) * 2, np.uint8)
            exclude = cv2.dilate(exclude.astype(np.uint8), kernel) > 0
    lines, length = _near_vertical_lines(_segments(gray), gray.shape[0], exclude)
    if len(lines) < 2:
        return VerticalEstimate(UP.copy(), len(lines), False)
    # l^T K n / f: about the angle (rad) between a segment and the direction to the vanishing point
    A = lines @ K / K[0, 0]
    w = length
    n = _weighted_null_vector(A, w)
    for _ in range(IRLS_ITERATIONS):
        r = A @ n
        scale = 1.4826 * np.median(np.abs(r)) + 1e-9
        w = length * np.clip(1.0 - (r / (TUKEY_C * scale)) ** 2, 0.0, None) ** 2
        if np.count_nonzero(w) < 2:
            break
        n = _weighted_null_vector(A, w)
    n = -n if n[1] > 0 else n
    used = int(np.count_nonzero(w))
    tilt = math.degrees(math.acos(min(1.0, abs(float(n @ UP)))))
    return VerticalEstimate(n, used, used >= MIN_SEGMENTS and tilt <= MAX_TILT_DEG)
