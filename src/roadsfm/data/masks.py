"""Where a frame's road mask lives: a configurable rule mapping an image path to a mask path.

Default: the camera folder `image_02` (raw) or `image_2` (odometry) is replaced by `road_02` / `road_2`,
keeping every other path component and the file stem; masks are always PNG. A different folder name
template and/or a separate mask tree mirroring the data tree can be configured.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from .io import DatasetError

MISSING_MASK_POLICIES = ("error", "skip_homography")

_CAMERA_DIR = re.compile(r"^image_(\d+)$")


@dataclass(frozen=True)
class MaskRule:
    """folder: template of the mask folder that replaces `image_<cam>`, `{cam}` = the camera digits
    (`02`, `2`); root: if given, masks live under this tree (same relative paths as under the data root)
    instead of beside the images; ext: file extension of the masks."""

    folder: str = "road_{cam}"
    root: str | None = None
    ext: str = ".png"

    def mask_path(self, image_path: str | os.PathLike, data_root: str | os.PathLike) -> Path:
        image_path, data_root = Path(image_path), Path(data_root)
        try:
            rel = image_path.relative_to(data_root)
        except ValueError:
            raise DatasetError(f"image {image_path} is not under the data root {data_root}") from None
        parts = list(rel.parts)
        for i in range(len(parts) - 2, -1, -1):  # the innermost camera folder above the file
            m = _CAMERA_DIR.match(parts[i])
            if m:
                parts[i] = self.folder.format(cam=m.group(1))
                break
        else:
            raise DatasetError(f"image {image_path} has no image_<camera> folder, so its mask folder is undefined")
        out = Path(self.root) if self.root else data_root
        return (out.joinpath(*parts)).with_suffix(self.ext)


def check_policy(missing_mask: str) -> str:
    if missing_mask not in MISSING_MASK_POLICIES:
        raise ValueError(f"missing_mask must be one of {MISSING_MASK_POLICIES}, got {missing_mask!r}")
    return missing_mask
