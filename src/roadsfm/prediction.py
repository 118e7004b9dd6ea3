"""The job behind predict.py: a trained model over the user's frames, streamed, written as files.

Per frame (named by its input index NNNNNN): depth/NNNNNN.png (KITTI uint16, metres x 256, 0 = invalid,
native resolution), depth_color/, bev/, optionally depth/NNNNNN.npy and cloud/NNNNNN.ply. Per run:
poses_kitti.txt, poses_tum.txt, planes.txt, homographies.txt, video.mp4, optionally recording.rrd (Rerun,
roadsfm.recording) and summary.json. Every file is written atomically (a temporary file, then a rename), so an interrupted run leaves only whole files.
"""

from __future__ import annotations

import itertools
import json
import logging
import os
import sys
import tempfile
import time
from collections import deque
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from roadsfm.atomic import atomic_path, atomic_write_text
from roadsfm.data.io import DEPTH_PNG_SCALE, DatasetError, image_size, write_depth_png
from roadsfm.evaluation.odometry import write_pose_file
from roadsfm.geometry import backproject, resize_intrinsics
from roadsfm.geometry.bev import BevGrid
from roadsfm.inference import FramePrediction, Predictor, log_contradictions
from roadsfm.recording import RerunRecording, check_jpeg_quality, require_rerun
from roadsfm.sources import DEFAULT_FPS, check_intrinsics_fit, open_source, parse_intrinsics
from roadsfm.visualize import colorize, write_png

log = logging.getLogger(__name__)

# The largest depth a KITTI depth PNG holds (uint16 / 256).
MAX_PNG_DEPTH = np.iinfo(np.uint16).max / DEPTH_PNG_SCALE


def check_writable(folder: Path) -> Path:
    """Create `folder` and make sure a file can be written in it, or raise an OSError naming it."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".write-test-"):
            pass
    except OSError as exc:
        raise OSError(f"output_dir {folder} cannot be written: {exc.strerror or exc}") from exc
    return folder


def write_ply(path: str | os.PathLike, points: np.ndarray, colors: np.ndarray) -> None:
    """A binary little-endian PLY of points (N, 3) float32 metres with colours (N, 3) uint8, atomically."""
    points = np.asarray(points, dtype="<f4")
    colors = np.asarray(colors, dtype=np.uint8)
    if points.ndim != 2 or points.shape[1] != 3 or colors.shape != points.shape:
        raise ValueError(f"points and colors must both be (N, 3), got {points.shape} and {colors.shape}")
    vertex = np.empty(len(points), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                          ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    vertex["x"], vertex["y"], vertex["z"] = points.T
    vertex["red"], vertex["green"], vertex["blue"] = colors.T
    header = ("ply\nformat binary_little_endian 1.0\ncomment roadsfm metric point cloud, camera frame (x right, y down, z forward)\n"
              f"element vertex {len(points)}\nproperty float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    with atomic_path(path, suffix=".ply") as tmp, open(tmp, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(vertex.tobytes())


def flying_pixels(depth: np.ndarray, threshold: float) -> np.ndarray:
    """Bool (H, W): pixels whose depth differs from one of their 4 neighbours by more than `threshold` of
    their own depth (the smeared points between a foreground edge and the background)."""
    pad = np.pad(depth, 1, mode="edge")
    neighbours = np.stack([pad[:-2, 1:-1], pad[2:, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:]])
    return (np.abs(neighbours - depth).max(axis=0) > threshold * depth)


def point_cloud(frame: FramePrediction, K: np.ndarray, stride: int, max_depth: float, edge_threshold: float):
    """Coloured metric points (N, 3), colours (N, 3) of a frame's native depth, flying pixels removed."""
    depth = frame.depth
    valid = np.isfinite(depth) & (depth > 0) & (depth <= max_depth) & ~flying_pixels(depth, edge_threshold)
    keep = np.zeros_like(valid)
    keep[::stride, ::stride] = valid[::stride, ::stride]
    inv_K = torch.linalg.inv(torch.as_tensor(K, dtype=torch.float64))[None]
    points = backproject(torch.as_tensor(depth, dtype=torch.float64)[None, None], inv_K)[0].permute(1, 2, 0).numpy()
    return points[keep], frame.image[keep]


class RunWriter:
    """The files of one prediction run (see the module docstring)."""

    def __init__(self, out_dir: Path, cfg: DictConfig, K: np.ndarray, video_fps: float | None,
                 recording: RerunRecording | None = None) -> None:
        self.out = out_dir
        self.recording = recording
        self.cfg = cfg
        self.K = K
        self.color_range = tuple(float(x) for x in cfg.depth_color_range)
        if len(self.color_range) != 2 or not 0 < self.color_range[0] < self.color_range[1]:
            raise ValueError(f"depth_color_range must be [near, far] metres with 0 < near < far, got {cfg.depth_color_range}")
        self.poses: list[np.ndarray] = []
        self.tum: list[str] = []
        self.planes: list[str] = []
        self.homographies: list[str] = []
        self.video_fps = video_fps
        self.video = None
        self._stack = ExitStack()

    def __enter__(self) -> RunWriter:
        if self.video_fps is not None:
            self.video_tmp = self._stack.enter_context(atomic_path(self.out / "video.mp4", suffix=".mp4"))
        if self.recording is not None:
            self._stack.enter_context(self.recording)
        return self

    def __exit__(self, *exc) -> None:
        if self.video is not None:
            self.video.release()
        if exc[0] is None:
            self._write_tables()
        self._stack.__exit__(*exc)

    def depth_color(self, depth: np.ndarray) -> np.ndarray:
        """Inverse depth coloured over the run's one fixed range (near bright), so that a video does not flicker."""
        near, far = self.color_range
        with np.errstate(divide="ignore"):
            return colorize(1.0 / depth, "magma", vmin=1.0 / far, vmax=1.0 / near)

    def frame(self, frame: FramePrediction, input_index: int, timestamp: float) -> None:
        name = f"{input_index:06d}"
        depth = np.where(np.isfinite(frame.depth), frame.depth, 0.0)
        depth_png = self.out / "depth" / f"{name}.png"
        write_depth_png(depth_png, np.clip(depth, 0.0, MAX_PNG_DEPTH))
        color = self.depth_color(frame.depth)
        write_png(self.out / "depth_color" / f"{name}.png", color)
        if self.cfg.get("save_npy"):
            with atomic_path(self.out / "depth" / f"{name}.npy", suffix=".npy") as tmp:
                np.save(tmp, frame.depth.astype(np.float32))
        if frame.bev is not None:
            write_png(self.out / "bev" / f"{name}.png", frame.bev)
        cloud = self.cfg.get("cloud") or {}
        if cloud.get("enabled"):
            points, colors = point_cloud(frame, self.K, int(cloud.stride), float(cloud.max_depth), float(cloud.edge_threshold))
            write_ply(self.out / "cloud" / f"{name}.ply", points, colors)
        T = frame.world_T_t
        self.poses.append(T)
        from scipy.spatial.transform import Rotation

        qx, qy, qz, qw = Rotation.from_matrix(T[:3, :3]).as_quat()
        self.tum.append(f"{timestamp:.6f} {T[0, 3]:.9f} {T[1, 3]:.9f} {T[2, 3]:.9f} {qx:.9f} {qy:.9f} {qz:.9f} {qw:.9f}")
        if frame.normal is not None:
            self.planes.append(" ".join(f"{v:.9f}" for v in (*frame.normal, frame.height)))
        if frame.H is not None:
            self.homographies.append(" ".join(f"{v:.9e}" for v in frame.H.reshape(-1)))
        if self.video_fps is not None:
            self._video_frame(frame.image, color, frame.bev)
        if self.recording is not None:
            self.recording.frame(input_index, timestamp, frame.image, depth_png, T)

    def _video_frame(self, image: np.ndarray, color: np.ndarray, bev: np.ndarray | None) -> None:
        import cv2

        h = image.shape[0]
        panels = [image, color]
        if bev is not None:
            panels.append(cv2.resize(bev, (max(1, round(bev.shape[1] * h / bev.shape[0])), h), interpolation=cv2.INTER_AREA))
        canvas = np.concatenate(panels, axis=1)
        canvas = canvas[: canvas.shape[0] // 2 * 2, : canvas.shape[1] // 2 * 2]  # codecs want even sizes
        if self.video is None:
            self.video = cv2.VideoWriter(str(self.video_tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(self.video_fps),
                                         (canvas.shape[1], canvas.shape[0]))
            if not self.video.isOpened():
                raise OSError(f"cannot write video {self.out / 'video.mp4'} (OpenCV's mp4v encoder failed to open)")
        self.video.write(np.ascontiguousarray(canvas[..., ::-1]))

    def _write_tables(self) -> None:
        if self.poses:
            write_pose_file(self.out / "poses_kitti.txt", np.stack(self.poses))
            atomic_write_text(self.out / "poses_tum.txt", "\n".join(self.tum) + "\n")
        if self.planes:
            atomic_write_text(self.out / "planes.txt", "\n".join(self.planes) + "\n")
        atomic_write_text(self.out / "homographies.txt", "\n".join(self.homographies) + ("\n" if self.homographies else ""))


class Progress:
    """A tqdm bar on a terminal; a plain line every `every` frames elsewhere (logs of nohup, SLURM, CI)."""

    def __init__(self, total: int | None, every: int) -> None:
        self.total, self.every, self.n, self.start = total, max(int(every), 1), 0, time.perf_counter()
        self.bar = None
        if sys.stdout.isatty():
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, unit="frame", desc="predict")

    def update(self) -> None:
        self.n += 1
        if self.bar is not None:
            self.bar.update(1)
        elif self.n % self.every == 0 or self.n == self.total:
            rate = self.n / max(time.perf_counter() - self.start, 1e-9)
            of = f"/{self.total}" if self.total else ""
            print(f"predict: frame {self.n}{of}, {rate:.2f} frames/s", flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _given_intrinsics(cfg: DictConfig) -> tuple[np.ndarray, str] | None:
    value = cfg.get("intrinsics")
    return parse_intrinsics(OmegaConf.to_container(value) if OmegaConf.is_config(value) else value)


def resolve_intrinsics(cfg: DictConfig, source, predictor: Predictor, size: tuple[int, int]) -> tuple[np.ndarray, str]:
    """K (3, 3) at the input's native size (H, W): intrinsics=, else the input's calib, else the checkpoint's
    K rescaled (with a warning)."""
    given = _given_intrinsics(cfg)
    if given is not None:
        K, where = given
    elif source.intrinsics is not None:
        K, where = source.intrinsics, source.intrinsics_source
    elif predictor.spec.K is not None:
        K = resize_intrinsics(np.asarray(predictor.spec.K, dtype=np.float64), predictor.size, size)
        where = f"the checkpoint's training camera rescaled from {predictor.size[1]}x{predictor.size[0]} to {size[1]}x{size[0]}"
        log.warning("no intrinsics given: using %s; give intrinsics=CALIB or intrinsics=[fx,fy,cx,cy] for your "
                    "camera, or depth, poses and the BEV are only as right as that guess", where)
    else:
        raise DatasetError(f"no intrinsics: {source.path} carries no calibration and the checkpoint {cfg.ckpt_path} "
                           "records no camera; give intrinsics=CALIB or intrinsics=[fx,fy,cx,cy]")
    check_intrinsics_fit(K, size, where)
    return np.asarray(K, dtype=np.float64), where


def predict(cfg: DictConfig) -> dict:
    """Run predict.py's job; returns the summary written to summary.json."""
    if not cfg.get("ckpt_path"):
        raise ValueError("ckpt_path is not set: give ckpt_path=PATH of a checkpoint written by train.py")
    rerun_cfg = cfg.get("rerun") or {}
    if rerun_cfg.get("enabled"):  # a missing SDK or a bad option fails before the model loads
        require_rerun()
        jpeg_quality = check_jpeg_quality(rerun_cfg.get("jpeg_quality"))
    out_dir = check_writable(Path(str(cfg.output_dir)))
    source = open_source(cfg.input, int(cfg.stride), int(cfg.max_frames) if cfg.get("max_frames") else None)
    given = _given_intrinsics(cfg)  # a malformed value fails before the model is loaded
    if given is not None and source.paths is not None:
        check_intrinsics_fit(given[0], image_size(source.paths[0]), given[1])
    camera_height = float(cfg.camera_height) if cfg.get("camera_height") is not None else None
    predictor = Predictor.from_checkpoint(cfg.ckpt_path, device=cfg.device, precision=str(cfg.precision),
                                          camera_height=camera_height, compile=bool(cfg.get("compile", False)),
                                          post_process=bool(cfg.get("post_process", False)))
    if camera_height is not None:
        log_contradictions(predictor.spec, {"camera_height": camera_height}, "the predict command line")
    grid = BevGrid(tuple(cfg.bev.x_range), tuple(cfg.bev.z_range), float(cfg.bev.resolution))
    want_video = cfg.get("video")
    want_video = source.kind == "video" if want_video is None else bool(want_video)
    fps = float(cfg.video_fps) if cfg.get("video_fps") else (source.fps or DEFAULT_FPS)
    fps /= source.stride if not cfg.get("video_fps") else 1

    frames = source.frames()
    first = next(frames, None)
    if first is None:
        raise DatasetError(f"input {source.path} gives no frame")
    size = first.image.shape[:2]
    K, K_source = resolve_intrinsics(cfg, source, predictor, size)
    timestamps: deque[tuple[int, float]] = deque()  # (input index, time) of the frames in flight: one at a time

    def images():
        for frame in itertools.chain([first], frames):
            timestamps.append((frame.index, frame.timestamp))
            yield frame.image

    progress = Progress(len(source), int(cfg.get("progress_every", 25)))
    start = time.perf_counter()
    model_s = 0.0
    n = 0
    heights = np.array([np.inf, -np.inf, 0.0])  # running min, max and sum of the Ground-CNN's h_t
    recording = (RerunRecording(out_dir / "recording.rrd", K, size, source.has_timestamps, jpeg_quality)
                 if rerun_cfg.get("enabled") else None)
    with RunWriter(out_dir, cfg, K, fps if want_video else None, recording) as writer:
        for prediction in predictor.stream(images(), K, grid):
            index, timestamp = timestamps.popleft()
            writer.frame(prediction, index, timestamp)
            model_s += prediction.model_s
            if prediction.height is not None:
                h = prediction.height
                heights = np.array([min(heights[0], h), max(heights[1], h), heights[2] + h])
            n += 1
            progress.update()
    progress.close()
    wall = time.perf_counter() - start
    summary = {
        "frames": n,
        "input": str(source.path),
        "input_kind": source.kind,
        "checkpoint": str(cfg.ckpt_path),
        "native_size": [int(size[1]), int(size[0])],
        "working_size": [int(predictor.size[1]), int(predictor.size[0])],
        "model_fps": n / model_s if model_s > 0 else None,
        "end_to_end_fps": n / wall if wall > 0 else None,
        "device": str(predictor.device),
        "precision": predictor.precision,
        "post_process": predictor.post_process,
        "intrinsics": {"K": K.tolist(), "source": K_source},
        "scale": {
            "camera_height_m": predictor.camera_height,
            "source": ("metric depth = network depth x h_c / h_t, with h_c the calibrated camera height and h_t the "
                       "Ground-CNN's predicted height of each frame; translations are in the same metres"
                       if predictor.ground is not None else "no Ground-CNN: depth and poses are in the network's units (no metric scale)"),
            "ground_cnn_height_m": {"mean": float(heights[2] / n), "min": float(heights[0]), "max": float(heights[1])}
            if predictor.ground is not None else None,
        },
        "outputs": sorted(p.name for p in out_dir.iterdir() if not p.name.startswith(".")),
    }
    atomic_write_text(out_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
    log.info("predicted %d frames into %s (%.1f frames/s end to end)", n, out_dir, summary["end_to_end_fps"] or 0)
    return summary
