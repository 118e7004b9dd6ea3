"""The procedural road world: a seeded ray-cast renderer with exact ground truth, written in KITTI's layouts.

Public API: `WorldConfig`, `preset`, `generate_world`, `ensure_world`, `add_splits`, `complete_world` (and `world_path`, `is_complete`,
`rendered_splits`, `SPLITS`).
"""

from .config import WorldConfig, preset
from .writer import SPLITS, add_splits, complete_world, ensure_world, generate_world, is_complete, rendered_splits, world_path

__all__ = ["WorldConfig", "preset", "generate_world", "ensure_world", "add_splits", "complete_world", "world_path", "is_complete",
           "rendered_splits", "SPLITS"]
