"""Classical baselines (OpenCV): ORB / SIFT + RANSAC road homography with features restricted to the road
mask, and ORB-VO, a monocular frame-to-frame visual odometry (essential matrix + recoverPose, chained,
no map, no loop closure). SURF is patented and absent from free OpenCV builds: SIFT stands in for it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable

import cv2
import numpy as np

HOMOGRAPHY_METHODS = ("orb", "sift")
# ORB keypoints per image: OpenCV's default is 500, too few on the road region of a 640x192 frame.
ORB_FEATURES = 3000
# Lowe's ratio test (Lowe 2004 used 0.8).
RATIO_TEST = 0.8
# cv2.findHomography's default RANSAC reprojection threshold in pixels: the baselines run as OpenCV ships them.
BASELINE_RANSAC_THRESHOLD_PX = 3.0
# The fewest matches a homography (4 points) or an essential matrix (5 points) is fitted from; we ask a margin.
MIN_HOMOGRAPHY_MATCHES = 8
MIN_VO_MATCHES = 20
# ORB-VO: essential-matrix RANSAC threshold (px) and confidence (OpenCV's defaults).
VO_RANSAC_THRESHOLD_PX = 1.0
VO_RANSAC_CONFIDENCE = 0.999
# ORB-VO: a median feature motion below this many pixels is a stationary camera (no reliable epipolar
# geometry); the step is then the identity.
VO_STATIONARY_FLOW_PX = 0.5


def to_gray(image: np.ndarray, name: str = "image") -> np.ndarray:
    """uint8 grayscale (H, W) from an (H, W) or (H, W, 3) RGB uint8 image (float images in [0, 1] are scaled)."""
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 3:
        if image.dtype != np.uint8:
            image = np.clip(image * 255.0 + 0.5, 0, 255).astype(np.uint8)
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    if image.ndim == 2:
        return image if image.dtype == np.uint8 else np.clip(image * 255.0 + 0.5, 0, 255).astype(np.uint8)
    raise ValueError(f"{name} must be (H, W) or (H, W, 3), got {image.shape}")


def _detector(method: str):
    if method == "orb":
        return cv2.ORB_create(nfeatures=ORB_FEATURES), cv2.NORM_HAMMING
    if method == "sift":
        return cv2.SIFT_create(), cv2.NORM_L2
    raise ValueError(f"method must be one of {HOMOGRAPHY_METHODS}, got {method!r}")


def _mask_u8(mask, shape, name):
    if mask is None:
        return None
    mask = np.asarray(mask)
    if mask.shape != shape:
        raise ValueError(f"{name} must have the image's shape {shape}, got {mask.shape}")
    return (mask != 0).astype(np.uint8) * 255


def match_features(image_t: np.ndarray, image_s: np.ndarray, mask_t=None, mask_s=None, method: str = "orb",
                   ratio: float = RATIO_TEST) -> tuple[np.ndarray, np.ndarray]:
    """Matched keypoints (pts_t (N, 2), pts_s (N, 2)) in (u, v) pixels, detected inside the masks (H, W)
    (None = whole image), matched by nearest neighbour with Lowe's ratio test."""
    gray_t, gray_s = to_gray(image_t, "image_t"), to_gray(image_s, "image_s")
    detector, norm = _detector(method)
    kp_t, des_t = detector.detectAndCompute(gray_t, _mask_u8(mask_t, gray_t.shape, "mask_t"))
    kp_s, des_s = detector.detectAndCompute(gray_s, _mask_u8(mask_s, gray_s.shape, "mask_s"))
    empty = np.zeros((0, 2))
    if des_t is None or des_s is None or len(kp_t) < 2 or len(kp_s) < 2:
        return empty, empty.copy()
    knn = cv2.BFMatcher(norm).knnMatch(des_t, des_s, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    if not good:
        return empty, empty.copy()
    pts_t = np.array([kp_t[m.queryIdx].pt for m in good], dtype=np.float64)
    pts_s = np.array([kp_s[m.trainIdx].pt for m in good], dtype=np.float64)
    return pts_t, pts_s


@dataclass
class HomographyEstimate:
    """A RANSAC homography s_H_t (p_s ~ H p_t), or None when it failed, with its matches and inlier flags."""

    H: np.ndarray | None
    pts_t: np.ndarray
    pts_s: np.ndarray
    inliers: np.ndarray

    @property
    def ok(self) -> bool:
        return self.H is not None


def fit_homography_ransac(pts_t: np.ndarray, pts_s: np.ndarray, threshold_px: float) -> HomographyEstimate:
    """cv2.findHomography(RANSAC) on matches; H None with fewer than MIN_HOMOGRAPHY_MATCHES matches or no fit."""
    inliers = np.zeros(len(pts_t), dtype=bool)
    if len(pts_t) < MIN_HOMOGRAPHY_MATCHES:
        return HomographyEstimate(None, pts_t, pts_s, inliers)
    H, flags = cv2.findHomography(pts_t, pts_s, cv2.RANSAC, threshold_px)
    if H is None or not np.all(np.isfinite(H)):
        return HomographyEstimate(None, pts_t, pts_s, inliers)
    return HomographyEstimate(H / H[2, 2], pts_t, pts_s, flags.ravel().astype(bool))


def estimate_road_homography(image_t: np.ndarray, image_s: np.ndarray, road_mask_t: np.ndarray,
                             road_mask_s: np.ndarray | None = None, method: str = "orb",
                             threshold_px: float = BASELINE_RANSAC_THRESHOLD_PX) -> HomographyEstimate:
    """The ORB / SIFT + RANSAC baseline: s_H_t of the road between frame t and frame s.

    image_t, image_s: (H, W) or (H, W, 3) uint8. road_mask_t: (H, W) road of frame t (keypoints of t are
    taken there); road_mask_s: the road of frame s, or None for the whole of frame s.
    """
    pts_t, pts_s = match_features(image_t, image_s, road_mask_t, road_mask_s, method)
    return fit_homography_ransac(pts_t, pts_s, threshold_px)


@dataclass
class OrbVOResult:
    """ORB-VO output: camera-to-world poses (N, 4, 4) (unit translation per moving step: report it with
    scale or 7-DoF alignment), and per-step counts of steps that repeated the last motion or stood still."""

    poses: np.ndarray
    repeated: int = 0
    stationary: int = 0
    matches: list[int] = field(default_factory=list)


class OrbVisualOdometry:
    """Monocular frame-to-frame VO: ORB matches, cv2.findEssentialMat (RANSAC), cv2.recoverPose, chained.

    K: (3, 3) intrinsics of the frames in pixels. A step with fewer than MIN_VO_MATCHES matches (or
    recoverPose inliers) repeats the previous motion and is counted in `repeated`.
    """

    def __init__(self, K: np.ndarray, n_features: int = ORB_FEATURES):
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K must have shape (3, 3), got {K.shape}")
        self.K = K
        self.orb = cv2.ORB_create(nfeatures=n_features)
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)

    def _features(self, image):
        kp, des = self.orb.detectAndCompute(to_gray(image), None)
        return kp, des

    def _step(self, prev, cur) -> tuple[np.ndarray | None, int, bool]:
        """(T_{prev->cur} 4x4 with unit translation or None, matches, stationary)."""
        (kp0, des0), (kp1, des1) = prev, cur
        if des0 is None or des1 is None or len(kp0) < 2 or len(kp1) < 2:
            return None, 0, False
        knn = self.matcher.knnMatch(des0, des1, k=2)
        good = [m[0] for m in knn if len(m) == 2 and m[0].distance < RATIO_TEST * m[1].distance]
        if len(good) < MIN_VO_MATCHES:
            return None, len(good), False
        p0 = np.array([kp0[m.queryIdx].pt for m in good], dtype=np.float64)
        p1 = np.array([kp1[m.trainIdx].pt for m in good], dtype=np.float64)
        if np.median(np.linalg.norm(p1 - p0, axis=1)) < VO_STATIONARY_FLOW_PX:
            return np.eye(4), len(good), True
        try:
            E, mask = cv2.findEssentialMat(p0, p1, self.K, cv2.RANSAC, VO_RANSAC_CONFIDENCE, VO_RANSAC_THRESHOLD_PX)
        except cv2.error:  # degenerate samples (e.g. collinear matches) make the five-point solver assert
            return None, len(good), False
        if E is None or E.shape != (3, 3):
            return None, len(good), False
        n_in, R, t, _ = cv2.recoverPose(E, p0, p1, self.K, mask=mask)
        if n_in < MIN_VO_MATCHES:
            return None, len(good), False
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t.ravel() / max(np.linalg.norm(t), 1e-12)
        return T, len(good), False

    def run(self, frames: Iterable[np.ndarray], progress=None) -> OrbVOResult:
        """Trajectory of `frames` (an iterable of (H, W) / (H, W, 3) uint8 images), 0_T_i with 0_T_0 = I.

        progress: optional callable(i) called after each frame (e.g. a tqdm update).
        """
        poses = [np.eye(4)]
        last_motion = np.eye(4)  # T_{cur->prev} of the last good step
        repeated = stationary = 0
        matches: list[int] = []
        prev = None
        for i, image in enumerate(frames):
            cur = self._features(image)
            if prev is not None:
                T, n, still = self._step(prev, cur)
                matches.append(n)
                if T is None:
                    repeated += 1
                    motion = last_motion
                else:
                    motion = np.linalg.inv(T)  # recoverPose gives T_{prev->cur}; chaining wants T_{cur->prev}
                    stationary += int(still)
                    if not still:
                        last_motion = motion
                poses.append(poses[-1] @ motion)
            prev = cur
            if progress is not None:
                progress(i)
        return OrbVOResult(np.stack(poses), repeated, stationary, matches)
