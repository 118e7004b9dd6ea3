"""export.py: one ONNX / TorchScript graph per network, equal to PyTorch on real KITTI frames."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from train_helpers import compose_config

from roadsfm.export import export, load_frames
from roadsfm.inference import Predictor

FRAMES = sorted((Path(__file__).parent / "fixtures" / "kitti" / "raw" / "2011_09_26" / "2011_09_26_drive_unknown_sync"
                 / "image_02" / "data").glob("*.png"))
# fp32 graphs against fp32 PyTorch: differences are rounding of reordered sums (depth up to 100 m)
TOLERANCE = 1e-3


def test_onnx_graphs_match_pytorch_with_a_dynamic_batch(trained_checkpoint, tmp_path, capsys):
    ort = pytest.importorskip("onnxruntime")
    cfg = compose_config("export", [f"ckpt_path={trained_checkpoint}", f"out={tmp_path}"], tmp_path)
    result = export(cfg)
    assert set(result["max_abs_diff"]) == {"depth", "pose", "ground"}
    assert all(diff < TOLERANCE for diff in result["max_abs_diff"].values())
    printed = capsys.readouterr().out
    assert all(f"{name}: {name}.onnx max abs diff" in printed for name in ("depth", "pose", "ground"))
    assert json.loads((tmp_path / "export.json").read_text())["max_abs_diff"] == result["max_abs_diff"]

    # three frames through graphs exported at batch 2: metric depth and T_{t->t-1} as the Predictor gives them
    predictor = Predictor.from_checkpoint(trained_checkpoint)
    frames = load_frames(FRAMES, predictor.size)
    depth, scale = ort.InferenceSession(str(tmp_path / "depth.onnx")).run(None, {"image": frames.numpy()})
    expected = predictor.infer(frames[1:], frames[:-1])
    assert depth.shape == (3, 1, 64, 160) and scale.shape == (3,)
    assert np.abs(depth[1:] * scale[1:, None, None, None] - expected["depth"].numpy()).max() < TOLERANCE
    (T,) = ort.InferenceSession(str(tmp_path / "pose.onnx")).run(
        None, {"image_prev": frames[:-1].numpy(), "image_curr": frames[1:].numpy()})
    assert np.abs(T - expected["s_T_t"].numpy()).max() < 1e-5
    normal, height = ort.InferenceSession(str(tmp_path / "ground.onnx")).run(None, {"image": frames.numpy()})
    assert np.linalg.norm(normal, axis=1) == pytest.approx(np.ones(3), abs=1e-6) and height.shape == (3,)


def test_torchscript_graphs_match_pytorch(trained_checkpoint, tmp_path):
    cfg = compose_config("export", [f"ckpt_path={trained_checkpoint}", f"out={tmp_path}", "format=torchscript"], tmp_path)
    result = export(cfg)
    assert sorted(Path(p).name for p in result["graphs"].values()) == ["depth.pt", "ground.pt", "pose.pt"]
    assert all(diff < TOLERANCE for diff in result["max_abs_diff"].values())
    pose = torch.jit.load(str(tmp_path / "pose.pt"))
    assert pose(torch.rand(1, 3, 64, 160), torch.rand(1, 3, 64, 160)).shape == (1, 4, 4)


def test_export_rejects_an_unknown_format_and_a_low_opset(trained_checkpoint, tmp_path):
    with pytest.raises(ValueError, match=r"format must be one of \('onnx', 'torchscript'\)"):
        export(compose_config("export", [f"ckpt_path={trained_checkpoint}", f"out={tmp_path}", "format=tflite"], tmp_path))
    with pytest.raises(ValueError, match="opset must be >= 17"):
        export(compose_config("export", [f"ckpt_path={trained_checkpoint}", f"out={tmp_path}", "opset=13"], tmp_path))


def test_a_ground_cnn_with_a_pooling_grid_exports_to_onnx_at_any_batch(tmp_path):
    """model.ground_net.pool_grid cuts the feature map into cells of a size fixed at export: the graph
    runs at another batch size and matches PyTorch (the trained checkpoint above has the paper's global pooling)."""
    ort = pytest.importorskip("onnxruntime")
    from roadsfm.inference import GroundGraph
    from roadsfm.models import GroundNet
    from roadsfm.models.resnet import fold_batchnorm

    torch.manual_seed(0)
    net = GroundNet(pool_grid=(1, 4))
    with torch.no_grad():
        net.head[-1].weight.normal_(std=0.1)  # off the prior, so that the cells matter
    graph = GroundGraph(fold_batchnorm(net.eval())).eval()
    path = tmp_path / "ground.onnx"
    with torch.no_grad():
        torch.onnx.export(graph, (torch.rand(2, 3, 64, 160),), str(path), input_names=["image"],
                          output_names=["normal", "height"], dynamic_axes={n: {0: "batch"} for n in ("image", "normal", "height")},
                          opset_version=17, dynamo=False)
        image = torch.rand(3, 3, 64, 160)
        normal, height = graph(image)
    got_normal, got_height = ort.InferenceSession(str(path)).run(None, {"image": image.numpy()})
    assert np.abs(got_normal - normal.numpy()).max() < 1e-5 and np.abs(got_height - height.numpy()).max() < 1e-5
    assert normal[:, 0].abs().max() > 1e-4  # the roll the grid head gives is not the prior's 0
