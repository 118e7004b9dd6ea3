"""Monodepth2's split files: one sample a line, `<date>/<drive>_sync <frame> <side>` for raw drives and
`<sequence> <frame> <side>` for odometry, side `l` (left camera) or `r` (right camera).

The project does not ship the standard lists; it reads them from a configurable folder
(`<splits_dir>/<split>/<stage>_files.txt`, the layout of Monodepth2's `splits/` folder).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from .io import DatasetError, require_file

SIDES = ("l", "r")


@dataclass(frozen=True)
class SplitEntry:
    """One target frame: `folder` (raw: `<date>/<drive>_sync`; odometry: the sequence, e.g. `9`),
    integer frame index, side `l` or `r`."""

    folder: str
    frame: int
    side: str = "l"

    def __str__(self) -> str:
        return f"{self.folder} {self.frame} {self.side}"


def parse_split_line(line: str, source: str = "<string>", lineno: int = 0) -> SplitEntry:
    """One split line to a SplitEntry; frame indices may be zero-padded (`0000000069`)."""
    tokens = line.split()
    where = f"split file {source}, line {lineno}"
    if len(tokens) != 3:
        raise DatasetError(f"{where}: expected '<folder> <frame> <side>', got {line.strip()!r} "
                           "(Monodepth2's benchmark/test_files.txt uses another format and is not supported)")
    folder, frame, side = tokens
    try:
        index = int(frame)
    except ValueError:
        raise DatasetError(f"{where}: frame index {frame!r} is not an integer") from None
    if index < 0:
        raise DatasetError(f"{where}: negative frame index {index}")
    if side not in SIDES:
        raise DatasetError(f"{where}: side must be 'l' or 'r', got {side!r}")
    return SplitEntry(folder=folder.strip("/"), frame=index, side=side)


def read_split_file(path: str | os.PathLike) -> list[SplitEntry]:
    """All entries of a split file (blank lines ignored). An empty file is an error."""
    path = require_file(path, "split file")
    with open(path) as fh:
        entries = [parse_split_line(line, str(path), n) for n, line in enumerate(fh, 1) if line.strip()]
    if not entries:
        raise DatasetError(f"split file {path} holds no samples")
    return entries


def write_split_file(path: str | os.PathLike, entries: list[SplitEntry]) -> None:
    """Write entries in Monodepth2's line format."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{e}\n" for e in entries))


def split_file(splits_dir: str | os.PathLike, split: str, filename: str) -> Path:
    """`<splits_dir>/<split>/<filename>`, checked to exist (the error says where to get the standard lists)."""
    path = Path(splits_dir) / split / filename
    if not path.is_file():
        raise DatasetError(
            f"split file not found: {path}. The standard KITTI lists (eigen, eigen_zhou, eigen_full, odom, ...) "
            "are the text files of Monodepth2's splits/ folder (github.com/nianticlabs/monodepth2); put them "
            "under the configured splits folder."
        )
    return path
