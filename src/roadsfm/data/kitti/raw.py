"""KITTI raw drives: where images, scans and calibration of a `<date>/<drive>_sync` folder live, and the
GT the raw layout has (velodyne depth; no poses or planes: those need oxts, which this reader does not use)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..io import DatasetError
from ._listing import DirIndex
from .calib import RawCalib, read_raw_calib

# side letter of the split files -> camera number (image_02 = left colour, image_03 = right colour)
RAW_CAMERAS = {"l": 2, "r": 3}
IMAGE_EXTS = ("png", "jpg")


class KittiRawLayout:
    """File rules of a KITTI raw tree `root/<date>/<date>_drive_NNNN_sync/...`.

    image_ext: `png`, `jpg` (Monodepth2 converts to jpg) or `auto` (whichever a drive's folder holds).
    """

    kind = "raw"

    def __init__(self, root: str | os.PathLike, image_ext: str = "auto") -> None:
        if image_ext not in IMAGE_EXTS + ("auto",):
            raise ValueError(f"image_ext must be one of {IMAGE_EXTS + ('auto',)}, got {image_ext!r}")
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"KITTI raw root folder not found: {self.root}")
        self.image_ext = image_ext
        self.index = DirIndex()
        self._exts: dict[tuple[str, str], str] = {}
        self._calib: dict[tuple[str, int], RawCalib] = {}  # plain dict, so that the layout pickles (spawn)

    def camera(self, side: str) -> int:
        return RAW_CAMERAS[side]

    def image_dir(self, folder: str, side: str) -> Path:
        return self.root / folder / f"image_{self.camera(side):02d}" / "data"

    def _ext(self, folder: str, side: str) -> str:
        if self.image_ext != "auto":
            return self.image_ext
        key = (folder, side)
        if key not in self._exts:  # one scan of the folder's listing, not one per frame
            names = self.index.names(self.image_dir(folder, side))
            self._exts[key] = next((ext for ext in IMAGE_EXTS if any(n.endswith("." + ext) for n in names)), "png")
        return self._exts[key]

    def image_path(self, folder: str, frame: int, side: str) -> Path:
        return self.image_dir(folder, side) / f"{frame:010d}.{self._ext(folder, side)}"

    def velodyne_path(self, folder: str, frame: int) -> Path:
        return self.root / folder / "velodyne_points" / "data" / f"{frame:010d}.bin"

    def date_dir(self, folder: str) -> Path:
        return self.root / Path(folder).parts[0]

    def calib_files(self, folder: str) -> list[Path]:
        d = self.date_dir(folder)
        return [d / "calib_cam_to_cam.txt", d / "calib_velo_to_cam.txt"]

    def calib(self, folder: str, side: str) -> RawCalib:
        key = (Path(folder).parts[0], self.camera(side))
        if key not in self._calib:
            self._calib[key] = read_raw_calib(self.root / key[0], key[1])
        return self._calib[key]

    def intrinsics(self, folder: str, side: str) -> np.ndarray:
        """Native K (3, 3) of the side's camera."""
        return self.calib(folder, side).K

    def native_size(self, folder: str, side: str) -> tuple[int, int]:
        """(H, W) the calibration is for (S_rect of the camera)."""
        return self.calib(folder, side).image_size

    def depth_path(self, folder: str, frame: int, side: str) -> Path:
        return self.velodyne_path(folder, frame)

    def poses(self, folder: str, side: str) -> np.ndarray | None:
        return None

    def planes(self, folder: str, side: str) -> np.ndarray | None:
        return None
