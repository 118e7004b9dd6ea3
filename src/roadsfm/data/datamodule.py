"""LightningDataModules for the three dataset families: KITTI raw drives, KITTI odometry sequences and
the synthetic road world (generated on first use, read through the odometry reader).

Constructor arguments are plain values (paths, sizes, flags) so that Hydra configs mirror them one to one.
"""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Sequence
from pathlib import Path

import lightning as L
from torch.utils.data import DataLoader

from .augment import JITTER_PROBABILITY
from .dataset import DEFAULT_FRAME_IDS, EpochSeededSampler, FrameTupleDataset, KittiOdometryDataset, KittiRawDataset, check_working_size
from .io import DatasetError
from .masks import MaskRule, check_policy
from .splits import read_split_file, split_file
from .synthetic.writer import check_generator_version

STAGES = ("train", "val", "test")


def ignore_stop_signals(worker_id: int) -> None:
    """A loader worker's init: SIGTERM and SIGUSR1 are the training process's to handle, not the worker's.

    A batch system (SLURM's scancel, systemd) signals every process of the job, the loader workers with
    the training process. A worker killed by it made PyTorch raise "DataLoader worker ... is killed by
    signal" in the training process, in the middle of writing the stop checkpoint. Ignoring them, the
    workers stay until the training process has written last.ckpt and shuts them down (or they see it
    gone, within 5 s); SIGINT (Ctrl-C) they already leave to it.
    """
    for signum in (signal.SIGTERM, getattr(signal, "SIGUSR1", None)):
        if signum is not None:
            signal.signal(signum, signal.SIG_IGN)


class _FramesDataModule(L.LightningDataModule):
    """Shared loader logic; subclasses say how to build the dataset of a stage (`_make_dataset`)."""

    def __init__(self, height: int = 192, width: int = 640, batch_size: int = 8, num_workers: int = 2,
                 frame_ids: Sequence[int] = DEFAULT_FRAME_IDS, frame_strides: Sequence[int] = (1,),
                 color_augment: bool = True, flip_augment: bool = True, jitter_p: float = JITTER_PROBABILITY,
                 missing_mask: str = "error", use_masks: bool = True,
                 mask_folder: str = "road_{cam}", mask_root: str | None = None, crop: Sequence[int] | None = None,
                 val_depth: bool = True, seed: int = 0, persistent_workers: bool = False,
                 pin_memory: bool = False, eval_batch_size: int | None = None,
                 test_frame_ids: Sequence[int] | None = None, vertical_labels: bool = False,
                 vehicle_masks: bool = False, vehicle_mask_folder: str = "vehicle_{cam}") -> None:
        super().__init__()
        check_working_size(int(height), int(width))  # fail at construction, before any data is touched
        self.height, self.width = int(height), int(width)
        self.batch_size = int(batch_size)
        self.eval_batch_size = int(eval_batch_size) if eval_batch_size else self.batch_size
        self.num_workers = int(num_workers)
        self.frame_ids = tuple(int(f) for f in frame_ids)
        self.frame_strides = tuple(int(f) for f in frame_strides)
        self.test_frame_ids = tuple(int(f) for f in test_frame_ids) if test_frame_ids is not None else self.frame_ids
        self.color_augment, self.flip_augment, self.jitter_p = bool(color_augment), bool(flip_augment), float(jitter_p)
        self.missing_mask = check_policy(missing_mask)
        self.use_masks = bool(use_masks)
        self.mask_rule = MaskRule(folder=mask_folder, root=str(mask_root) if mask_root else None)
        self.crop = tuple(crop) if crop is not None else None
        self.val_depth = bool(val_depth)
        self.seed = int(seed)
        self.persistent_workers = bool(persistent_workers) and self.num_workers > 0
        self.pin_memory = bool(pin_memory)
        self.vertical_labels = bool(vertical_labels)
        self.vehicle_rule = MaskRule(folder=vehicle_mask_folder, root=self.mask_rule.root) if vehicle_masks else None
        self.datasets: dict[str, FrameTupleDataset] = {}

    def _dataset_kwargs(self, stage: str) -> dict:
        train = stage == "train"
        return dict(frame_ids=self.test_frame_ids if stage == "test" else self.frame_ids,
                    frame_strides=self.frame_strides, train=train, color_augment=self.color_augment,  # the dataset keeps 1 for val / test
                    flip_augment=self.flip_augment, jitter_p=self.jitter_p,
                    load_depth=(not train) and self.val_depth, mask_rule=self.mask_rule,
                    missing_mask=self.missing_mask, use_masks=self.use_masks, crop=self.crop, seed=self.seed,
                    vertical_labels=self.vertical_labels and stage != "test",
                    vehicle_rule=self.vehicle_rule if stage != "test" else None)

    def _make_dataset(self, stage: str) -> FrameTupleDataset:
        raise NotImplementedError

    def dataset(self, stage: str) -> FrameTupleDataset:
        """The dataset of `stage` (train | val | test), built (and checked) on first use."""
        if stage not in STAGES:
            raise ValueError(f"stage must be one of {STAGES}, got {stage!r}")
        if stage not in self.datasets:
            self.datasets[stage] = self._make_dataset(stage)
        return self.datasets[stage]

    def setup(self, stage: str | None = None) -> None:
        # every split the Lightning stage needs is checked now, before the first step
        wanted = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), "predict": ("test",)}
        for s in wanted.get(stage, STAGES) if stage else STAGES:
            self.dataset(s)

    def _loader(self, stage: str) -> DataLoader:
        ds = self.dataset(stage)
        train = stage == "train"
        return DataLoader(ds, batch_size=self.batch_size if train else self.eval_batch_size,
                          sampler=EpochSeededSampler(len(ds), shuffle=train, seed=self.seed),
                          num_workers=self.num_workers, persistent_workers=self.persistent_workers,
                          pin_memory=self.pin_memory, drop_last=False,
                          worker_init_fn=ignore_stop_signals if self.num_workers > 0 else None)

    def train_dataloader(self) -> DataLoader:
        return self._loader("train")

    def val_dataloader(self) -> DataLoader:
        return self._loader("val")

    def test_dataloader(self) -> DataLoader:
        return self._loader("test")

    def predict_dataloader(self) -> DataLoader:
        return self._loader("test")


_COMMON_DOC = """
    Common arguments (all DataModules):
        height, width: working resolution (multiples of 32; default 192 x 640).
        batch_size: training batch size; eval_batch_size: val/test batch size (default batch_size).
        num_workers: DataLoader workers (0 = main process); persistent_workers, pin_memory: passed on.
        frame_ids: frame offsets, target first (default [0, -1, 1]).
        frame_strides: each training sample reads its frames at one of these strides x frame_ids (default
            [1]); [1, 2] also trains on pairs two frames apart (a wider range of motion per pair).
        test_frame_ids: frame offsets of the test split (default: frame_ids). Test lists that start at a
            sequence's first frame (odometry 09/10, the synthetic test sequence) need e.g. [0, 1] or [0].
        color_augment, flip_augment: training augmentations; jitter_p: colour jitter probability (0.5).
        missing_mask: `error` (every mask checked up front) | `skip_homography` (road_mask_valid False).
        use_masks: False reads no masks at all. mask_folder: template replacing the image folder
            (default `road_{cam}`: road_02 for raw, road_2 for odometry); mask_root: separate mask tree.
        crop: (left, top, right, bottom) native-pixel box cut before resizing, or None.
        val_depth: load GT depth for val/test (never for training).
        seed: order and augmentation are functions of (seed, epoch, index).
        vertical_labels: train and val samples carry the up direction of their vertical structures
            (`vertical_normal`, `vertical_valid`), the label of E_v; the configs set it from loss.vertical.
        vehicle_masks: train and val samples carry the frame's vehicle mask (`vehicle_mask`, `vehicle_mask_valid`:
            a segmenter's vehicle classes, every car), the input of E_c; the configs set it from
            loss.vehicle_contact. vehicle_mask_folder: its folder template (default `vehicle_{cam}`, under
            mask_root when that is set).
"""


class KittiRawDataModule(_FramesDataModule):
    __doc__ = """KITTI raw drives through Monodepth2 split files (depth training / Eigen evaluation).

    Args:
        root: KITTI raw root (holds `<date>/calib_cam_to_cam.txt` and `<date>/<drive>_sync/`).
        splits_dir: folder of split lists (`<splits_dir>/<split>/<stage>_files.txt`).
        split: training/validation split name (default `eigen_zhou`); test_split: default `eigen`.
        train_file, val_file, test_file: file names inside the split folders.
        image_ext: png | jpg | auto.
    """ + _COMMON_DOC

    def __init__(self, root: str | os.PathLike, splits_dir: str | os.PathLike, split: str = "eigen_zhou",
                 test_split: str = "eigen", train_file: str = "train_files.txt", val_file: str = "val_files.txt",
                 test_file: str = "test_files.txt", image_ext: str = "auto", **kwargs) -> None:
        super().__init__(**kwargs)
        self.root, self.splits_dir = Path(root), Path(splits_dir)
        self.files = {"train": (split, train_file), "val": (split, val_file), "test": (test_split, test_file)}
        self.image_ext = image_ext

    def _make_dataset(self, stage: str) -> FrameTupleDataset:
        entries = read_split_file(split_file(self.splits_dir, *self.files[stage]))
        return KittiRawDataset(self.root, entries, self.height, self.width, image_ext=self.image_ext,
                               **self._dataset_kwargs(stage))


class KittiOdometryDataModule(_FramesDataModule):
    __doc__ = """KITTI odometry sequences (and any tree in that layout) through odom split files
    (`<seq> <frame> <side>`).

    Args:
        root: odometry root (holds `sequences/NN/` and `poses/NN.txt`).
        splits_dir: folder of split lists; split: default `odom`.
        train_file, val_file, test_file: file names (default train_files.txt, val_files.txt,
            test_files_09.txt).
        camera: color (image_2/3) | gray (image_0/1).
    """ + _COMMON_DOC

    def __init__(self, root: str | os.PathLike, splits_dir: str | os.PathLike, split: str = "odom",
                 train_file: str = "train_files.txt", val_file: str = "val_files.txt",
                 test_file: str = "test_files_09.txt", camera: str = "color", **kwargs) -> None:
        super().__init__(**kwargs)
        self.root, self.splits_dir = Path(root), Path(splits_dir)
        self.split = split
        self.files = {"train": train_file, "val": val_file, "test": test_file}
        self.camera = camera

    def _make_dataset(self, stage: str) -> FrameTupleDataset:
        entries = read_split_file(split_file(self.splits_dir, self.split, self.files[stage]))
        return KittiOdometryDataset(self.root, entries, self.height, self.width, camera=self.camera,
                                    **self._dataset_kwargs(stage))


# where a synthetic world keeps its split lists, inside the world folder
SYNTHETIC_SPLIT = "synthetic_odom"
# The world splits a Trainer entry point reads (a cached world renders only these on first use: `python train.py`
# does not wait for the test sequence, which evaluate.py renders when it first needs it).
ENTRY_SPLITS = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), "predict": ("test",)}


def is_world(path: str | os.PathLike) -> bool:
    """A complete synthetic world folder (what the generator CLI writes, world.json last)."""
    path = Path(path)
    return (path / "world.json").is_file() and (path / "odometry" / "sequences").is_dir()


def missing_splits(world: Path, splits: Sequence[str]) -> list[str]:
    """The splits among `splits` whose frames the world folder has not rendered yet (world.json's
    `rendered_splits`; a world without that key, written whole or by hand, holds all it lists)."""
    rendered = json.loads((Path(world) / "world.json").read_text()).get("rendered_splits")
    return [] if rendered is None else [s for s in splits if s not in rendered]


def _plain_overrides(world) -> dict:
    """WorldConfig overrides as plain Python (Hydra hands a DictConfig; WorldConfig wants tuples)."""
    if world is None:
        return {}
    try:
        from omegaconf import DictConfig, OmegaConf

        if isinstance(world, DictConfig):
            world = OmegaConf.to_container(world, resolve=True)
    except ImportError:  # omegaconf comes with hydra; plain dicts need neither
        pass
    return {k: tuple(v) if isinstance(v, list) else v for k, v in dict(world).items()}


class SyntheticDataModule(_FramesDataModule):
    __doc__ = """The synthetic road world, in KITTI odometry layout, with exact GT (depth, poses, planes, masks).

    Args:
        root: a world folder the generator CLI wrote (read as is, never regenerated), or a cache folder in
            which `roadsfm.data.synthetic.ensure_world` generates (or finds) the world of the preset.
        preset: world preset name (`default`, `tiny`, ...); world: dict of WorldConfig overrides.
        generate: allow generation when root holds no world (False: a missing world is an error).
        train_file, val_file, test_file: split file names inside WORLD/splits/synthetic_odom/.
    """ + _COMMON_DOC

    def __init__(self, root: str | os.PathLike, preset: str = "default", world: dict | None = None,
                 generate: bool = True, train_file: str = "train_files.txt", val_file: str = "val_files.txt",
                 test_file: str = "test_files.txt", **kwargs) -> None:
        super().__init__(**kwargs)
        self.root = Path(root)
        self.preset = preset
        self.world_overrides = _plain_overrides(world)
        self.generate = bool(generate)
        self.files = {"train": train_file, "val": val_file, "test": test_file}
        self.world_dir: Path | None = None
        self.cached = False  # True: world_dir is ensure_world's cache, which renders missing splits on demand

    def world_config(self):
        from .synthetic import preset as make_preset

        cfg = make_preset(self.preset)
        return cfg.replace(**self.world_overrides) if self.world_overrides else cfg

    def prepare_data(self) -> None:
        # generation is done once, on rank 0, before setup (Lightning's contract for downloads), of the
        # splits the Trainer's entry point reads (all of training's without a Trainer)
        fn = getattr(getattr(getattr(self.trainer, "state", None), "fn", None), "value", None)
        self._resolve_world(ENTRY_SPLITS.get(fn, ENTRY_SPLITS["fit"]))

    def resolve_world(self, splits: Sequence[str] = ENTRY_SPLITS["fit"]) -> Path:
        """The world folder, found or generated on first call when allowed, with `splits` rendered: a world
        that lacks them (generated for training, which renders train and val only) gets them added."""
        return self._resolve_world(tuple(splits))

    def _resolve_world(self, splits: tuple[str, ...] = ()) -> Path:
        if self.world_dir is None and is_world(self.root):
            check_generator_version(self.root)
            self.world_dir = self.root
        if self.world_dir is not None and not self.cached:  # a world folder given as root
            missing = missing_splits(self.world_dir, splits)
            if missing and not self.generate:
                raise DatasetError(f"the synthetic world {self.world_dir} has not rendered its split(s) {missing} "
                                   "(it was first used for training) and generate=False: allow generation to render them")
            if missing:
                from .synthetic import complete_world

                complete_world(self.world_dir, splits)
            return self.world_dir
        if self.world_dir is None and not self.generate:
            raise DatasetError(f"no synthetic world at {self.root} (no world.json / odometry/sequences) and "
                               "generate=False; write one with `python -m roadsfm.data.synthetic --out DIR`")
        if self.world_dir is None or missing_splits(self.world_dir, splits):
            from .synthetic import ensure_world

            self.world_dir = Path(ensure_world(self.root, self.world_config(), splits=splits or ENTRY_SPLITS["fit"]))
            self.cached = True
        return self.world_dir

    def world_info(self) -> dict:
        """The world's world.json."""
        return json.loads((self._resolve_world() / "world.json").read_text())

    def _make_dataset(self, stage: str) -> FrameTupleDataset:
        world = self._resolve_world((stage,))
        entries = read_split_file(split_file(world / "splits", SYNTHETIC_SPLIT, self.files[stage]))
        return KittiOdometryDataset(world / "odometry", entries, self.height, self.width, camera="color",
                                    **self._dataset_kwargs(stage))
