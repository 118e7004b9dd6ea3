"""Checkpoints carry what their model needs: evaluate.py, diagnose and the Predictor take it from there."""

from __future__ import annotations

import logging
import shlex

import pytest
import torch
from train_helpers import compose_config, tiny_overrides

from roadsfm.evaluation.runner import evaluate
from roadsfm.inference import DepthGraph, ModelSpec
from roadsfm.training import evaluate_command

FAST_EVAL = ["data.num_workers=0", "progress=false", "evaluations=[ground]", "max_frames=4"]


def test_a_checkpoint_records_resolution_camera_height_frames_prior_and_camera(trained_checkpoint):
    spec = ModelSpec.from_checkpoint(torch.load(trained_checkpoint, weights_only=True), trained_checkpoint)
    assert spec.size == (64, 160) and spec.camera_height == 1.65 and spec.frame_ids == (0, -1, 1)
    assert spec.normal_prior == (0.0, -1.0, 0.0)
    # the tiny world's camera at the working resolution: fx = 0.58 W, principal point at the centre
    assert spec.K[0][0] == pytest.approx(0.58 * 160, rel=1e-5) and spec.K[0][2] == pytest.approx(79.5)


def test_the_printed_evaluate_command_evaluates_at_the_checkpoints_resolution(tiny_world, trained_checkpoint, tmp_path):
    train_cfg = compose_config("train", tiny_overrides(tiny_world), tmp_path / "train")
    command = evaluate_command(train_cfg, trained_checkpoint)
    words = shlex.split(command)
    assert words[:2] == ["python", "evaluate.py"] and f"ckpt_path={trained_checkpoint.resolve()}" in words
    assert f"data.root={tiny_world.resolve()}" in words and not any("height" in w or "width" in w for w in words)
    cfg = compose_config("eval", words[2:] + FAST_EVAL, tmp_path / "eval")
    assert (cfg.data.height, cfg.data.width) == (192, 640)  # the eval config's own default
    metrics = evaluate(cfg)
    assert (cfg.data.height, cfg.data.width) == (64, 160)  # taken from the checkpoint
    assert metrics["ground"]["frames"] > 0


def test_an_override_that_contradicts_the_checkpoint_is_logged_and_used(tiny_world, trained_checkpoint, tmp_path, caplog):
    overrides = [f"ckpt_path={trained_checkpoint}", f"data.root={tiny_world}", "data.height=96", "data.width=320",
                 "camera_height=1.5", *FAST_EVAL]
    with caplog.at_level(logging.WARNING, logger="roadsfm.inference"):
        evaluate(compose_config("eval", overrides, tmp_path))
    assert "the evaluate command line sets height=96, but the checkpoint's model was trained with 64" in caplog.text
    assert "sets width=320" in caplog.text and "sets camera_height=1.5" in caplog.text


def test_evaluate_runs_the_networks_in_bf16_when_asked(tiny_world, trained_checkpoint, tmp_path, monkeypatch):
    seen = []
    forward = DepthGraph.forward

    def spy(self, image):
        seen.append((image.device.type, torch.is_autocast_enabled("cpu"), torch.get_autocast_dtype("cpu")))
        return forward(self, image)

    monkeypatch.setattr(DepthGraph, "forward", spy)
    overrides = [f"ckpt_path={trained_checkpoint}", f"data.root={tiny_world}", "precision=bf16", "device=cpu", *FAST_EVAL]
    evaluate(compose_config("eval", overrides, tmp_path))
    assert seen and all(s == ("cpu", True, torch.bfloat16) for s in seen)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the error on a machine without a GPU")
def test_evaluate_on_cuda_without_a_gpu_is_a_clear_error(tiny_world, trained_checkpoint, tmp_path):
    overrides = [f"ckpt_path={trained_checkpoint}", f"data.root={tiny_world}", "device=cuda", *FAST_EVAL]
    with pytest.raises(ValueError, match="device=cuda was asked for, but torch sees no CUDA device"):
        evaluate(compose_config("eval", overrides, tmp_path))


def test_diagnose_reads_the_data_at_the_checkpoints_resolution(tiny_world, trained_checkpoint, monkeypatch):
    from roadsfm.evaluation import diagnose

    class Seen(Exception):
        pass

    def record(model, batches, *args, **kwargs):
        raise Seen(tuple(next(iter(batches))["image"].shape))

    monkeypatch.setattr(diagnose, "plane_diagnosis", record)
    with pytest.raises(Seen) as seen:
        diagnose.main(["plane", str(trained_checkpoint), f"data.root={tiny_world}", "data.num_workers=0",
                       "--batches", "1", "--batch-size", "2"])
    assert seen.value.args[0][-2:] == (64, 160)
