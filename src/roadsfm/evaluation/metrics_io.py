"""metrics.json: nested objects addressed by dotted keys (`depth.median.abs_rel`, `vo.09.7dof.t_err`,
`homography.orb.mean_px`, `ground.mean_deg`), written atomically (temporary file + os.replace)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from roadsfm.atomic import atomic_write_text


def set_metric(metrics: dict, key: str, value: Any) -> dict:
    """Set metrics[a][b][c] = value for key "a.b.c" (creating the levels); returns metrics."""
    parts = key.split(".")
    if not all(parts):
        raise ValueError(f"metric key {key!r} has an empty part")
    node = metrics
    for p in parts[:-1]:
        child = node.setdefault(p, {})
        if not isinstance(child, dict):
            raise ValueError(f"metric key {key!r}: {p!r} already holds a value, not a group")
        node = child
    node[parts[-1]] = value
    return metrics


def get_metric(metrics: dict, key: str, default: Any = None) -> Any:
    """metrics[a][b][c] for key "a.b.c", or default when any level is missing."""
    node: Any = metrics
    for p in key.split("."):
        if not isinstance(node, dict) or p not in node:
            return default
        node = node[p]
    return node


def _plain(value: Any) -> Any:
    """JSON-ready copy: numpy / torch scalars to Python numbers, arrays to lists, NaN / inf to None."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):  # numpy arrays / scalars, torch tensors
        return _plain(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def write_metrics_json(path: str | os.PathLike, metrics: dict) -> Path:
    """Write `metrics` (nested dicts) as indented JSON through a temporary file and os.replace."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(_plain(metrics), indent=2, sort_keys=False, allow_nan=False)
    return atomic_write_text(path, text + "\n")


def read_metrics_json(path: str | os.PathLike) -> dict:
    """Read a metrics.json written by `write_metrics_json`."""
    with open(path) as fh:
        return json.load(fh)

