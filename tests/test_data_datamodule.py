"""The LightningDataModules: construction checks, stages, loaders with workers, the synthetic world."""

import json
import sys
import types
from pathlib import Path

import pytest
import torch

import roadsfm.data.synthetic.config  # noqa: F401  (in sys.modules: the tests that fake roadsfm.data.synthetic still read its version)
from roadsfm.data.datamodule import KittiOdometryDataModule, KittiRawDataModule, SyntheticDataModule, is_world
from roadsfm.data.io import DatasetError, MissingFileError, write_mask
from roadsfm.data.splits import SplitEntry, write_split_file
from test_data_dataset import DRIVE, FIX, RAW_NATIVE, link_tree, make_odometry_world, road_mask


def write_splits(splits_dir: Path, name: str, files: dict) -> Path:
    for fname, entries in files.items():
        write_split_file(splits_dir / name / fname, entries)
    return splits_dir


def make_world(root: Path, frames: int = 10) -> Path:
    """A world folder as the generator writes it: odometry/, splits/synthetic_odom/, world.json."""
    make_odometry_world(root / "odometry", frames=frames, sequences=(0, 1))
    write_splits(root / "splits", "synthetic_odom", {
        "train_files.txt": [SplitEntry("0", f, "l") for f in range(1, frames - 1)],
        "val_files.txt": [SplitEntry("1", f, "l") for f in range(1, 4)],
        "test_files.txt": [SplitEntry("1", f, "l") for f in range(1, frames - 1)],
    })
    (root / "world.json").write_text(json.dumps({"name": "handmade"}))
    return root


@pytest.fixture
def raw_setup(tmp_path):
    root = tmp_path / "raw"
    link_tree(FIX / "raw", root)
    for i in range(3):
        write_mask(root / DRIVE / "road_02" / "data" / f"{i:010d}.png", road_mask(*RAW_NATIVE))
    splits = write_splits(tmp_path / "splits", "mini", {
        "train_files.txt": [SplitEntry(DRIVE, 1, "l")] * 3,
        "val_files.txt": [SplitEntry(DRIVE, 1, "l")],
    })
    write_splits(splits, "mini_test", {"test_files.txt": [SplitEntry(DRIVE, 0, "l")]})  # frame 0 has the scan
    return root, splits


def test_raw_datamodule_stages_and_a_two_worker_train_loader(raw_setup):
    root, splits = raw_setup
    dm = KittiRawDataModule(root, splits, split="mini", test_split="mini_test", height=96, width=320,
                            batch_size=2, num_workers=2, frame_ids=[0, 1])
    dm.setup("fit")
    assert set(dm.datasets) == {"train", "val"}
    batches = list(dm.train_dataloader())
    assert [b["image"].shape for b in batches] == [(2, 2, 3, 96, 320), (1, 2, 3, 96, 320)]
    val = next(iter(dm.val_dataloader()))
    assert not val["flipped"].any() and torch.equal(val["image"], val["image_aug"])
    dm.setup("test")
    test = next(iter(dm.test_dataloader()))
    assert test["image"].shape == (1, 2, 3, 96, 320)
    assert bool(test["has_depth_gt"][0]) and int((test["depth_gt"] > 0).sum()) > 1000


def test_raw_datamodule_frame_ids_reach_the_test_split(raw_setup):
    root, splits = raw_setup
    dm = KittiRawDataModule(root, splits, split="mini", test_split="mini_test", height=96, width=320,
                            num_workers=0, frame_ids=[0, 1, 2])
    assert dm.dataset("test")[0]["image"].shape == (3, 3, 96, 320)


def test_datamodule_rejects_a_working_size_not_divisible_by_32_at_construction(raw_setup):
    root, splits = raw_setup
    with pytest.raises(DatasetError, match="multiples of 32"):
        KittiRawDataModule(root, splits, split="mini", height=192, width=620)


def test_datamodule_missing_split_file_is_reported_at_setup(raw_setup):
    root, splits = raw_setup
    dm = KittiRawDataModule(root, splits, split="eigen_zhou", num_workers=0)
    with pytest.raises(DatasetError, match=r"eigen_zhou/train_files\.txt.*monodepth2"):
        dm.setup("fit")


def test_datamodule_bad_split_fails_in_setup_not_in_a_worker(raw_setup):
    root, splits = raw_setup
    write_splits(splits, "bad", {"train_files.txt": [SplitEntry(DRIVE, 1, "l"), SplitEntry(DRIVE, 7, "l")],
                                 "val_files.txt": [SplitEntry(DRIVE, 1, "l")]})
    dm = KittiRawDataModule(root, splits, split="bad", num_workers=2)
    with pytest.raises(MissingFileError, match=r"split line '.* 7 l': target frame"):
        dm.setup("fit")


def test_odometry_datamodule_reads_gt(tmp_path):
    root = make_odometry_world(tmp_path / "odometry", frames=8)
    splits = write_splits(tmp_path / "splits", "odom", {
        "train_files.txt": [SplitEntry("0", f, "l") for f in range(1, 7)],
        "val_files.txt": [SplitEntry("0", 3, "l")], "test_files_09.txt": [SplitEntry("0", 4, "l")]})
    dm = KittiOdometryDataModule(root, splits, height=64, width=160, batch_size=4, num_workers=0)
    dm.setup("validate")
    b = next(iter(dm.val_dataloader()))
    assert b["has_pose_gt"].all() and b["has_plane_gt"].all() and b["has_depth_gt"].all()
    assert b["plane_gt"][0, 3].item() == pytest.approx(1.653, abs=1e-5)


def test_synthetic_datamodule_reads_a_written_world_without_generating(tmp_path, monkeypatch):
    world = make_world(tmp_path / "world")
    fake = types.ModuleType("roadsfm.data.synthetic")
    fake.ensure_world = lambda *a, **k: pytest.fail("a complete world must not be regenerated")
    monkeypatch.setitem(sys.modules, "roadsfm.data.synthetic", fake)
    dm = SyntheticDataModule(world, height=64, width=160, batch_size=4, num_workers=0)
    dm.prepare_data()
    dm.setup("fit")
    assert len(dm.dataset("train")) == 8 and len(dm.dataset("val")) == 3
    b = next(iter(dm.train_dataloader()))
    assert b["road_mask_valid"].all() and b["has_pose_gt"].all() and not b["has_depth_gt"].any()
    assert dm.world_info()["name"] == "handmade"


def test_frame_strides_reach_the_training_split_alone(tmp_path):
    dm = SyntheticDataModule(make_world(tmp_path / "world"), height=64, width=160, batch_size=8, num_workers=0,
                             frame_strides=[1, 2], test_frame_ids=[0, 1])
    dm.setup("fit")
    dm.setup("test")
    assert dm.dataset("train").frame_strides == (1, 2) and {(1,), (1, 2)} == set(dm.dataset("train").strides)
    assert all(dm.dataset(s).frame_strides == (1,) for s in ("val", "test"))
    strides = {int(dm.dataset("train")[(i, epoch)]["stride"]) for epoch in range(3) for i in range(8)}
    assert strides == {1, 2}


def test_synthetic_datamodule_generates_through_ensure_world(tmp_path, monkeypatch):
    calls, rendered = [], set()

    def ensure_world(root, config, splits):
        calls.append((Path(root), config, splits))
        rendered.update(splits)
        path = Path(root) / f"{config.name}-cafe1234"
        if not path.exists():
            make_world(path)
        meta = json.loads((path / "world.json").read_text())
        (path / "world.json").write_text(json.dumps({**meta, "rendered_splits": sorted(rendered)}))
        return path

    fake = types.ModuleType("roadsfm.data.synthetic")
    fake.ensure_world = ensure_world
    fake.preset = lambda name: types.SimpleNamespace(name=name, replace=lambda **kw: types.SimpleNamespace(name=name, **kw))
    monkeypatch.setitem(sys.modules, "roadsfm.data.synthetic", fake)
    dm = SyntheticDataModule(tmp_path / "cache", preset="tiny", world={"seed": 3}, height=64, width=160, num_workers=0)
    dm.prepare_data()  # without a Trainer: training's splits
    dm.setup("fit")
    assert [c[2] for c in calls] == [("train", "val")]
    dm.setup("test")  # the test split is asked for when the test dataset is built
    assert [c[2] for c in calls] == [("train", "val"), ("test",)]
    assert all(c[0] == tmp_path / "cache" and c[1].seed == 3 for c in calls)
    assert dm.world_dir == tmp_path / "cache" / "tiny-cafe1234" and is_world(dm.world_dir)
    assert len(dm.dataset("test")) == 8


def test_a_world_folder_first_used_for_training_gets_its_test_split_when_evaluated(tmp_path):
    from roadsfm.data.synthetic import generate_world, preset, rendered_splits

    world = generate_world(tmp_path / "w", preset("tiny").replace(train_frames=(4,), val_frames=(4,), test_frames=(5,)),
                           progress=False, splits=("train", "val"))
    with pytest.raises(DatasetError, match=r"not rendered its split\(s\) \['test'\].*generate=False"):
        SyntheticDataModule(world, generate=False, height=64, width=160, num_workers=0, test_frame_ids=[0]).setup("test")
    dm = SyntheticDataModule(world, height=64, width=160, num_workers=0, test_frame_ids=[0])
    dm.setup("test")
    assert rendered_splits(world) == ("train", "val", "test") and len(dm.dataset("test")) == 5


def test_synthetic_datamodule_without_a_world_and_no_generation(tmp_path):
    with pytest.raises(DatasetError, match="no synthetic world"):
        SyntheticDataModule(tmp_path / "empty", generate=False, height=64, width=160).prepare_data()


def test_lightning_sets_the_epoch_so_augmentation_changes_between_epochs(tmp_path):
    import lightning as L

    world = make_world(tmp_path / "world")
    dm = SyntheticDataModule(world, height=64, width=160, batch_size=4, num_workers=2, color_augment=False,
                             persistent_workers=True, seed=5)
    seen = []

    class Probe(L.LightningModule):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.zeros(1))

        def training_step(self, batch, _):
            seen.append((self.current_epoch, batch["index"].tolist(), batch["flipped"].tolist()))
            return (self.w * batch["image"].mean()).sum()

        def configure_optimizers(self):
            return torch.optim.SGD(self.parameters(), lr=0.0)

    L.Trainer(max_epochs=2, accelerator="cpu", logger=False, enable_checkpointing=False, enable_progress_bar=False,
              enable_model_summary=False, limit_val_batches=0, num_sanity_val_steps=0).fit(Probe(), datamodule=dm)
    by_epoch = {e: ([i for s in seen if s[0] == e for i in s[1]], [f for s in seen if s[0] == e for f in s[2]])
                for e in (0, 1)}
    assert sorted(by_epoch[0][0]) == sorted(by_epoch[1][0]) == list(range(8))
    assert by_epoch[0] != by_epoch[1]
    # and it is what the sampler promises for (seed 5, epoch 1)
    from roadsfm.data.dataset import EpochSeededSampler

    s = EpochSeededSampler(8, shuffle=True, seed=5)
    s.set_epoch(1)
    assert by_epoch[1][0] == [i for i, _ in s]


def test_synthetic_datamodule_on_the_tiny_preset_world(tiny_world):
    """`data=synthetic data.root=DIR` on a world the generator wrote (the session's `tiny` world)."""
    from roadsfm.data.synthetic import preset

    stamp = (tiny_world / "world.json").stat().st_mtime_ns
    dm = SyntheticDataModule(tiny_world, preset="tiny", height=64, width=160, batch_size=2, num_workers=0)
    dm.prepare_data()
    dm.setup("fit")
    assert dm.world_dir == tiny_world and (tiny_world / "world.json").stat().st_mtime_ns == stamp
    b = next(iter(dm.val_dataloader()))
    assert b["image"].shape == (2, 3, 3, 64, 160)
    assert b["has_depth_gt"].all() and b["has_pose_gt"].all() and b["has_plane_gt"].all()
    assert b["road_mask_valid"].all() and 0.05 < b["road_mask"].mean().item() < 0.8
    K = torch.as_tensor(preset("tiny").intrinsics(), dtype=torch.float32)
    torch.testing.assert_close(b["K"][0], K)  # native size = working size: K as rendered
    h = b["plane_gt"][:, 3]
    assert ((h > 1.5) & (h < 1.8)).all()  # 1.65 m +- suspension
    assert b["plane_gt"][:, 1].max().item() < -0.99  # normal about (0, -1, 0)
    d = b["depth_gt"][b["depth_gt"] > 0]
    assert d.numel() > 0.5 * b["depth_gt"][:, 0].numel() and d.min().item() > 1.0


def test_hydra_style_world_overrides_become_plain_tuples():
    from omegaconf import OmegaConf

    dm = SyntheticDataModule("unused", world=OmegaConf.create({"train_frames": [5, 6], "seed": 2}),
                             height=64, width=160)
    assert dm.world_overrides == {"train_frames": (5, 6), "seed": 2}


def test_test_frame_ids_let_a_whole_sequence_test_split_load(tiny_world):
    """The synthetic test list holds every frame 0..n-1 of its sequence: no frame has both neighbours."""
    dm = SyntheticDataModule(tiny_world, height=64, width=160, num_workers=0, frame_ids=[0, -1, 1])
    with pytest.raises(MissingFileError, match=r"'3 0 l': source frame -1"):
        dm.setup("test")
    dm = SyntheticDataModule(tiny_world, height=64, width=160, num_workers=0, frame_ids=[0, -1, 1],
                             test_frame_ids=[0])
    dm.setup("test")
    assert dm.dataset("test")[0]["image"].shape == (1, 3, 64, 160)


def test_raw_reader_lidar_depth_agrees_with_the_synthetic_dense_depth(tiny_world):
    """The synthetic raw drives read through the KITTI raw reader: velodyne projected at working size with
    the calib files (pixel-centre convention, offset 0) lands on the renderer's own depth map."""
    from roadsfm.data.io import read_depth_png

    dm = KittiRawDataModule(tiny_world / "raw", tiny_world / "splits", split="synthetic", test_split="synthetic",
                            height=64, width=160, num_workers=0, test_frame_ids=[0])
    s = dm.dataset("test")[3]
    entry = dm.dataset("test").entries[3]
    seq = int(entry.folder.split("_drive_")[1][:4]) - 1  # drive 0001 is odometry sequence 00
    dense = torch.from_numpy(read_depth_png(tiny_world / f"odometry/sequences/{seq:02d}/depth_2/{entry.frame:06d}.png"))
    both = (s["depth_gt"][0] > 0) & (dense > 0)
    ratio = s["depth_gt"][0][both] / dense[both]
    assert both.sum() > 2000 and bool(s["has_depth_gt"])
    assert ratio.median().item() == pytest.approx(1.0, abs=0.002)
    assert ((ratio - 1).abs() < 0.05).float().mean().item() > 0.9


def test_datamodule_and_datasets_pickle_for_spawned_processes(raw_setup):
    import pickle

    root, splits = raw_setup
    dm = KittiRawDataModule(root, splits, split="mini", test_split="mini_test", height=96, width=320,
                            num_workers=0, frame_ids=[0, 1])
    dm.setup("fit")
    dm.dataset("train")[0]  # caches filled
    clone = pickle.loads(pickle.dumps(dm))
    assert torch.equal(clone.dataset("val")[0]["image"], dm.dataset("val")[0]["image"])
