"""Where predict.py's frames come from: an image, a folder, a glob, a list file, a video, or a KITTI
odometry sequence / raw drive folder (with its calibration and timestamps), and the user's intrinsics.

Every problem is a DatasetError that names the file or argument and says what is wrong.
"""

from __future__ import annotations

import glob as globlib
import logging
import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from roadsfm.data.io import DatasetError, image_size, read_image
from roadsfm.data.kitti.calib import intrinsics_from_projection, read_calib_file, read_cam_to_cam, read_odometry_calib

log = logging.getLogger(__name__)

VIDEO_EXTS = (".mp4", ".avi", ".mkv", ".mov")
IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp")
# KITTI's cameras run at 10 Hz: the frame rate assumed for timestamps of image inputs without their own.
DEFAULT_FPS = 10.0
# The projection matrices a calib file may give the left colour camera's intrinsics in (odometry, raw).
CALIB_KEYS = ("P2", "P_rect_02")


@dataclass(frozen=True)
class Frame:
    """One input frame: its index in the input (before `stride`), its time in seconds, RGB (H, W, 3) uint8."""

    index: int
    timestamp: float
    image: np.ndarray


@dataclass
class FrameSource:
    """An opened input. `intrinsics` (3, 3) native K where the input carries a calibration, else None."""

    kind: str  # image | images | video | kitti_odometry | kitti_raw
    path: Path
    paths: list[Path] | None = None  # image inputs, in order
    times: np.ndarray | None = None  # timestamps of image inputs (seconds), by input index
    intrinsics: np.ndarray | None = None
    intrinsics_source: str | None = None
    fps: float | None = None
    stride: int = 1
    max_frames: int | None = None

    @property
    def has_timestamps(self) -> bool:
        """Whether frame times come from the input (a video's container, KITTI times.txt / timestamps.txt)
        rather than index / 10 Hz."""
        return self.kind == "video" or self.times is not None

    def __len__(self) -> int:
        """Frames this source will give (for videos: from the container's header)."""
        if self.paths is not None:
            total = len(self.paths)
        else:
            import cv2

            capture = cv2.VideoCapture(str(self.path))
            total = max(int(capture.get(cv2.CAP_PROP_FRAME_COUNT)), 0)
            capture.release()
        n = math.ceil(total / self.stride)
        return min(n, self.max_frames) if self.max_frames else n

    def frames(self) -> Iterator[Frame]:
        """The frames in order, one at a time (nothing accumulates); images of one size."""
        frames = self._video_frames() if self.kind == "video" else self._image_frames()
        size, first = None, None
        for n, frame in enumerate(frames, 1):
            if size is None:
                size, first = frame.image.shape[:2], frame.index
            elif frame.image.shape[:2] != size:
                where = self.paths[frame.index] if self.paths is not None else f"{self.path} frame {frame.index}"
                raise DatasetError(f"image {where} is {frame.image.shape[1]}x{frame.image.shape[0]}, but the sequence's "
                                   f"first frame ({self._name(first)}) is {size[1]}x{size[0]}: one input holds one size")
            yield frame
            if self.max_frames and n >= self.max_frames:
                frames.close()
                return

    def _name(self, index: int) -> str:
        return str(self.paths[index]) if self.paths is not None else f"frame {index}"

    def _image_frames(self) -> Iterator[Frame]:
        for i in range(0, len(self.paths), self.stride):
            t = float(self.times[i]) if self.times is not None and i < len(self.times) else i / DEFAULT_FPS
            yield Frame(i, t, read_image(self.paths[i]))

    def _video_frames(self) -> Iterator[Frame]:
        import cv2

        capture = cv2.VideoCapture(str(self.path))
        if not capture.isOpened():
            raise DatasetError(f"video {self.path} cannot be opened (unreadable, truncated or not a video)")
        announced = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        fps = self.fps or DEFAULT_FPS
        index = 0
        try:
            while True:
                if index % self.stride:
                    if not capture.grab():
                        break
                else:
                    ok, bgr = capture.read()
                    if not ok:
                        break
                    msec = capture.get(cv2.CAP_PROP_POS_MSEC)
                    t = msec / 1000.0 if msec > 0 or index == 0 else index / fps
                    yield Frame(index, t, np.ascontiguousarray(bgr[..., ::-1]))
                index += 1
        finally:
            capture.release()
        if index == 0:
            raise DatasetError(f"video {self.path} holds no decodable frame (truncated or an unsupported codec?)")
        if announced > 0 and index < announced - 1:
            raise DatasetError(f"video {self.path}: decoding stopped after {index} of the {announced} frames its header "
                               "announces (truncated?); the outputs of the frames before are complete")


def _sorted_images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTS and p.is_file())


def _kitti_odometry(folder: Path) -> FrameSource | None:
    """A KITTI odometry sequence folder (calib.txt beside image_2 or, grayscale, image_0)."""
    if not (folder / "calib.txt").is_file():
        return None
    for camera in (2, 0):
        images = folder / f"image_{camera}"
        if images.is_dir():
            paths = _sorted_images(images)
            if not paths:
                raise DatasetError(f"KITTI odometry folder {images} holds no images")
            calib = read_odometry_calib(folder / "calib.txt")
            times = None
            if (folder / "times.txt").is_file():
                times = np.loadtxt(folder / "times.txt", ndmin=1)
            return FrameSource("kitti_odometry", folder, paths=paths, times=times, intrinsics=calib.K(camera),
                               intrinsics_source=f"{folder / 'calib.txt'} (P{camera})")
    return None


def _kitti_raw(folder: Path) -> FrameSource | None:
    """A KITTI raw drive folder (image_02/data, with calib_cam_to_cam.txt in the date folder above)."""
    images = folder / "image_02" / "data"
    if not images.is_dir():
        return None
    calib = folder.parent / "calib_cam_to_cam.txt"
    if not calib.is_file():
        raise DatasetError(f"KITTI raw drive {folder}: no calib_cam_to_cam.txt in {folder.parent}")
    paths = _sorted_images(images)
    if not paths:
        raise DatasetError(f"KITTI raw folder {images} holds no images")
    P, _, _ = read_cam_to_cam(calib, 2)
    times = None
    stamps = folder / "image_02" / "timestamps.txt"
    if stamps.is_file():
        lines = [line.strip() for line in stamps.read_text().splitlines() if line.strip()]
        try:
            ns = np.array([np.datetime64(line.replace(" ", "T"), "ns") for line in lines], dtype="datetime64[ns]")
            times = (ns - ns[0]).astype(np.int64) / 1e9
        except ValueError as exc:
            raise DatasetError(f"timestamps file {stamps} is not one 'YYYY-MM-DD HH:MM:SS.f' a line: {exc}") from exc
    return FrameSource("kitti_raw", folder, paths=paths, times=times, intrinsics=intrinsics_from_projection(P),
                       intrinsics_source=f"{calib} (P_rect_02)")


def open_source(spec: str | os.PathLike, stride: int = 1, max_frames: int | None = None) -> FrameSource:
    """Open predict.py's `input`: an image, a folder of images (sorted by name), a glob, a text file listing
    images (one a line, relative to the file), a video (mp4 / avi / mkv / mov), or a KITTI odometry sequence
    or raw drive folder (their calibration gives the intrinsics)."""
    if spec is None or str(spec) == "":
        raise DatasetError("input is not set: give input=PATH (an image, folder, glob, list file or video)")
    if not (isinstance(stride, int) and stride >= 1):
        raise DatasetError(f"stride must be an integer >= 1, got {stride!r}")
    if max_frames is not None and not (isinstance(max_frames, int) and max_frames >= 1):
        raise DatasetError(f"max_frames must be an integer >= 1 or null, got {max_frames!r}")
    path = Path(spec).expanduser()
    source = _open(path, str(spec))
    source.stride, source.max_frames = stride, max_frames
    if source.paths is not None:  # one size for all, from the headers: an error now rather than mid-run
        used = source.paths[::stride][:max_frames]
        size = image_size(used[0])
        for p in used[1:]:
            if (other := image_size(p)) != size:
                raise DatasetError(f"image {p} is {other[1]}x{other[0]}, but the sequence's first frame ({used[0]}) is "
                                   f"{size[1]}x{size[0]}: one input holds one size")
    return source


def _open(path: Path, spec: str) -> FrameSource:
    if path.is_dir():
        source = _kitti_odometry(path) or _kitti_raw(path)
        if source is not None:
            return source
        paths = _sorted_images(path)
        if not paths:
            drives = sorted(p.name for p in path.glob("*_sync") if p.is_dir())
            hint = (f"; it looks like a KITTI raw date folder: give one of its drive folders, e.g. input={path / drives[0]}"
                    if drives else "")
            raise DatasetError(f"input folder {path} holds no images ({', '.join(IMAGE_EXTS)}){hint}")
        return FrameSource("images", path, paths=paths)
    if path.is_file():
        suffix = path.suffix.lower()
        if suffix in VIDEO_EXTS:
            import cv2

            capture = cv2.VideoCapture(str(path))
            if not capture.isOpened():
                raise DatasetError(f"video {path} cannot be opened (unreadable, truncated or not a video)")
            fps = capture.get(cv2.CAP_PROP_FPS)
            capture.release()
            return FrameSource("video", path, fps=fps if fps and math.isfinite(fps) and fps > 0 else None)
        if suffix in IMAGE_EXTS:
            image_size(path)  # a clear error now for a file that is not an image
            return FrameSource("image", path, paths=[path])
        if suffix == ".txt":
            return FrameSource("images", path, paths=_list_file(path))
        raise DatasetError(f"input {path}: unknown kind of file ({suffix or 'no extension'}); expected an image "
                           f"({', '.join(IMAGE_EXTS)}), a video ({', '.join(VIDEO_EXTS)}) or a .txt list of images")
    if any(c in spec for c in "*?["):
        paths = sorted(Path(p) for p in globlib.glob(os.path.expanduser(spec)) if Path(p).suffix.lower() in IMAGE_EXTS)
        if not paths:
            raise DatasetError(f"input glob {spec!r} matches no image")
        return FrameSource("images", Path(spec), paths=paths)
    raise DatasetError(f"input {path} does not exist")


def _list_file(path: Path) -> list[Path]:
    paths = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        p = Path(line).expanduser()
        p = p if p.is_absolute() else path.parent / p
        if not p.is_file():
            raise DatasetError(f"list file {path}, line {lineno}: image {p} does not exist")
        paths.append(p)
    if not paths:
        raise DatasetError(f"list file {path} names no image")
    return paths


def parse_intrinsics(value) -> tuple[np.ndarray, str] | None:
    """predict.py's `intrinsics`: None, a KITTI calib file (P2 or P_rect_02) or [fx, fy, cx, cy] at the input's
    native resolution -> (K (3, 3), where it came from)."""
    if value is None:
        return None
    if isinstance(value, (str, os.PathLike)):
        path = Path(value).expanduser()
        if not path.is_file():
            raise DatasetError(f"intrinsics file {path} does not exist (intrinsics= takes a KITTI calib file or [fx,fy,cx,cy])")
        data = read_calib_file(path)
        for key in CALIB_KEYS:
            if key in data:
                if data[key].size != 12:
                    raise DatasetError(f"calibration file {path}: {key} has {data[key].size} values, expected 12 (3x4)")
                return intrinsics_from_projection(data[key].reshape(3, 4)), f"{path} ({key})"
        raise DatasetError(f"calibration file {path} has none of {list(CALIB_KEYS)} (keys: {sorted(data)})")
    values = list(value) if isinstance(value, Sequence) or hasattr(value, "__iter__") else None
    try:
        numbers = [float(v) for v in values] if values is not None else None
    except (TypeError, ValueError):
        numbers = None
    if numbers is None or len(numbers) != 4 or not all(math.isfinite(v) for v in numbers):
        raise DatasetError(f"intrinsics must be a KITTI calib file or [fx, fy, cx, cy] (4 finite numbers, pixels at the "
                           f"input's native resolution), got {value!r}")
    fx, fy, cx, cy = numbers
    if fx <= 0 or fy <= 0:
        raise DatasetError(f"intrinsics [fx, fy, cx, cy] need fx, fy > 0 pixels, got {numbers}")
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), "intrinsics=[fx, fy, cx, cy]"


def check_intrinsics_fit(K: np.ndarray, size: tuple[int, int], source: str) -> None:
    """A DatasetError when the principal point of K lies outside images of size (H, W): K is for another size."""
    h, w = size
    cx, cy = K[0, 2], K[1, 2]
    if not (0 <= cx < w and 0 <= cy < h):
        raise DatasetError(f"intrinsics from {source} put the principal point at ({cx:.1f}, {cy:.1f}), outside the "
                           f"{w}x{h} input: they are for another image size (give them at the input's native resolution)")
