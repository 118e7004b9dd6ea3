"""The procedural road world: a seeded ray-cast renderer with exact ground truth, written in KITTI's layouts.

Public API: `WorldConfig`, `preset`, `generate_world`, `ensure_world` (and `world_path`, `is_complete`).
"""

from .config import WorldConfig, preset
from .writer import ensure_world, generate_world, is_complete, world_path

__all__ = ["WorldConfig", "preset", "generate_world", "ensure_world", "world_path", "is_complete"]
