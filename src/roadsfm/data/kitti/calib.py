"""Parsers for KITTI's calibration files: raw `calib_cam_to_cam.txt` / `calib_velo_to_cam.txt`,
odometry `calib.txt`, and the object / road-benchmark per-frame files (with `Tr_cam_to_road`)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io import DatasetError, require_file


class CalibError(DatasetError):
    """A calibration file lacks a key or holds a malformed value."""


def read_calib_file(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """All numeric `key: v1 v2 ...` lines of a KITTI calib file as float64 vectors.

    Non-numeric values (e.g. `calib_time: 09-Jan-2012 13:57:47`) are skipped. Odometry files that have
    no keys (`calib_P0P1_original.txt`, two bare rows) are rejected, since their rows cannot be told apart.
    """
    path = require_file(path, "calibration file")
    out: dict[str, np.ndarray] = {}
    with open(path) as fh:
        for lineno, line in enumerate(fh, 1):
            line = line.strip()
            if not line:
                continue
            if ":" not in line:
                raise CalibError(f"calibration file {path}, line {lineno}: expected 'KEY: values', got {line[:60]!r}")
            key, _, value = line.partition(":")
            try:
                out[key.strip()] = np.array([float(x) for x in value.split()], dtype=np.float64)
            except ValueError:
                continue  # calib_time and other text fields
    return out


def _matrix(data: dict[str, np.ndarray], key: str, shape: tuple[int, int], path: Path) -> np.ndarray:
    if key not in data:
        raise CalibError(f"calibration file {path} has no {key} (keys present: {', '.join(sorted(data)) or 'none'})")
    v = data[key]
    if v.size != shape[0] * shape[1]:
        raise CalibError(f"calibration file {path}: {key} has {v.size} numbers, expected {shape[0] * shape[1]}")
    return v.reshape(shape)


def _homogeneous(M34: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :4] = M34
    return T


def intrinsics_from_projection(P: np.ndarray) -> np.ndarray:
    """K (3, 3) of a rectified projection matrix P (3, 4) = K [I | t]."""
    return np.array(P[:3, :3], dtype=np.float64)


def camera_offset_from_projection(P: np.ndarray) -> np.ndarray:
    """t (3,) with P = K [I | t]: where the rectified reference camera's origin lies in this camera's frame."""
    return np.linalg.solve(P[:3, :3], P[:3, 3])


@dataclass(frozen=True)
class RawCalib:
    """Calibration of one camera of a KITTI raw recording day (rectified frame of camera 00 as reference).

    P_rect: (3, 4) rectified projection of the camera; R_rect_00: (4, 4) rectifying rotation of camera 00;
    velo_to_cam: (4, 4) velodyne -> unrectified camera 00; image_size: (H, W) from S_rect.
    """

    P_rect: np.ndarray
    R_rect_00: np.ndarray
    velo_to_cam: np.ndarray
    image_size: tuple[int, int]
    camera: int

    @property
    def K(self) -> np.ndarray:
        return intrinsics_from_projection(self.P_rect)

    def velo_to_image(self) -> np.ndarray:
        """(3, 4) matrix P_rect @ R_rect_00 @ velo_to_cam: velodyne points to homogeneous pixels (Eigen GT)."""
        return self.P_rect @ self.R_rect_00 @ self.velo_to_cam


def read_cam_to_cam(path: str | os.PathLike, camera: int = 2) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """(P_rect_0c (3,4), R_rect_00 (4,4), (H, W) from S_rect_0c) of `calib_cam_to_cam.txt`."""
    path = Path(path)
    data = read_calib_file(path)
    P = _matrix(data, f"P_rect_{camera:02d}", (3, 4), path)
    R = np.eye(4)
    R[:3, :3] = _matrix(data, "R_rect_00", (3, 3), path)
    S = _matrix(data, f"S_rect_{camera:02d}", (1, 2), path)[0]
    return P, R, (int(round(S[1])), int(round(S[0])))


def read_velo_to_cam(path: str | os.PathLike) -> np.ndarray:
    """(4, 4) velodyne -> camera 00 transform of `calib_velo_to_cam.txt` (keys R, T)."""
    path = Path(path)
    data = read_calib_file(path)
    T = np.eye(4)
    T[:3, :3] = _matrix(data, "R", (3, 3), path)
    T[:3, 3] = _matrix(data, "T", (3, 1), path)[:, 0]
    return T


def read_raw_calib(date_dir: str | os.PathLike, camera: int = 2) -> RawCalib:
    """Calibration of camera `camera` (2 = left colour, 3 = right colour) from a raw date folder."""
    date_dir = Path(date_dir)
    P, R, size = read_cam_to_cam(date_dir / "calib_cam_to_cam.txt", camera)
    return RawCalib(P_rect=P, R_rect_00=R, velo_to_cam=read_velo_to_cam(date_dir / "calib_velo_to_cam.txt"),
                    image_size=size, camera=camera)


@dataclass(frozen=True)
class OdometryCalib:
    """KITTI odometry `calib.txt`: P[i] (3, 4) for cameras 0-3 (rectified camera 0 frame as reference) and
    Tr (4, 4) velodyne -> camera 0 where the file has it (None otherwise; some copies lack it)."""

    P: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    Tr: np.ndarray | None

    def K(self, camera: int) -> np.ndarray:
        return intrinsics_from_projection(self.P[camera])


def read_odometry_calib(path: str | os.PathLike) -> OdometryCalib:
    """Parse an odometry `calib.txt` (keys P0..P3, optional Tr)."""
    path = Path(path)
    data = read_calib_file(path)
    P = tuple(_matrix(data, f"P{i}", (3, 4), path) for i in range(4))
    Tr = _homogeneous(_matrix(data, "Tr", (3, 4), path)) if "Tr" in data else None
    return OdometryCalib(P=P, Tr=Tr)


@dataclass(frozen=True)
class FrameCalib:
    """Per-frame calibration of the object and road benchmarks: P[i] (3, 4), R0_rect (4, 4),
    Tr_velo_to_cam (4, 4), and for the road benchmark Tr_cam_to_road (4, 4) (else None)."""

    P: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    R0_rect: np.ndarray
    Tr_velo_to_cam: np.ndarray
    Tr_cam_to_road: np.ndarray | None

    def K(self, camera: int = 2) -> np.ndarray:
        return intrinsics_from_projection(self.P[camera])

    def velo_to_image(self, camera: int = 2) -> np.ndarray:
        """(3, 4) P_camera @ R0_rect @ Tr_velo_to_cam."""
        return self.P[camera] @ self.R0_rect @ self.Tr_velo_to_cam

    def road_plane(self) -> tuple[np.ndarray, float]:
        """Road plane (N (3,), h) in the rectified camera-0 frame, N^T P + h = 0 with N pointing up, h > 0.

        The road frame's y axis points down like the camera's and the road is y_road = 0, so
        y_road = r_y . P + t_y = 0 on the road: N = -r_y / |r_y|, h = -t_y / |r_y|.
        """
        if self.Tr_cam_to_road is None:
            raise CalibError("this calibration has no Tr_cam_to_road (only road-benchmark files do)")
        r, t = self.Tr_cam_to_road[1, :3], self.Tr_cam_to_road[1, 3]
        n = np.linalg.norm(r)
        return -r / n, float(-t / n)


def read_frame_calib(path: str | os.PathLike) -> FrameCalib:
    """Parse an object / road benchmark calib file (P0..P3, R0_rect, Tr_velo_to_cam, optional Tr_cam_to_road)."""
    path = Path(path)
    data = read_calib_file(path)
    P = tuple(_matrix(data, f"P{i}", (3, 4), path) for i in range(4))
    R0 = np.eye(4)
    R0[:3, :3] = _matrix(data, "R0_rect", (3, 3), path)
    velo = _homogeneous(_matrix(data, "Tr_velo_to_cam", (3, 4), path))
    road = _homogeneous(_matrix(data, "Tr_cam_to_road", (3, 4), path)) if "Tr_cam_to_road" in data else None
    return FrameCalib(P=P, R0_rect=R0, Tr_velo_to_cam=velo, Tr_cam_to_road=road)
