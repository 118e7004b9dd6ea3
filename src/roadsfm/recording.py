"""predict.py's optional Rerun recording, recording.rrd: each frame's image, metric depth, camera pose, pinhole
and the trajectory so far on one timeline, streamed to disk as the frames come (the `[viz]` extra).

Entities (the world frame is the camera frame of frame 0, x right, y down, z forward, as poses_kitti.txt):
- `world/camera`: Transform3D, camera-to-world of the frame (world_T_t, the frame's line of poses_kitti.txt);
- `world/camera/image`: Pinhole, K at the input's native resolution (the resolution of the images below);
- `world/camera/image/rgb`: the input frame (JPEG-compressed unless `jpeg_quality` is None);
- `world/camera/image/depth`: the frame's depth/NNNNNN.png as written (KITTI uint16, 256 units a metre);
- `world/trajectory`: LineStrips3D through the camera centres of the frames so far (thinned beyond
  MAX_TRAJECTORY_POINTS, so that the file grows linearly with the frames).
Timelines: `frame` (the input index) and, where the input has timestamps (videos, KITTI times.txt /
timestamps.txt), `time` (seconds from the first frame).
"""

from __future__ import annotations

import logging
import uuid
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from roadsfm.atomic import atomic_path
from roadsfm.data.io import DEPTH_PNG_SCALE

log = logging.getLogger(__name__)

# The one version the `[viz]` extra pins (pyproject.toml): the .rrd format changes between Rerun releases.
RERUN_VERSION = "0.41.0"
APPLICATION_ID = "roadsfm_predict"
FRAME_TIMELINE = "frame"
TIME_TIMELINE = "time"
CAMERA = "world/camera"
PINHOLE = "world/camera/image"
RGB = "world/camera/image/rgb"
DEPTH = "world/camera/image/depth"
TRAJECTORY = "world/trajectory"
# The most camera centres one frame's trajectory strip holds (12 kB): the strip is logged whole each frame,
# so without a cap a 10,000-frame video's strips alone would take 0.6 GB.
MAX_TRAJECTORY_POINTS = 1000


def require_rerun():
    """The rerun module, or an ImportError that names the option and the extra that installs it."""
    try:
        import rerun
    except ImportError as exc:
        raise ImportError(f"rerun.enabled=true (recording.rrd) needs the Rerun SDK, which is not installed: "
                          f"pip install 'roadsfm[viz]' (rerun-sdk=={RERUN_VERSION}), or set rerun.enabled=false") from exc
    if rerun.__version__ != RERUN_VERSION:
        log.warning("rerun-sdk %s is installed, roadsfm[viz] pins %s: the recording may fail or open only in a "
                    "viewer of the installed version", rerun.__version__, RERUN_VERSION)
    return rerun


def check_jpeg_quality(jpeg_quality) -> int | None:
    """predict.py's rerun.jpeg_quality: 1..100, or None for raw images."""
    if jpeg_quality is None:
        return None
    if isinstance(jpeg_quality, bool) or not isinstance(jpeg_quality, int) or not 1 <= jpeg_quality <= 100:
        raise ValueError(f"rerun.jpeg_quality must be an integer 1..100 or null (raw images), got {jpeg_quality!r}")
    return jpeg_quality


def trajectory_points(centres: np.ndarray, max_points: int = MAX_TRAJECTORY_POINTS) -> np.ndarray:
    """The centres (N, 3) a trajectory strip draws: all of them while N <= max_points, else every k-th (k the
    smallest power of two that keeps at most max_points, so a point once dropped stays dropped and the strip
    does not flicker as it grows) and always the latest."""
    n = len(centres)
    if n <= max_points:
        return centres
    step = 1 << int(np.ceil(np.log2((n - 1) / (max_points - 1))))
    kept = centres[::step]
    return kept if (n - 1) % step == 0 else np.concatenate([kept, centres[-1:]])


class RerunRecording:
    """Writes recording.rrd frame by frame; the file appears (atomically) when the block ends without error.

    Rerun writes to a path as it goes, so it writes to a temporary name beside `path`, renamed at the end;
    nothing but the camera centres (3 floats a frame, for the trajectory) stays in memory.
    """

    def __init__(self, path: str | Path, K: np.ndarray, size: tuple[int, int], with_time: bool,
                 jpeg_quality: int | None = 90) -> None:
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K must be (3, 3), got {K.shape}")
        self.jpeg_quality = check_jpeg_quality(jpeg_quality)
        self.rr = require_rerun()
        self.path = Path(path)
        self.K, self.size, self.with_time = K, tuple(size), with_time
        self.centres = np.zeros((0, 3), dtype=np.float32)  # capacity doubles as frames come
        self.n = 0
        self._stack = ExitStack()

    def __enter__(self) -> RerunRecording:
        rr = self.rr
        tmp = self._stack.enter_context(atomic_path(self.path, suffix=".rrd"))
        self.stream = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
        self.stream.save(tmp)
        self._stack.callback(self.stream.disconnect)  # closes the file before atomic_path renames or removes it
        self.stream.log("world", rr.ViewCoordinates.RDF, static=True)
        return self

    def __exit__(self, *exc) -> None:
        if exc[0] is None:
            self.stream.flush()
        self._stack.__exit__(*exc)

    def frame(self, index: int, timestamp: float, image: np.ndarray, depth_png: Path, world_T_t: np.ndarray) -> None:
        """Log one frame: its RGB (H, W, 3) uint8 at the native size, its depth PNG and its camera-to-world pose."""
        rr, stream = self.rr, self.stream
        h, w = self.size
        if image.shape[:2] != (h, w):
            raise ValueError(f"frame {index}: image is {image.shape[1]}x{image.shape[0]}, the recording's pinhole {w}x{h}")
        stream.set_time(FRAME_TIMELINE, sequence=int(index))
        if self.with_time:
            stream.set_time(TIME_TIMELINE, duration=float(timestamp))
        T = np.asarray(world_T_t, dtype=np.float64)
        stream.log(CAMERA, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        stream.log(PINHOLE, rr.Pinhole(image_from_camera=self.K, resolution=[w, h], camera_xyz=rr.ViewCoordinates.RDF))
        rgb = rr.Image(np.ascontiguousarray(image))
        stream.log(RGB, rgb.compress(jpeg_quality=self.jpeg_quality) if self.jpeg_quality is not None else rgb)
        stream.log(DEPTH, rr.EncodedDepthImage(blob=Path(depth_png).read_bytes(), media_type=rr.components.MediaType.PNG,
                                               meter=DEPTH_PNG_SCALE))
        if self.n == len(self.centres):
            self.centres = np.concatenate([self.centres, np.zeros((max(self.n, 64), 3), dtype=np.float32)])
        self.centres[self.n] = T[:3, 3]
        self.n += 1
        stream.log(TRAJECTORY, rr.LineStrips3D([trajectory_points(self.centres[: self.n])]))
