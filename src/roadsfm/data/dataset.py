"""Frame-tuple datasets over KITTI raw drives and odometry-layout sequences (KITTI odometry and the
synthetic world), yielding the sample dict of docs/DESIGN.md.

Everything that can be checked without decoding images is checked in the constructor (working size,
frame ids, every image a split line needs and its neighbours, calibration, masks), so that a bad split
fails before training starts; what is left (decoding, sizes) fails at load time naming the file.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator, Sequence
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import Dataset, Sampler

from ..geometry.camera import crop_intrinsics, flip_intrinsics, resize_intrinsics
from ..geometry.pose import relative_transform
from ..geometry.verticals import vertical_normal
from .augment import JITTER_PROBABILITY, apply_color_jitter, draw_color_jitter
from .io import DatasetError, MissingFileError, read_depth_png, read_image, read_mask, read_velodyne, require_file
from .kitti.depth import project_velodyne, scaled_projection
from .kitti.odometry import KittiOdometryLayout
from .kitti.raw import KittiRawLayout
from .masks import MaskRule, check_policy
from .splits import SplitEntry

log = logging.getLogger(__name__)

# Depth-CNN encoders downsample 5 times (ResNet-18): the working size must be a multiple of 2^5.
SIZE_MULTIPLE = 32
DEFAULT_FRAME_IDS = (0, -1, 1)
# probability of a horizontal flip of a training sample (Monodepth2)
FLIP_PROBABILITY = 0.5
# x -> -x: mirroring a sample mirrors the 3D world, so poses conjugate by it and the normal's x flips
_MIRROR = np.diag([-1.0, 1.0, 1.0, 1.0])


def check_working_size(height: int, width: int) -> None:
    """Raise DatasetError unless both are positive multiples of SIZE_MULTIPLE."""
    if height <= 0 or width <= 0 or height % SIZE_MULTIPLE or width % SIZE_MULTIPLE:
        raise DatasetError(f"working size {width}x{height} (WxH) must be positive multiples of {SIZE_MULTIPLE} "
                           f"(the encoder downsamples by {SIZE_MULTIPLE}); e.g. 640x192")


def sample_rng(seed: int, epoch: int, index: int) -> np.random.Generator:
    """The random stream of one sample in one epoch: independent of workers and of loading order."""
    return np.random.default_rng([int(seed), int(epoch), int(index)])


def resize_nearest(x: np.ndarray, size: tuple[int, int]) -> torch.Tensor:
    """(H0, W0) array -> (1, H, W) float32 tensor by nearest neighbour at pixel centres (no mixing of values)."""
    t = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))[None, None]
    if tuple(t.shape[-2:]) != tuple(size):
        t = F.interpolate(t, size=size, mode="nearest-exact")
    return t[0]


class FrameTupleDataset(Dataset):
    """Target frame plus source frames at offsets `frame_ids` from split entries, over a layout.

    Args:
        layout: a KittiRawLayout or KittiOdometryLayout.
        entries: split entries (target frames).
        height, width: working resolution, multiples of 32.
        frame_ids: offsets of the frames, target first (default (0, -1, 1)).
        frame_strides: training samples draw one of these strides each and read the frames at
            stride x frame_ids (default (1,): the frames as listed). (1, 2) also trains on pairs two frames
            apart, which doubles the motion a pair spans; an entry whose strided frames (or poses) are
            missing draws from the strides it has. Evaluation samples use stride 1.
        train: training sample: random flip / colour jitter as enabled, no GT depth loaded.
        color_augment, flip_augment: enable the two augmentations (training only).
        jitter_p: probability of the colour jitter.
        load_depth: load GT depth (default: not train). Never in training (it would cost a per-sample
            depth projection / resize for nothing).
        mask_rule: where road masks live; missing_mask: `error` (checked up front) or `skip_homography`
            (road_mask zero and road_mask_valid False for frames without a mask).
        use_masks: False: no masks read at all (road_mask_valid False everywhere).
        crop: (left, top, right, bottom) box in native pixels cut before resizing, or None.
        seed: seeds the per-sample random stream (seed, epoch, index).
        vertical_labels: add `vertical_normal` (3,) and `vertical_valid`: the up direction the target
            frame's vertical structures give (geometry.verticals, at native resolution, outside the road
            mask), the label of the Ground-CNN's E_v (losses.vertical); about 20 ms a 640x192 frame.
        depth_offset: pixel offset for raw velodyne projection at working size (0: the project's pixel
            convention; the Eigen export's 1 is for native-size evaluation GT, see kitti.depth).
        vehicle_rule: where the frames' vehicle masks live (a segmenter's vehicle classes: every car, parked
            or moving; the synthetic world's `vehicle_2`), the input of E_c (losses.vehicle_contact); None:
            not read. Adds `vehicle_mask` (1, H, W) and `vehicle_mask_valid`; a missing one is handled by
            `missing_mask` as a road mask is (`skip_homography`: vehicle_mask_valid False).
    """

    def __init__(self, layout: KittiRawLayout | KittiOdometryLayout, entries: Sequence[SplitEntry], height: int,
                 width: int, frame_ids: Sequence[int] = DEFAULT_FRAME_IDS, frame_strides: Sequence[int] = (1,),
                 train: bool = False,
                 color_augment: bool = True, flip_augment: bool = True, jitter_p: float = JITTER_PROBABILITY,
                 load_depth: bool | None = None, mask_rule: MaskRule | None = None, missing_mask: str = "error",
                 use_masks: bool = True, crop: Sequence[int] | None = None, seed: int = 0,
                 depth_offset: int = 0, vertical_labels: bool = False, vehicle_rule: MaskRule | None = None) -> None:
        check_working_size(height, width)
        frame_ids = tuple(int(f) for f in frame_ids)
        if not frame_ids or frame_ids[0] != 0 or len(set(frame_ids)) != len(frame_ids):
            raise ValueError(f"frame_ids must start with 0 (the target) and not repeat, got {frame_ids}")
        strides = tuple(sorted({int(s) for s in frame_strides}))
        if not strides or strides[0] != 1:
            raise ValueError(f"frame_strides must be positive integers and include 1, got {list(frame_strides)}")
        if not entries:
            raise DatasetError("the split holds no samples")
        if crop is not None:
            crop = tuple(int(c) for c in crop)
            if len(crop) != 4 or crop[0] < 0 or crop[1] < 0 or crop[2] <= crop[0] or crop[3] <= crop[1]:
                raise ValueError(f"crop must be (left, top, right, bottom) with right > left, bottom > top, got {crop}")
        self.layout = layout
        self.entries = list(entries)
        self.size = (int(height), int(width))
        self.frame_ids = frame_ids
        self.train = bool(train)
        self.frame_strides = strides if self.train else (1,)
        self.color_augment = bool(color_augment) and self.train
        self.flip_augment = bool(flip_augment) and self.train
        self.jitter_p = float(jitter_p)
        self.load_depth = (not self.train) if load_depth is None else bool(load_depth)
        if self.load_depth and self.train:
            raise ValueError("GT depth is not loaded for training samples (DESIGN.md: val/test only)")
        self.mask_rule = mask_rule or MaskRule()
        self.missing_mask = check_policy(missing_mask)
        self.use_masks = bool(use_masks)
        self.crop = crop
        self.seed = int(seed)
        self.depth_offset = int(depth_offset)
        self.vertical_labels = bool(vertical_labels)
        self.vehicle_rule = vehicle_rule
        self._vertical_cache: dict[int, tuple[np.ndarray, bool]] = {}
        self.epoch = 0
        self._check_inputs()

    # ---------------------------------------------------------------- up-front checks
    def _check_inputs(self) -> None:
        index = self.layout.index
        missing: list[str] = []
        for folder in sorted({e.folder for e in self.entries}):
            for path in self.layout.calib_files(folder):
                require_file(path, "calibration file")
        for e in self.entries:
            for fid, frame, path in self._missing_frames(e, self.frame_ids):
                role = "target frame" if fid == 0 else f"source frame {fid:+d}"
                missing.append(f"  split line '{e}': {role} "
                               f"{path if path is not None else f'(index {frame} < 0)'} does not exist")
        if missing:
            raise MissingFileError(f"{len(missing)} image(s) needed by the split are missing, e.g.:\n"
                                   + "\n".join(missing[:10]))
        # calibration is parsed now, once per folder and side, so that a file without P2 fails here
        for folder, side in sorted({(e.folder, e.side) for e in self.entries}):
            self.layout.intrinsics(folder, side)

        self.has_mask = np.zeros(len(self.entries), dtype=bool)
        if self.use_masks:
            for i, e in enumerate(self.entries):
                self.has_mask[i] = index.exists(self._mask_path(e))
            if self.missing_mask == "error" and not self.has_mask.all():
                bad = [str(self._mask_path(self.entries[i])) for i in np.flatnonzero(~self.has_mask)[:5]]
                raise MissingFileError(
                    f"{(~self.has_mask).sum()} of {len(self.entries)} road masks are missing, e.g. {bad}. Write them "
                    "with `python -m roadsfm.data.segment`, point the mask rule at them, or set "
                    "missing_mask=skip_homography to train those frames without the homography loss.")
            if not self.has_mask.all():
                log.warning("%d of %d frames have no road mask: homography loss off for them",
                            (~self.has_mask).sum(), len(self.entries))

        self.has_vehicle_mask = np.zeros(len(self.entries), dtype=bool)
        if self.vehicle_rule is not None:
            for i, e in enumerate(self.entries):
                self.has_vehicle_mask[i] = index.exists(self._mask_path(e, self.vehicle_rule))
            if self.missing_mask == "error" and not self.has_vehicle_mask.all():
                bad = [str(self._mask_path(self.entries[i], self.vehicle_rule)) for i in np.flatnonzero(~self.has_vehicle_mask)[:5]]
                raise MissingFileError(
                    f"{(~self.has_vehicle_mask).sum()} of {len(self.entries)} vehicle masks are missing, e.g. {bad}. "
                    "loss.vehicle_contact > 0 reads them: write them with `python -m roadsfm.data.segment --vehicles`, "
                    "regenerate a synthetic world written before generator version 4 (which has none), or set "
                    "loss.vehicle_contact=0.")
            if not self.has_vehicle_mask.all():
                log.warning("%d of %d frames have no vehicle mask: the vehicle contact term is off for them",
                            (~self.has_vehicle_mask).sum(), len(self.entries))

        self.has_depth = np.zeros(len(self.entries), dtype=bool)
        if self.load_depth:
            for i, e in enumerate(self.entries):
                self.has_depth[i] = index.exists(self.layout.depth_path(e.folder, e.frame, e.side))
            if not self.has_depth.all():
                log.warning("%d of %d frames have no GT depth file (has_depth_gt False for them)",
                            (~self.has_depth).sum(), len(self.entries))

        self.has_pose = np.zeros(len(self.entries), dtype=bool)
        self.has_plane = np.zeros(len(self.entries), dtype=bool)
        for i, e in enumerate(self.entries):
            poses = self.layout.poses(e.folder, e.side)
            if poses is not None:
                last = e.frame + max(self.frame_ids)
                if last >= len(poses):
                    raise DatasetError(f"pose file {self.layout.pose_path(e.folder)} has {len(poses)} poses, but "
                                       f"split line '{e}' needs frame {last}")
                self.has_pose[i] = True
            planes = self.layout.planes(e.folder, e.side)
            if planes is not None:
                if e.frame >= len(planes):
                    raise DatasetError(f"plane file {self.layout.plane_path(e.folder, e.side)} has {len(planes)} "
                                       f"lines, but split line '{e}' needs frame {e.frame}")
                self.has_plane[i] = True
        self.strides = [self._available_strides(e) for e in self.entries]

    def _available_strides(self, e: SplitEntry) -> tuple[int, ...]:
        """The strides of `frame_strides` whose frames (and poses, where the layout has them) exist for `e`;
        stride 1 was checked above."""
        if len(self.frame_strides) == 1:
            return (1,)
        poses = self.layout.poses(e.folder, e.side)
        return (1,) + tuple(s for s in self.frame_strides[1:]
                            if (poses is None or e.frame + s * max(self.frame_ids) < len(poses))
                            and not self._missing_frames(e, [s * f for f in self.frame_ids]))

    def _missing_frames(self, e: SplitEntry, offsets: Sequence[int]) -> list[tuple[int, int, Path | None]]:
        """(offset, frame, path or None below frame 0) of each frame of `e` at `offsets` whose image does not exist."""
        missing = []
        for fid in offsets:
            frame = e.frame + fid
            path = self.layout.image_path(e.folder, frame, e.side) if frame >= 0 else None
            if path is None or not self.layout.index.exists(path):
                missing.append((fid, frame, path))
        return missing

    def _mask_path(self, e: SplitEntry, rule: MaskRule | None = None) -> Path:
        """The road mask of `e` (or the mask `rule` places)."""
        return (rule or self.mask_rule).mask_path(self.layout.image_path(e.folder, e.frame, e.side), self.layout.root)

    def _read_mask(self, path: Path, kind: str, image: Path, native: tuple[int, int],
                   box: tuple[int, int, int, int]) -> np.ndarray:
        """A mask (h, w) uint8 of the cropped native frame, checked against its image's size."""
        m = read_mask(path)
        if m.shape != native:
            raise DatasetError(f"{kind} mask {path} is {m.shape[1]}x{m.shape[0]}, but its image {image} is "
                               f"{native[1]}x{native[0]}")
        left, top, right, bottom = box
        return m[top:bottom, left:right]

    # ---------------------------------------------------------------- loading
    def __len__(self) -> int:
        return len(self.entries)

    def set_epoch(self, epoch: int) -> None:
        """Epoch used for integer keys (samplers in this module pass (index, epoch) instead)."""
        self.epoch = int(epoch)

    def _crop_box(self, native: tuple[int, int], path: Path) -> tuple[int, int, int, int]:
        h0, w0 = native
        if self.crop is None:
            return 0, 0, w0, h0
        left, top, right, bottom = self.crop
        if right > w0 or bottom > h0:
            raise DatasetError(f"crop {self.crop} does not fit image {path} of size {w0}x{h0}")
        return self.crop

    def _load_depth(self, e: SplitEntry, native: tuple[int, int], box: tuple[int, int, int, int]) -> torch.Tensor:
        left, top, right, bottom = box
        cropped = (bottom - top, right - left)
        if isinstance(self.layout, KittiRawLayout):
            # straight into the working resolution through the scaled K: no resize of a sparse map
            P = scaled_projection(self.layout.calib(e.folder, e.side), cropped, self.size, (left, top))
            depth = project_velodyne(read_velodyne(self.layout.velodyne_path(e.folder, e.frame)), P, self.size,
                                     self.depth_offset)
            return torch.from_numpy(depth)[None]
        path = self.layout.depth_path(e.folder, e.frame, e.side)
        depth = read_depth_png(path)
        if depth.shape != native:
            raise DatasetError(f"depth PNG {path} is {depth.shape[1]}x{depth.shape[0]}, image is {native[1]}x{native[0]}")
        return resize_nearest(depth[top:bottom, left:right], self.size)

    def _vertical_label(self, index: int, image: np.ndarray, box: tuple[int, int, int, int],
                        road: np.ndarray | None) -> tuple[np.ndarray, bool]:
        """E_v's label of sample `index` in its unflipped camera: (up direction (3,), valid), from the cropped
        native image (h, w, 3) uint8. At native resolution, since at half of 640x192 the estimate's error
        doubles (BENCHMARKS.md, issue 9); kept per worker, as it does not change between epochs."""
        if index not in self._vertical_cache:
            e = self.entries[index]
            K = crop_intrinsics(self.layout.intrinsics(e.folder, e.side), box[0], box[1])
            up = vertical_normal(cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY), K, road)
            self._vertical_cache[index] = (up.normal, up.valid)
        normal, valid = self._vertical_cache[index]
        return normal.copy(), valid

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, torch.Tensor]:
        index, epoch = (key if isinstance(key, tuple) else (key, self.epoch))
        index = int(index)
        if not 0 <= index < len(self.entries):
            raise IndexError(f"index {index} out of range for {len(self.entries)} samples")
        e = self.entries[index]
        rng = sample_rng(self.seed, epoch, index)
        flip = self.flip_augment and rng.random() < FLIP_PROBABILITY
        jitter = draw_color_jitter(rng, self.jitter_p) if self.color_augment else None
        strides = self.strides[index]  # drawn last, so that the default (1,) leaves the stream as it was
        stride = strides[int(rng.integers(len(strides)))] if len(strides) > 1 else 1
        offsets = [stride * f for f in self.frame_ids]

        paths = [self.layout.image_path(e.folder, e.frame + f, e.side) for f in offsets]
        frames = [read_image(p) for p in paths]
        native = frames[0].shape[:2]
        expected = self.layout.native_size(e.folder, e.side)
        if expected is not None and tuple(native) != tuple(expected):
            # K comes from the calibration of images of that size; a resized copy would get a wrong K
            raise DatasetError(f"image {paths[0]} is {native[1]}x{native[0]}, but its calibration is for "
                               f"{expected[1]}x{expected[0]} images (S_rect)")
        for p, fr in zip(paths[1:], frames[1:]):
            if fr.shape[:2] != native:
                raise DatasetError(f"image {p} is {fr.shape[1]}x{fr.shape[0]}, but the target {paths[0]} is "
                                   f"{native[1]}x{native[0]}")
        left, top, right, bottom = box = self._crop_box(native, paths[0])
        stack = np.stack([fr[top:bottom, left:right] for fr in frames])  # (F, h, w, 3)
        images = torch.from_numpy(stack).permute(0, 3, 1, 2).float().div_(255.0)
        if tuple(images.shape[-2:]) != self.size:
            images = F.interpolate(images, size=self.size, mode="bilinear", align_corners=False, antialias=True)
            images = images.clamp_(0.0, 1.0)
        K = resize_intrinsics(crop_intrinsics(self.layout.intrinsics(e.folder, e.side), left, top),
                              (bottom - top, right - left), self.size)

        mask = torch.zeros(1, *self.size)
        mask_valid = False
        native_mask = None
        if self.use_masks and self.has_mask[index]:
            m = self._read_mask(self._mask_path(e), "road", paths[0], native, box)
            native_mask = m > 0
            mask = resize_nearest(m, self.size)
            mask_valid = True
        vehicle = torch.zeros(1, *self.size)
        if self.vehicle_rule is not None and self.has_vehicle_mask[index]:
            vehicle = resize_nearest(self._read_mask(self._mask_path(e, self.vehicle_rule), "vehicle", paths[0], native, box),
                                     self.size)
        if self.vertical_labels:
            vertical, vertical_valid = self._vertical_label(index, stack[0], box, native_mask)

        depth = torch.zeros(1, *self.size)
        if self.load_depth and self.has_depth[index]:
            depth = self._load_depth(e, native, box)

        pose = np.tile(np.eye(4), (len(self.frame_ids), 1, 1))
        if self.has_pose[index]:
            poses = self.layout.poses(e.folder, e.side)
            pose = np.stack([relative_transform(poses[e.frame], poses[e.frame + f]) for f in offsets])
        plane = np.zeros(4)
        if self.has_plane[index]:
            plane = self.layout.planes(e.folder, e.side)[e.frame].copy()

        if flip:
            images, mask, depth, vehicle = images.flip(-1), mask.flip(-1), depth.flip(-1), vehicle.flip(-1)
            K = flip_intrinsics(K, self.size[1])
            pose = _MIRROR @ pose @ _MIRROR
            plane[0] = -plane[0]
            if self.vertical_labels:
                vertical[0] = -vertical[0]

        K = torch.as_tensor(K, dtype=torch.float64)
        sample = {
            "image": images,
            "image_aug": apply_color_jitter(images, jitter),
            "K": K.float(),
            "inv_K": torch.linalg.inv(K).float(),
            "road_mask": mask.float(),
            "road_mask_valid": torch.tensor(mask_valid),
            "depth_gt": depth.float(),
            "pose_gt": torch.from_numpy(pose).float(),
            "plane_gt": torch.from_numpy(plane).float(),
            "has_depth_gt": torch.tensor(bool(self.load_depth and self.has_depth[index])),
            "has_pose_gt": torch.tensor(bool(self.has_pose[index])),
            "has_plane_gt": torch.tensor(bool(self.has_plane[index])),
            "index": torch.tensor(index, dtype=torch.int64),
            "flipped": torch.tensor(bool(flip)),
            "stride": torch.tensor(stride, dtype=torch.int64),
        }
        if self.vehicle_rule is not None:
            sample["vehicle_mask"] = (vehicle > 0).float()
            sample["vehicle_mask_valid"] = torch.tensor(bool(self.has_vehicle_mask[index]))
        if self.vertical_labels:
            sample["vertical_normal"] = torch.from_numpy(vertical).float()
            sample["vertical_valid"] = torch.tensor(bool(vertical_valid))
        return sample


class KittiRawDataset(FrameTupleDataset):
    """KITTI raw drives (`root/<date>/<drive>_sync/image_0{2,3}/data`); GT depth from velodyne.
    image_ext: png | jpg | auto; other arguments as FrameTupleDataset."""

    def __init__(self, root: str | os.PathLike, entries: Sequence[SplitEntry], height: int, width: int,
                 image_ext: str = "auto", **kwargs) -> None:
        super().__init__(KittiRawLayout(root, image_ext=image_ext), entries, height, width, **kwargs)


class KittiOdometryDataset(FrameTupleDataset):
    """KITTI odometry layout (`root/sequences/NN/image_C`, `root/poses/NN.txt`), also the synthetic world's;
    GT depth from depth_C PNGs, planes from planes_C.txt. camera: color | gray; other arguments as
    FrameTupleDataset."""

    def __init__(self, root: str | os.PathLike, entries: Sequence[SplitEntry], height: int, width: int,
                 camera: str = "color", **kwargs) -> None:
        super().__init__(KittiOdometryLayout(root, camera=camera), entries, height, width, **kwargs)


class EpochSeededSampler(Sampler):
    """Yields (index, epoch) keys, shuffled (or not) by a generator seeded from (seed, epoch), so that the
    order and each sample's augmentation depend only on (seed, epoch, index), not on workers.

    The epoch is set by Lightning through set_epoch; without it (e.g. under a distributed wrapper) each
    new iteration advances it by one.
    """

    def __init__(self, length: int, shuffle: bool, seed: int = 0) -> None:
        self.length, self.shuffle, self.seed = int(length), bool(shuffle), int(seed)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.length

    def __iter__(self) -> Iterator[tuple[int, int]]:
        epoch = self.epoch
        self.epoch = epoch + 1
        if self.shuffle:
            order = np.random.default_rng([self.seed, epoch, 0x5EED]).permutation(self.length)
        else:
            order = np.arange(self.length)
        return iter([(int(i), epoch) for i in order])
