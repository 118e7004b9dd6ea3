"""Render speed of the synthetic world: `python -m roadsfm.data.synthetic.bench [--threads N] [--supersample S]`.

A benchmark, not a test: the figures go to docs/bench/synthetic.md.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import torch

from . import lidar
from .config import preset
from .world import SequenceWorld


def benchmark_render(width: int = 640, height: int = 192, frames: int = 20, supersample: int = 2, threads: int = 2,
                     repeats: int = 5, warmup: int = 3, with_lidar: bool = True, seed: int = 2024) -> dict:
    """Frames per second of camera rendering (and lidar scans) on one sequence of the default world.

    Each of `repeats` runs renders `frames` consecutive frames after `warmup` untimed ones; the
    figure reported is the median over runs. PNG encoding is not included.
    """
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        cfg = preset("default").replace(width=width, height=height, supersample=supersample,
                                        train_frames=(warmup + frames * repeats + 1,), val_frames=(), test_frames=())
        world = SequenceWorld(cfg, 0, cfg.train_frames[0])
        for f in range(warmup):
            world.render(f)
            if with_lidar:
                lidar.scan(world, f)
        render_fps, lidar_ms = [], []
        for r in range(repeats):
            start = warmup + r * frames
            t0 = time.perf_counter()
            for f in range(start, start + frames):
                world.render(f)
            render_fps.append(frames / (time.perf_counter() - t0))
            if with_lidar:
                t0 = time.perf_counter()
                for f in range(start, start + frames):
                    lidar.scan(world, f)
                lidar_ms.append(1000.0 * (time.perf_counter() - t0) / frames)
    finally:
        torch.set_num_threads(old)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return {
        "width": width, "height": height, "supersample": supersample, "threads": threads, "frames_per_run": frames,
        "runs": repeats, "render_fps_median": statistics.median(render_fps), "render_fps_runs": render_fps,
        "lidar_ms_median": statistics.median(lidar_ms) if lidar_ms else None,
        "load_average_1min_after": load, "torch": torch.__version__,
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m roadsfm.data.synthetic.bench", description=__doc__)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=192)
    p.add_argument("--frames", type=int, default=20)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--supersample", type=int, default=2)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--no-lidar", action="store_true")
    a = p.parse_args(argv)
    print(json.dumps(benchmark_render(a.width, a.height, a.frames, a.supersample, a.threads, a.repeats,
                                      with_lidar=not a.no_lidar), indent=2))


if __name__ == "__main__":
    main()
