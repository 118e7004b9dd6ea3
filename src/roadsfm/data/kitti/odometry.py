"""KITTI odometry sequences (and the synthetic world, which uses this layout): images, calib.txt, poses,
times, and the synthetic world's extra GT beside the images (depth_2, road_2, planes_2.txt)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ...geometry.pose import kitti_rows_to_matrices
from ..io import DatasetError, read_depth_png, require_file
from ._listing import DirIndex
from .calib import OdometryCalib, camera_offset_from_projection, read_odometry_calib

# side letter -> camera number, for colour (image_2/3) and grayscale (image_0/1) sequences
ODOMETRY_CAMERAS = {"color": {"l": 2, "r": 3}, "gray": {"l": 0, "r": 1}}


def _read_table(path: str | os.PathLike, what: str, columns: int, layout: str = "") -> np.ndarray:
    """A whitespace table of `columns` numbers a line, float64 (N, columns); errors name the file."""
    path = require_file(path, what)
    try:
        rows = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise DatasetError(f"{what} {path} is malformed: {exc}") from exc
    if rows.shape[1] != columns:
        raise DatasetError(f"{what} {path}: expected {columns} numbers a line{layout}, got {rows.shape[1]}")
    return rows


def read_poses(path: str | os.PathLike) -> np.ndarray:
    """KITTI pose file -> (N, 4, 4) float64 camera-to-world of frame 0 (`0_T_i`), 12 numbers a line."""
    return kitti_rows_to_matrices(_read_table(path, "pose file", 12))


def read_times(path: str | os.PathLike) -> np.ndarray:
    """times.txt -> (N,) float64 seconds."""
    path = require_file(path, "times file")
    return np.loadtxt(path, dtype=np.float64, ndmin=1)


def read_planes(path: str | os.PathLike) -> np.ndarray:
    """planes_2.txt -> (N, 4) float64: nx ny nz h a line (N^T P + h = 0, N up, h > 0)."""
    return _read_table(path, "plane file", 4, " (nx ny nz h)")


def translation(t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = t
    return T


class KittiOdometryLayout:
    """File rules of a KITTI odometry tree `root/sequences/NN/image_C/NNNNNN.png`, `root/poses/NN.txt`.

    camera: `color` (image_2 / image_3) or `gray` (image_0 / image_1, replicated to RGB on reading).
    """

    kind = "odometry"

    def __init__(self, root: str | os.PathLike, camera: str = "color") -> None:
        if camera not in ODOMETRY_CAMERAS:
            raise ValueError(f"camera must be one of {tuple(ODOMETRY_CAMERAS)}, got {camera!r}")
        self.root = Path(root)
        if not (self.root / "sequences").is_dir():
            raise DatasetError(f"KITTI odometry root {self.root} has no sequences/ folder")
        self.cameras = ODOMETRY_CAMERAS[camera]
        self.index = DirIndex()
        # plain dict memo (not lru_cache on methods), so that the layout pickles for spawned processes
        self._memo: dict[tuple, object] = {}

    def _cached(self, key: tuple, load):
        if key not in self._memo:
            self._memo[key] = load(*key[1:])
        return self._memo[key]

    def camera(self, side: str) -> int:
        return self.cameras[side]

    def sequence_dir(self, folder: str) -> Path:
        try:
            return self.root / "sequences" / f"{int(folder):02d}"
        except ValueError:
            raise DatasetError(f"odometry split names sequence {folder!r}, which is not a number") from None

    def image_path(self, folder: str, frame: int, side: str) -> Path:
        return self.sequence_dir(folder) / f"image_{self.camera(side)}" / f"{frame:06d}.png"

    def calib_files(self, folder: str) -> list[Path]:
        return [self.sequence_dir(folder) / "calib.txt"]

    def _load_calib(self, folder: str) -> OdometryCalib:
        return read_odometry_calib(self.sequence_dir(folder) / "calib.txt")

    def calib(self, folder: str) -> OdometryCalib:
        return self._cached(("calib", f"{int(folder):02d}"), self._load_calib)

    def intrinsics(self, folder: str, side: str) -> np.ndarray:
        return self.calib(folder).K(self.camera(side))

    def native_size(self, folder: str, side: str) -> None:
        """calib.txt does not record the image size: each image's own size is used."""
        return None

    def depth_path(self, folder: str, frame: int, side: str) -> Path:
        return self.sequence_dir(folder) / f"depth_{self.camera(side)}" / f"{frame:06d}.png"

    def load_depth_native(self, folder: str, frame: int, side: str) -> np.ndarray:
        return read_depth_png(self.depth_path(folder, frame, side))

    def pose_path(self, folder: str) -> Path:
        return self.root / "poses" / f"{int(folder):02d}.txt"

    def _load_poses(self, folder: str, camera: int) -> np.ndarray | None:
        path = self.pose_path(folder)
        if not path.is_file():
            return None
        poses = read_poses(path)
        # KITTI's poses are those of camera 0; camera c's frame is camera 0's shifted by t_c (P_c = K [I | t_c]),
        # so 0_T_i of camera c = c_T_0 @ 0_T_i(cam 0) @ inv(c_T_0), which leaves T_{t->s} of camera c exact.
        t_c = camera_offset_from_projection(self.calib(folder).P[camera])
        if np.allclose(t_c, 0):
            return poses
        return translation(t_c) @ poses @ translation(-t_c)

    def poses(self, folder: str, side: str) -> np.ndarray | None:
        """(N, 4, 4) camera-to-world-of-frame-0 of the side's camera, or None where the sequence has no pose file."""
        return self._cached(("poses", f"{int(folder):02d}", self.camera(side)), self._load_poses)

    def plane_path(self, folder: str, side: str) -> Path:
        return self.sequence_dir(folder) / f"planes_{self.camera(side)}.txt"

    def _load_planes(self, folder: str, camera: int) -> np.ndarray | None:
        path = self.sequence_dir(folder) / f"planes_{camera}.txt"
        return read_planes(path) if path.is_file() else None

    def planes(self, folder: str, side: str) -> np.ndarray | None:
        """(N, 4) GT planes (nx, ny, nz, h) of the side's camera, or None where the sequence has none."""
        return self._cached(("planes", f"{int(folder):02d}", self.camera(side)), self._load_planes)
