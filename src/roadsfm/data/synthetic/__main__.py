"""`python -m roadsfm.data.synthetic`: generate a synthetic road world in KITTI layouts, with a progress bar."""

from __future__ import annotations

import argparse
import sys

from .config import WorldConfig, preset
from .writer import generate_world


# (flag, unit, help) of the plane model's options; the flag is the WorldConfig field with dashes.
PLANE_FLAGS = (
    ("mount-pitch-deg", "deg", "the camera's mounting pitch: mean pitch of the road normal, atan2(N_z, -N_y)"),
    ("mount-roll-deg", "deg", "the camera's mounting roll: mean roll of the road normal, atan2(N_x, -N_y)"),
    ("pitch-amplitude-deg", "deg", "road roughness: peak pitch of the body's oscillation"),
    ("roll-amplitude-deg", "deg", "road roughness: peak roll of the body's oscillation"),
    ("height-amplitude-m", "m", "road roughness: peak heave of the camera"),
    ("pitch-per-accel-deg", "deg per m/s^2", "nose-down pitch under braking"),
    ("roll-per-lateral-accel-deg", "deg per m/s^2", "outward roll in turns"),
)

# (flag, nargs, help) of the road layout's options (WorldConfig fields with dashes; defaults: KITTI-like turning).
LAYOUT_FLAGS = (
    ("straight-length-m", 2, "range LOW HIGH of a straight's length (m)"),
    ("curve-radius-m", 2, "range LOW HIGH of a curve's radius (m, LOW >= 15)"),
    ("curve-angle-deg", 2, "range LOW HIGH of the heading change along one curve (deg)"),
    ("start-in-curve", None, "probability that a drive begins in a curve"),
    ("max-lateral-accel", None, "the driver slows to keep v^2 / R at most this (m/s^2; 0: speeds ignore the road)"),
)


def _split_counts(n: int, frames: int) -> dict:
    """N sequences of `frames` frames: the last one is test, the one before val, the rest train
    (two sequences: train and test, val reuses test; one: it serves every split)."""
    if n >= 3:
        return {"train_frames": (frames,) * (n - 2), "val_frames": (frames,), "test_frames": (frames,)}
    if n == 2:
        return {"train_frames": (frames,), "val_frames": (), "test_frames": (frames,)}
    return {"train_frames": (frames,), "val_frames": (), "test_frames": ()}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m roadsfm.data.synthetic", description=__doc__)
    p.add_argument("--out", required=True, help="output folder (replaced atomically if it exists)")
    p.add_argument("--preset", choices=["default", "tiny"], default=None,
                   help="start from a named world; other options override it")
    p.add_argument("--sequences", type=int, default=None, help="number of sequences (>= 1)")
    p.add_argument("--frames", type=int, default=None, help="frames per sequence (>= 3)")
    p.add_argument("--width", type=int, default=None, help="image width in pixels (>= 16; any value, "
                   "but the networks need multiples of 32)")
    p.add_argument("--height", type=int, default=None, help="image height in pixels (>= 16)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--camera-height", type=float, default=None, help="metres above the road (default 1.65)")
    plane = p.add_argument_group("road plane in the camera frame (defaults: KITTI's, see METHOD.md)")
    for flag, unit, what in PLANE_FLAGS:
        plane.add_argument(f"--{flag}", type=float, default=None, help=f"{what} ({unit})")
    layout = p.add_argument_group("road layout (defaults: KITTI-like turning, see WorldConfig)")
    for flag, nargs, what in LAYOUT_FLAGS:
        layout.add_argument(f"--{flag}", type=float, nargs=nargs, default=None, metavar=("LOW", "HIGH") if nargs else None,
                            help=what)
    p.add_argument("--supersample", type=int, default=None, help="anti-aliasing samples per axis, 1..4 (default 2)")
    p.add_argument("--no-lidar", action="store_true", help="skip the velodyne scans")
    p.add_argument("--threads", type=int, default=None, help="torch threads a renderer (default 1)")
    p.add_argument("--workers", type=int, default=None, help="rendering processes (default 1; preset default: 2)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def config_from_args(args: argparse.Namespace, parser: argparse.ArgumentParser) -> WorldConfig:
    base = preset(args.preset) if args.preset else WorldConfig()
    changes = {}
    if (args.sequences is None) != (args.frames is None) and not args.preset:
        if args.sequences is None:
            args.sequences = len(base.all_frames)
        else:
            args.frames = 200
    if args.sequences is not None or args.frames is not None:
        n = args.sequences if args.sequences is not None else len(base.all_frames)
        frames = args.frames if args.frames is not None else max(base.all_frames)
        if n < 1:
            parser.error(f"--sequences must be >= 1, got {n}")
        if frames < 3:
            parser.error(f"--frames must be >= 3, got {frames}")
        changes.update(_split_counts(n, frames))
    keys = ["width", "height", "seed", "camera_height", "supersample", "threads", "workers"]
    keys += [flag.replace("-", "_") for flag, _, _ in PLANE_FLAGS + LAYOUT_FLAGS]
    for key in keys:
        value = getattr(args, key)
        if value is not None:
            changes[key] = tuple(value) if isinstance(value, list) else value
    if changes.get("max_lateral_accel") == 0:
        changes["max_lateral_accel"] = None
    if args.no_lidar:
        changes["lidar"] = False
    if changes and not args.preset:
        changes["name"] = "custom"
    try:
        return base.replace(**changes)
    except ValueError as err:
        # WorldConfig names the field; map it to the option a user typed.
        msg = str(err)
        for key in ["camera_height"] + [flag.replace("-", "_") for flag, _, _ in PLANE_FLAGS + LAYOUT_FLAGS]:
            msg = msg.replace(key, "--" + key.replace("_", "-"))
        for key in ("width", "height", "supersample", "frames"):
            msg = msg.replace(f"{key} must", f"--{key} must")
        parser.error(msg)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    config = config_from_args(args, parser)
    generate_world(args.out, config, progress=not args.quiet)
    return 0


if __name__ == "__main__":
    sys.exit(main())
