"""The job behind export.py: the three networks as ONNX or TorchScript graphs, checked against PyTorch.

One graph per network, fp32, dynamic batch, fixed tensor signatures (roadsfm.inference):
    depth.onnx   image (B, 3, H, W) in [0, 1] -> depth (B, 1, H, W) in the network's units, scale (B,) = h_c / h_t
                 (depth * scale is metres; without a Ground-CNN: depth alone)
    pose.onnx    image_prev, image_curr (B, 3, H, W) -> prev_T_curr (B, 4, 4), T_{t->t-1}
    ground.onnx  image (B, 3, H, W) -> normal (B, 3), height (B,) metres: the plane N^T P + h = 0
ONNX needs the optional extra `[export]` (onnx, onnxruntime); the parity check runs each graph with
onnxruntime (TorchScript: torch.jit.load) on real frames and prints `max abs diff` per graph.
"""

from __future__ import annotations

import json
import logging
import warnings
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig
from torch import nn

from roadsfm.atomic import atomic_path, atomic_write_text
from roadsfm.data.io import read_image
from roadsfm.inference import Predictor, ScaledDepthGraph

log = logging.getLogger(__name__)

FORMATS = ("onnx", "torchscript")
# The lowest ONNX opset the graphs are written for (the floor; onnxruntime runs 17-21 alike).
MIN_OPSET = 17


def graphs(predictor: Predictor) -> dict[str, tuple[nn.Module, list[str], list[str]]]:
    """name -> (module, input names, output names) of the exportable networks."""
    out: dict[str, tuple[nn.Module, list[str], list[str]]] = {}
    if predictor.ground is not None:
        out["depth"] = (ScaledDepthGraph(predictor.depth, predictor.ground, predictor.camera_height), ["image"], ["depth", "scale"])
    else:
        out["depth"] = (predictor.depth, ["image"], ["depth"])
    out["pose"] = (predictor.pose, ["image_prev", "image_curr"], ["prev_T_curr"])
    if predictor.ground is not None:
        out["ground"] = (predictor.ground, ["image"], ["normal", "height"])
    return out


def _inputs(name: str, frames: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Example inputs from working-resolution frames (N >= 2, 3, H, W): pairs (f0, f1), (f1, f0), ..."""
    if name == "pose":
        return frames, frames.roll(1, dims=0)
    return (frames,)


def _check_format(fmt: str, opset: int) -> None:
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
    if fmt == "onnx" and int(opset) < MIN_OPSET:
        raise ValueError(f"opset must be >= {MIN_OPSET}, got {opset}")


def export_graphs(predictor: Predictor, fmt: str, out_dir: Path, opset: int = MIN_OPSET) -> dict[str, Path]:
    """Write each graph to out_dir/<name>.onnx or <name>.pt (atomically); returns their paths."""
    _check_format(fmt, opset)
    h, w = predictor.size
    example = torch.rand(2, 3, h, w, generator=torch.Generator().manual_seed(0))
    written = {}
    for name, (module, inputs, outputs) in graphs(predictor).items():
        module = module.float().eval().to(torch.device("cpu"))
        args = _inputs(name, example)
        path = out_dir / f"{name}.{'onnx' if fmt == 'onnx' else 'pt'}"
        with atomic_path(path, suffix=path.suffix) as tmp, torch.no_grad(), warnings.catch_warnings():
            # the tracer flags every Python-side shape check; the graphs are traced at a fixed H, W anyway
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            if fmt == "onnx":
                dynamic = {n: {0: "batch"} for n in inputs + outputs}
                torch.onnx.export(module, args, str(tmp), input_names=inputs, output_names=outputs,
                                  dynamic_axes=dynamic, opset_version=int(opset), dynamo=False)
            else:
                torch.jit.trace(module, args, check_trace=False).save(str(tmp))
        written[name] = path
    return written


def check_parity(predictor: Predictor, paths: dict[str, Path], frames: torch.Tensor) -> dict[str, float]:
    """Max abs difference over all outputs between each exported graph and PyTorch on `frames`
    (N >= 2, 3, H, W) at the working resolution (metres for depth and height, unitless otherwise)."""
    diffs = {}
    for name, (module, inputs, outputs) in graphs(predictor).items():
        args = _inputs(name, frames)
        with torch.no_grad():
            expected = module(*args)
        expected = [t.numpy() for t in (expected if isinstance(expected, tuple) else (expected,))]
        path = paths[name]
        if path.suffix == ".onnx":
            try:
                import onnxruntime
            except ImportError as exc:
                raise ImportError("the ONNX parity check needs onnxruntime: pip install -e '.[export]'") from exc
            session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
            got = session.run(outputs, {n: a.numpy() for n, a in zip(inputs, args)})
        else:
            with torch.no_grad():
                result = torch.jit.load(str(path))(*args)
            got = [t.numpy() for t in (result if isinstance(result, tuple) else (result,))]
        diffs[name] = float(max(np.abs(np.asarray(g, np.float64) - e).max() for g, e in zip(got, expected)))
    return diffs


def load_frames(paths, size: tuple[int, int]) -> torch.Tensor:
    """Images at `paths` (at least 2) as (N, 3, H, W) float in [0, 1] at the working resolution `size`."""
    paths = [Path(p) for p in paths]
    if len(paths) < 2:
        raise ValueError(f"check_images needs at least 2 frames (the pose graph takes a pair), got {len(paths)}")
    images = [torch.from_numpy(np.array(read_image(p))).permute(2, 0, 1).float().div(255.0) for p in paths]
    shapes = {tuple(i.shape) for i in images}
    if len(shapes) != 1:
        raise ValueError(f"check_images must have one size, got {sorted(shapes)} for {[str(p) for p in paths]}")
    frames = torch.stack(images)
    return torch.nn.functional.interpolate(frames, size=size, mode="bilinear", align_corners=False, antialias=True).clamp(0, 1)


def export(cfg: DictConfig) -> dict:
    """Export the checkpoint's networks and check them; returns {'graphs': paths, 'max_abs_diff': per graph}."""
    if not cfg.get("ckpt_path"):
        raise ValueError("ckpt_path is not set: give ckpt_path=PATH of a checkpoint written by train.py")
    from roadsfm.prediction import check_writable

    _check_format(str(cfg.format), int(cfg.opset))
    out_dir = check_writable(Path(str(cfg.out)))
    predictor = Predictor.from_checkpoint(cfg.ckpt_path, device="cpu", precision="32")
    paths = export_graphs(predictor, str(cfg.format), out_dir, int(cfg.opset))
    result = {"format": str(cfg.format), "working_size": list(predictor.size), "camera_height": predictor.camera_height,
              "graphs": {k: str(v) for k, v in paths.items()}}
    if cfg.get("check", True):
        frames = load_frames(list(cfg.check_images), predictor.size)
        result["max_abs_diff"] = check_parity(predictor, paths, frames)
        for name, diff in result["max_abs_diff"].items():
            print(f"{name}: {paths[name].name} max abs diff {diff:.3e}", flush=True)
    atomic_write_text(out_dir / "export.json", json.dumps(result, indent=2) + "\n")
    return result
