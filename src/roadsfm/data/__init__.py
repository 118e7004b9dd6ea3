"""Data: checked file readers, KITTI raw / odometry readers, the synthetic world, road masks,
augmentation, frame-tuple datasets and the LightningDataModules.

Names are imported lazily, so that `import roadsfm.data.io` (e.g. by the synthetic generator) does not
pull in Lightning and torchvision.
"""

from importlib import import_module

_EXPORTS = {
    "ColorJitterParams": "augment", "apply_color_jitter": "augment", "draw_color_jitter": "augment",
    "KittiOdometryDataModule": "datamodule", "KittiRawDataModule": "datamodule", "SyntheticDataModule": "datamodule",
    "EpochSeededSampler": "dataset", "FrameTupleDataset": "dataset", "KittiOdometryDataset": "dataset",
    "KittiRawDataset": "dataset", "DatasetError": "io", "MissingFileError": "io", "MaskRule": "masks",
    "SplitEntry": "splits", "read_split_file": "splits",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
