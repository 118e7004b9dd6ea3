"""Benchmarks: `python -m roadsfm.bench train|render|eval [options]` (figures go to BENCHMARKS.md).

`train` times the whole training step (forward of the three CNNs, all losses, backward,
Adam) on fixed batches, like Monodepth2's anchor in METHOD.md, and each part in isolation.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from contextlib import nullcontext

import torch
from hydra import compose, initialize_config_dir

from roadsfm.config import CONFIG_DIR, register_resolvers
from roadsfm.geometry import invert_intrinsics, kitti_like_intrinsics


def make_batch(batch_size: int, height: int, width: int, frames: int = 3, seed: int = 0) -> dict[str, torch.Tensor]:
    """A random batch in the sample-dict layout (docs/DESIGN.md): content does not change the cost."""
    g = torch.Generator().manual_seed(seed)
    images = torch.rand(batch_size, frames, 3, height, width, generator=g)
    K = torch.as_tensor(kitti_like_intrinsics(width, height), dtype=torch.float32).expand(batch_size, 3, 3).clone()
    mask = torch.zeros(batch_size, 1, height, width)
    mask[..., height // 2 :, :] = 1.0
    return {
        "image": images,
        "image_aug": images.clone(),
        "K": K,
        "inv_K": invert_intrinsics(K),
        "road_mask": mask,
        "road_mask_valid": torch.ones(batch_size, dtype=torch.bool),
    }


def build_module(overrides: list[str] | None = None):
    """The RoadSfMModule of the default config (plus overrides), with its optimizer."""
    from roadsfm.training import build_model

    register_resolvers()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("train", overrides=["hydra.runtime.output_dir=.", *(overrides or [])], return_hydra_config=True)
    model = build_model(cfg)
    return model, model.optimizer_factory(params=model.parameters())


def _median_time(fn, steps: int, warmup: int) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def bench_train(height: int, width: int, batch_size: int, precision: str, steps: int, warmup: int, overrides=None) -> dict:
    """Median seconds of a full training step and of its parts; images/s = batch_size / step time."""
    model, optimizer = build_module(overrides)
    model.train()
    batch = make_batch(batch_size, height, width, frames=len(model.frame_ids))
    autocast = (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if precision == "bf16" else nullcontext

    def step():
        with autocast():
            out = model(batch["image_aug"])
            terms = model.compute_losses(batch, out)
        terms["total"].backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)

    def network(net, *inputs):
        def run():
            with autocast():
                result = net(*inputs)
            leaves = result if isinstance(result, (list, tuple)) else list(result.values()) if isinstance(result, dict) else [result]
            sum(x.float().mean() for x in leaves if torch.is_tensor(x)).backward()
            model.zero_grad(set_to_none=True)
        return run

    with torch.no_grad(), autocast():
        frozen = model(batch["image_aug"])

    def losses():
        out = {
            k: ([t.detach().float().requires_grad_() for t in v] if isinstance(v, list) else (v.detach().float().requires_grad_() if torch.is_tensor(v) else v))
            for k, v in frozen.items()
        }
        model.compute_losses(batch, out)["total"].backward()

    target, source = batch["image_aug"][:, 0], batch["image_aug"][:, 1]
    result = {"height": height, "width": width, "batch_size": batch_size, "precision": precision}
    result["step_s"] = _median_time(step, steps, warmup)
    result["images_per_s"] = batch_size / result["step_s"]
    parts = {
        "depth_net": network(model.depth_net, target),
        "pose_net": network(lambda a, b: model.pose_net(a, b), target, source),
        "losses": losses,
    }
    if model.ground_net is not None:
        parts["ground_net"] = network(model.ground_net, target)
    for name, fn in parts.items():
        seconds = _median_time(fn, max(steps // 2, 2), 1)
        if name == "pose_net":
            seconds *= len(model.frame_ids) - 1  # one pose pass per source frame
        result[f"{name}_s"] = seconds
        result[f"{name}_share"] = seconds / result["step_s"]
    return result


def bench_infer(height: int, width: int, precision: str, steps: int, warmup: int, overrides=None) -> dict:
    """Depth-CNN inference at batch 1 (Monodepth2's anchor) and the Predictor's whole per-pair inference:
    depth, pose, Ground-CNN and the road homography (roadsfm.inference.Predictor.infer), model only."""
    from roadsfm.inference import ModelSpec, Predictor

    model, _ = build_module(overrides)
    spec = ModelSpec(height=height, width=width, camera_height=model.camera_height, frame_ids=tuple(model.frame_ids),
                     normal_prior=None)
    predictor = Predictor(model, spec, device="cpu", precision="bf16" if precision == "bf16" else "32")
    image = torch.rand(1, 3, height, width)
    source = torch.rand(1, 3, height, width)
    K = torch.as_tensor(kitti_like_intrinsics(width, height), dtype=torch.float32)[None]
    autocast = (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if precision == "bf16" else nullcontext

    def depth_only():
        with torch.no_grad(), autocast():
            model.depth_net(model._layout(image))

    def full_pair():
        predictor.infer(image, source, K)

    depth_s = _median_time(depth_only, steps, warmup)
    pair_s = _median_time(full_pair, steps, warmup)
    return {"height": height, "width": width, "precision": precision, "depth_fps": 1 / depth_s,
            "depth_pose_ground_homography_fps": 1 / pair_s}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m roadsfm.bench", description=__doc__)
    sub = parser.add_subparsers(dest="what", required=True)
    tr = sub.add_parser("train", help="training-step throughput")
    tr.add_argument("--sizes", default="640x192,320x96", help="comma-separated WxH list")
    tr.add_argument("--batch-size", type=int, default=8)
    tr.add_argument("--precision", default="fp32,bf16", help="fp32, bf16 or both")
    tr.add_argument("--steps", type=int, default=12)
    tr.add_argument("--warmup", type=int, default=3)
    tr.add_argument("--threads", type=int, default=2)
    tr.add_argument("--override", action="append", default=[], help="Hydra override, e.g. experiment=monodepth2")
    inf = sub.add_parser("infer", help="inference frames/s at batch 1")
    inf.add_argument("--sizes", default="640x192")
    inf.add_argument("--precision", default="fp32,bf16")
    inf.add_argument("--steps", type=int, default=30)
    inf.add_argument("--warmup", type=int, default=5)
    inf.add_argument("--threads", type=int, default=2)
    sub.add_parser("render", help="synthetic world renderer frames/s").add_argument("--frames", type=int, default=20)
    sub.add_parser("eval", help="evaluation frames/s")
    args = parser.parse_args(argv)
    if args.what == "train":
        torch.set_num_threads(args.threads)
        for size in args.sizes.split(","):
            width, height = (int(x) for x in size.lower().split("x"))
            for precision in args.precision.split(","):
                result = bench_train(height, width, args.batch_size, precision, args.steps, args.warmup, args.override)
                print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in result.items()}), flush=True)
    elif args.what == "infer":
        torch.set_num_threads(args.threads)
        for size in args.sizes.split(","):
            width, height = (int(x) for x in size.lower().split("x"))
            for precision in args.precision.split(","):
                result = bench_infer(height, width, precision, args.steps, args.warmup)
                print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in result.items()}), flush=True)
    elif args.what == "render":
        from roadsfm.data.synthetic.bench import benchmark_render

        print(json.dumps(benchmark_render(frames=args.frames)))
    else:
        from roadsfm.evaluation.bench import benchmark_evaluation

        print(json.dumps(benchmark_evaluation()))


if __name__ == "__main__":
    main()
