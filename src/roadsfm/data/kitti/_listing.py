"""Cheap existence checks: one directory listing per folder, cached, instead of a stat per file."""

from __future__ import annotations

import os


class DirIndex:
    """Caches `os.listdir` of each folder asked about; a missing folder lists as empty.

    Keys are plain strings: a split of 40k lines asks about 120k paths, and pathlib's parsing would
    dominate the check."""

    def __init__(self) -> None:
        self._cache: dict[str, frozenset[str]] = {}

    def names(self, folder: str | os.PathLike) -> frozenset[str]:
        folder = os.fspath(folder)
        names = self._cache.get(folder)
        if names is None:
            try:
                names = frozenset(os.listdir(folder))
            except (FileNotFoundError, NotADirectoryError):
                names = frozenset()
            self._cache[folder] = names
        return names

    def exists(self, path: str | os.PathLike) -> bool:
        folder, name = os.path.split(os.fspath(path))
        return name in self.names(folder)
