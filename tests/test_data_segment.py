"""`python -m roadsfm.data.segment` with a tiny randomly initialised SegFormer saved into tmp_path."""

import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

transformers = pytest.importorskip("transformers")

from roadsfm.data.segment import SegmentError, load_segmenter, main, segment_tree  # noqa: E402

FIX = Path(__file__).parent / "fixtures" / "kitti"
DRIVE = "2011_09_26/2011_09_26_drive_unknown_sync"


@pytest.fixture(scope="module")
def tiny_segformer(tmp_path_factory) -> Path:
    from transformers import SegformerConfig, SegformerForSemanticSegmentation

    cfg = SegformerConfig(num_encoder_blocks=2, depths=[1, 1], sr_ratios=[2, 1], hidden_sizes=[8, 16],
                          patch_sizes=[7, 3], strides=[4, 2], num_attention_heads=[1, 1], mlp_ratios=[2, 2],
                          decoder_hidden_size=16, num_labels=19)
    path = tmp_path_factory.mktemp("models") / "tiny-segformer"
    SegformerForSemanticSegmentation(cfg).save_pretrained(path)
    return path


@pytest.fixture
def raw_tree(tmp_path) -> Path:
    root = tmp_path / "raw"
    src = FIX / "raw" / DRIVE / "image_02" / "data"
    dst = root / DRIVE / "image_02" / "data"
    dst.mkdir(parents=True)
    for f in sorted(src.iterdir()):
        os.symlink(f, dst / f.name)
    return root


def test_segment_command_writes_masks_of_the_image_size(raw_tree, tiny_segformer, capsys):
    rc = main(["--root", str(raw_tree), "--layout", "raw", "--model", str(tiny_segformer), "--batch-size", "2",
               "--inference-size", "96", "320", "--no-progress"])
    assert rc == 0
    masks = sorted((raw_tree / DRIVE / "road_02" / "data").iterdir())
    assert [m.name for m in masks] == ["0000000000.png", "0000000001.png", "0000000002.png"]
    for m in masks:
        arr = np.asarray(Image.open(m))
        assert arr.shape == (375, 1242) and arr.dtype == np.uint8
        assert set(np.unique(arr)) <= {0, 255}
    assert not list((raw_tree / DRIVE / "road_02" / "data").glob(".*"))  # no temporary files left
    assert "wrote 3 road masks" in capsys.readouterr().out


def test_segment_skips_existing_masks(raw_tree, tiny_segformer):
    first = segment_tree(raw_tree, "raw", str(tiny_segformer), inference_size=(64, 192), progress=False)
    stamp = (raw_tree / DRIVE / "road_02" / "data" / "0000000001.png").stat().st_mtime_ns
    again = segment_tree(raw_tree, "raw", str(tiny_segformer), inference_size=(64, 192), progress=False)
    assert (first.written, first.skipped) == (3, 0)
    assert (again.written, again.skipped, again.total) == (0, 3, 3)
    assert (raw_tree / DRIVE / "road_02" / "data" / "0000000001.png").stat().st_mtime_ns == stamp


def test_road_ids_pick_the_classes_counted_as_road(raw_tree, tiny_segformer):
    # all 19 classes as road: every pixel is road
    segment_tree(raw_tree, "raw", str(tiny_segformer), road_ids=list(range(19)), inference_size=(64, 192),
                 progress=False)
    arr = np.asarray(Image.open(raw_tree / DRIVE / "road_02" / "data" / "0000000000.png"))
    assert (arr == 255).all()


def test_vehicle_masks_go_where_the_vehicle_contact_term_reads_them(tmp_path, tiny_segformer, capsys):
    from roadsfm.data.segment import CITYSCAPES_VEHICLE_IDS, vehicle_ids_of

    img_dir = tmp_path / "odo" / "sequences" / "09" / "image_2"
    img_dir.mkdir(parents=True)
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (64, 160, 3), dtype=np.uint8)).save(img_dir / "000000.png")
    # every class a vehicle: every pixel is one
    assert main(["--root", str(tmp_path / "odo"), "--layout", "odometry", "--model", str(tiny_segformer), "--vehicles",
                 "--vehicle-ids", *map(str, range(19)), "--no-progress"]) == 0
    assert (np.asarray(Image.open(tmp_path / "odo/sequences/09/vehicle_2/000000.png")) == 255).all()
    assert not (tmp_path / "odo/sequences/09/road_2").exists() and "wrote 1 vehicle masks" in capsys.readouterr().out
    net, _, _ = load_segmenter(str(tiny_segformer))
    assert vehicle_ids_of(net) == list(CITYSCAPES_VEHICLE_IDS)  # its labels name no class: Cityscapes' ids
    net.config.id2label = {**net.config.id2label, 3: "car", 7: "bus"}
    assert vehicle_ids_of(net) == [3, 7] and vehicle_ids_of(net, [5]) == [5]


def test_odometry_layout_writes_road_2_beside_image_2(tmp_path, tiny_segformer):
    img_dir = tmp_path / "odo" / "sequences" / "09" / "image_2"
    img_dir.mkdir(parents=True)
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (64, 160, 3), dtype=np.uint8)).save(img_dir / "000000.png")
    report = segment_tree(tmp_path / "odo", "odometry", str(tiny_segformer), progress=False)
    assert report.written == 1
    assert np.asarray(Image.open(tmp_path / "odo/sequences/09/road_2/000000.png")).shape == (64, 160)


def test_missing_model_is_a_clear_error_naming_what_was_tried(tmp_path, capsys, raw_tree):
    missing = tmp_path / "no-such-model"
    with pytest.raises(SegmentError, match=r"no-such-model.*does not exist"):
        load_segmenter(str(missing))
    rc = main(["--root", str(raw_tree), "--layout", "raw", "--model", str(missing), "--no-progress"])
    assert rc == 2 and "cannot load the segmentation model" in capsys.readouterr().err


def test_offline_hub_name_fails_fast_naming_the_cache(tmp_path):
    with pytest.raises(SegmentError, match=r"hub name 'someone/not-a-model' in the local cache only"):
        load_segmenter("someone/not-a-model", offline=True)
