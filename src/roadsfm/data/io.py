"""Checked readers and writers for the files the datasets touch: PNG/JPEG images, KITTI depth PNGs,
road masks and velodyne scans. Every failure is a `DatasetError` that names the file and says what is wrong."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from roadsfm.atomic import atomic_path

# KITTI's depth PNG convention: uint16, metres x 256, 0 = no measurement.
DEPTH_PNG_SCALE = 256.0
# A velodyne .bin holds float32 (x, y, z, reflectance) records.
VELODYNE_RECORD_BYTES = 16


class DatasetError(ValueError):
    """Bad or inconsistent input data (the message names the file and what is wrong)."""


class MissingFileError(DatasetError, FileNotFoundError):
    """A file that the data needs does not exist."""


def require_file(path: str | os.PathLike, what: str) -> Path:
    """`path` as a Path, or MissingFileError saying which kind of file (`what`) is missing."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"{what} not found: {path}")
    return path


def _open_checked(path: Path, what: str) -> Image.Image:
    require_file(path, what)
    try:
        img = Image.open(path)
        img.load()  # decodes now, so that a truncated file fails here and not in a later conversion
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise DatasetError(f"{what} {path} cannot be decoded (truncated or not an image?): {exc}") from exc
    return img


def image_size(path: str | os.PathLike) -> tuple[int, int]:
    """(H, W) of an image from its header only (no decoding)."""
    path = require_file(path, "image")
    try:
        with Image.open(path) as img:
            w, h = img.size
    except (UnidentifiedImageError, OSError) as exc:
        raise DatasetError(f"image {path} is not a readable image: {exc}") from exc
    return h, w


def read_image(path: str | os.PathLike) -> np.ndarray:
    """RGB image (H, W, 3) uint8. Grayscale files (KITTI odometry image_0/1) are replicated to 3 channels."""
    path = Path(path)
    img = _open_checked(path, "image")
    if img.mode not in ("RGB", "L", "RGBA", "P", "I;16", "I"):
        raise DatasetError(f"image {path} has unsupported mode {img.mode}")
    if img.mode in ("I;16", "I"):
        raise DatasetError(f"image {path} is 16-bit ({img.mode}); expected an 8-bit image")
    return np.asarray(img.convert("RGB"))


def read_depth_png(path: str | os.PathLike) -> np.ndarray:
    """Depth (H, W) float32 in metres from a KITTI depth PNG (uint16, metres x 256); 0 = no depth."""
    path = Path(path)
    img = _open_checked(path, "depth PNG")
    arr = np.asarray(img)
    if arr.ndim != 2 or arr.dtype not in (np.uint16, np.int32, np.uint8):
        raise DatasetError(f"depth PNG {path} must be single-channel 16-bit, got mode {img.mode} shape {arr.shape}")
    if arr.dtype == np.uint8:
        raise DatasetError(f"depth PNG {path} is 8-bit; KITTI depth PNGs are uint16 metres x 256")
    return arr.astype(np.float32) / DEPTH_PNG_SCALE


def read_mask(path: str | os.PathLike) -> np.ndarray:
    """Road (or dynamic) mask (H, W) bool: nonzero = inside. Colour masks count any nonzero channel."""
    path = Path(path)
    arr = np.asarray(_open_checked(path, "mask"))
    if arr.ndim == 3:
        arr = arr[..., :3].any(axis=-1)
    return arr != 0


def read_velodyne(path: str | os.PathLike) -> np.ndarray:
    """Velodyne scan (N, 4) float32: x, y, z in metres in the velodyne frame, reflectance."""
    path = require_file(path, "velodyne scan")
    size = path.stat().st_size
    if size % VELODYNE_RECORD_BYTES:
        raise DatasetError(f"velodyne scan {path} has {size} bytes, not a multiple of {VELODYNE_RECORD_BYTES} (truncated?)")
    return np.fromfile(path, dtype=np.float32).reshape(-1, 4)


def atomic_write_png(path: str | os.PathLike, array: np.ndarray) -> None:
    """Write `array` as PNG through a temporary file in the same folder and a rename, so that a crash or a
    parallel reader never sees half a file (and skip-existing logic never trusts a partial one)."""
    with atomic_path(path, suffix=".png") as tmp:
        Image.fromarray(array).save(tmp, format="PNG")


def write_depth_png(path: str | os.PathLike, depth: np.ndarray) -> None:
    """Write depth (H, W) in metres as a KITTI depth PNG; values beyond uint16 range are an error."""
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got {depth.shape}")
    scaled = np.round(depth * DEPTH_PNG_SCALE)
    if scaled.min(initial=0) < 0 or scaled.max(initial=0) > np.iinfo(np.uint16).max:
        raise ValueError(f"depth for {path} out of the uint16 range of KITTI depth PNGs (0..256 m)")
    atomic_write_png(path, scaled.astype(np.uint16))


def write_mask(path: str | os.PathLike, mask: np.ndarray) -> None:
    """Write a mask (H, W) as uint8 PNG, 255 = inside, 0 = outside."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask must be (H, W), got {mask.shape}")
    atomic_write_png(path, np.where(mask != 0, 255, 0).astype(np.uint8))
