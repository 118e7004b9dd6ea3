"""Benchmarks: `python -m roadsfm.bench train|infer|loader|render|eval [options]` (figures go to BENCHMARKS.md).

`train` times the whole training step (forward of the three CNNs, all losses, backward,
Adam) on fixed batches, like Monodepth2's anchor in METHOD.md, and each part in isolation;
it also reports the step's peak memory and checks that the fast photometric path gives the
plain path's losses and gradients on its batch. `loader` times the training loader of a
config (with its workers) in samples/s, to compare with the step's images/s.
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import time
from contextlib import nullcontext

import torch
import torch.nn.functional as F
from hydra import compose, initialize_config_dir

from roadsfm.config import CONFIG_DIR, register_resolvers
from roadsfm.geometry import invert_intrinsics, kitti_like_intrinsics
from roadsfm.hardware import cpu_has_native_bf16, resolve_channels_last
from roadsfm.losses import min_reprojection_losses


def make_batch(batch_size: int, height: int, width: int, frames: int = 3, seed: int = 0,
               smooth: bool = False) -> dict[str, torch.Tensor]:
    """A random batch in the sample-dict layout (docs/DESIGN.md): content does not change the cost.

    smooth: images of bicubic-upsampled coarse noise (an 8x coarser grid) instead of pixel noise. A
    bilinear sample's gradient jumps where the sample crosses a pixel boundary, by about the image's
    second difference; on pixel noise that jump is as large as the gradient itself, and float rounding
    decides which side a few samples fall on, so two orderings of the same float32 arithmetic (the
    fused and the plain photometric path) differ more on it than on camera images. On smooth images
    the jump is small: tests/test_fused_losses.py states its tolerance for them.
    """
    g = torch.Generator().manual_seed(seed)
    if smooth:
        coarse = torch.rand(batch_size * frames, 3, max(height // 8, 1), max(width // 8, 1), generator=g)
        images = F.interpolate(coarse, size=(height, width), mode="bicubic", align_corners=False).clamp(0, 1)
        images = images.view(batch_size, frames, 3, height, width)
    else:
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
        # E_v's labels (losses.vertical): a level camera's up direction
        "vertical_normal": torch.tensor([0.0, -1.0, 0.0]).expand(batch_size, 3).clone(),
        "vertical_valid": torch.ones(batch_size, dtype=torch.bool),
    }


def build_module(overrides: list[str] | None = None):
    """The RoadSfMModule of the default config (plus overrides), with its optimizer."""
    from roadsfm.training import build_model

    register_resolvers()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("train", overrides=["hydra.runtime.output_dir=.", *(overrides or [])], return_hydra_config=True)
    model = build_model(cfg)
    return model, model.optimizer_factory(params=model.parameters())


def _reset_peak_memory() -> bool:
    """Reset the kernel's peak resident set size of this process (Linux); False where it cannot."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _peak_memory_gib() -> float:
    """Peak resident set size (VmHWM) of this process in GiB, since the last `_reset_peak_memory`."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 2**20
    raise RuntimeError("no VmHWM in /proc/self/status")


def _relative_difference(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).norm() / b.norm().clamp(min=1e-30))


def fast_path_difference(model, batch: dict, autocast) -> tuple[float, float]:
    """Relative differences between the fused (possibly compiled) and the plain photometric path on one
    batch: the largest over the loss terms, and that of the gradient of all parameters (one vector)."""
    fused = model.fused_photometric
    results = []
    for use_fused in (False, True):
        model.fused_photometric = use_fused
        model.zero_grad(set_to_none=True)
        torch.manual_seed(0)  # the same auto-masking tie-breaker for both
        with autocast():
            terms = model.compute_losses(batch, model(batch["image_aug"]))
        terms["total"].backward()
        grad = torch.cat([p.grad.flatten() for p in model.parameters() if p.grad is not None])
        results.append((torch.stack([terms[k].detach() for k in sorted(terms)]), grad))
    model.fused_photometric = fused
    model.zero_grad(set_to_none=True)
    (plain_terms, plain_grad), (fused_terms, fused_grad) = results
    term_difference = float(((fused_terms - plain_terms).abs() / plain_terms.abs().clamp(min=1e-30)).max())
    return term_difference, _relative_difference(fused_grad, plain_grad)


def _median_time(fn, steps: int, warmup: int, cpu_times: list | None = None) -> float:
    """Median wall seconds of fn after `warmup` calls; each call's CPU seconds of this process are
    appended to cpu_times if given (with 1 thread a measure of the work that other processes on a
    shared machine disturb less than the wall time)."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(steps):
        start, cpu_start = time.perf_counter(), time.process_time()
        fn()
        times.append(time.perf_counter() - start)
        if cpu_times is not None:
            cpu_times.append(time.process_time() - cpu_start)
    return statistics.median(times)


def bench_train(height: int, width: int, batch_size: int, precision: str, steps: int, warmup: int, overrides=None,
                profile: bool = False) -> dict:
    """Median seconds of a full training step and of its parts; images/s = batch_size / step time.

    Also: the first step's seconds (torch.compile's one-off cost is in it), the peak resident memory
    of the steps (GiB, Linux), and `fast_path_difference` of the freshly built model, before any step
    (after Adam steps, pixels whose minimum over sources is a near-tie can change winner under float
    rounding, which moves the gradient but not the loss). That check runs on a smooth batch of the
    same size (make_batch), the images tests/test_fused_losses.py states its tolerance for.
    profile: print torch.profiler's table of one step (operators by self CPU time) to stderr.
    """
    model, optimizer = build_module(overrides)
    model.train()
    # what the Trainer's `setup` does for `channels_last: auto` on this CPU at this precision
    model.set_channels_last(resolve_channels_last(model.channels_last_setting, "cpu", precision == "bf16"))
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
    result = {"height": height, "width": width, "batch_size": batch_size, "precision": precision,
              "native_bf16": cpu_has_native_bf16(), "channels_last": model.channels_last,
              "fused_photometric": model.fused_photometric, "compiled": model.reprojection_fn is not min_reprojection_losses}
    smooth = make_batch(batch_size, height, width, frames=len(model.frame_ids), smooth=True)
    result["fast_path_loss_rel_diff"], result["fast_path_grad_rel_diff"] = fast_path_difference(model, smooth, autocast)
    can_measure_memory = _reset_peak_memory()
    start = time.perf_counter()
    step()
    result["first_step_s"] = time.perf_counter() - start
    cpu_times: list[float] = []
    result["step_s"] = _median_time(step, steps, max(warmup - 1, 0), cpu_times)
    result["images_per_s"] = batch_size / result["step_s"]
    result["step_cpu_s"] = statistics.median(cpu_times)
    if can_measure_memory:
        result["peak_memory_gib"] = _peak_memory_gib()
    if profile:
        _print_profile(step)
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


def _print_profile(fn) -> None:
    import sys

    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as torch_profile

    with torch_profile(activities=[ProfilerActivity.CPU]) as prof:
        fn()
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=20), file=sys.stderr, flush=True)


def bench_loader(overrides=None, batches: int = 20, warmup: int = 3) -> dict:
    """Training loader throughput of a config (its workers, batch size, resolution and augmentation).

    Median seconds per batch after `warmup` batches (worker start-up excluded); samples/s to compare
    with the training step's images/s: the loader keeps up when its samples/s is the larger.
    """
    from hydra.utils import instantiate

    register_resolvers()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("train", overrides=["hydra.runtime.output_dir=.", *(overrides or [])], return_hydra_config=True)
    datamodule = instantiate(cfg.data)
    datamodule.prepare_data()
    datamodule.setup("fit")
    loader = iter(datamodule.train_dataloader())
    for _ in range(warmup):
        next(loader)
    times = []
    for _ in range(batches):
        start = time.perf_counter()
        next(loader)
        times.append(time.perf_counter() - start)
    seconds = statistics.median(times)
    return {"what": "loader", "height": datamodule.height, "width": datamodule.width, "batch_size": datamodule.batch_size,
            "num_workers": datamodule.num_workers, "batch_s": seconds, "samples_per_s": datamodule.batch_size / seconds}


def bench_infer(height: int, width: int, precision: str, steps: int, warmup: int, overrides=None,
                compile: bool = False) -> dict:
    """Depth-CNN inference at batch 1 (Monodepth2's anchor) and the Predictor's whole per-pair inference:
    depth, pose, Ground-CNN and the road homography (roadsfm.inference.Predictor.infer), model only; with
    `compile`, the Predictor's compiled graphs (`compile_s`: their first pair, compilation included)."""
    from roadsfm.inference import ModelSpec, Predictor

    model, _ = build_module(overrides)
    spec = ModelSpec(height=height, width=width, camera_height=model.camera_height, frame_ids=tuple(model.frame_ids),
                     normal_prior=None)
    predictor = Predictor(model, spec, device="cpu", precision="bf16" if precision == "bf16" else "32", compile=compile)
    image = torch.rand(1, 3, height, width)
    source = torch.rand(1, 3, height, width)
    K = torch.as_tensor(kitti_like_intrinsics(width, height), dtype=torch.float32)[None]

    def depth_only():
        with torch.no_grad(), predictor.autocast():
            predictor._run_depth(image)  # the encoder moves it to channels-last itself

    def full_pair():
        predictor.infer(image, source, K)

    start = time.perf_counter()
    full_pair()
    compile_s = time.perf_counter() - start
    depth_s = _median_time(depth_only, steps, warmup)
    pair_s = _median_time(full_pair, steps, warmup)
    return {"height": height, "width": width, "precision": precision, "channels_last": predictor._channels_last,
            "compile": compile, **({"compile_s": compile_s} if compile else {}),
            "depth_fps": 1 / depth_s,
            "depth_pose_ground_homography_fps": 1 / pair_s}


PRECISIONS = ("fp32", "bf16")
COMPILE_MODES = {"off": (False,), "on": (True,), "both": (False, True)}


def parse_precisions(text: str) -> list[str]:
    """--precision: a comma-separated list of fp32, bf16, `both` (fp32,bf16) and `auto` (what the CPU
    quickstart trains in here: bf16 with native bf16, else fp32; roadsfm.hardware.cpu_precision)."""
    out: list[str] = []
    for item in (part.strip().lower() for part in text.split(",")):
        if item == "both":
            out += list(PRECISIONS)
        elif item == "auto":
            out.append("bf16" if cpu_has_native_bf16() else "fp32")
        elif item in PRECISIONS:
            out.append(item)
        else:
            raise SystemExit(f"--precision: unknown precision {item!r} (fp32, bf16, both or auto)")
    return list(dict.fromkeys(out))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m roadsfm.bench", description=__doc__)
    sub = parser.add_subparsers(dest="what", required=True)
    tr = sub.add_parser("train", help="training-step throughput")
    tr.add_argument("--sizes", default="640x192,320x96", help="comma-separated WxH list")
    tr.add_argument("--batch-size", type=int, default=8)
    tr.add_argument("--precision", default="both", help="comma-separated fp32, bf16, both, auto (the quickstart's here)")
    tr.add_argument("--steps", type=int, default=12)
    tr.add_argument("--warmup", type=int, default=3)
    tr.add_argument("--threads", type=int, default=2)
    tr.add_argument("--override", action="append", default=[], help="Hydra override, e.g. experiment=monodepth2")
    tr.add_argument("--profile", action="store_true", help="print torch.profiler's operator table of one step")
    ld = sub.add_parser("loader", help="training loader samples/s with a config's workers")
    ld.add_argument("--override", action="append", default=[], help="Hydra override, e.g. experiment=quickstart")
    ld.add_argument("--batches", type=int, default=20)
    ld.add_argument("--warmup", type=int, default=3)
    ld.add_argument("--threads", type=int, default=2)
    inf = sub.add_parser("infer", help="inference frames/s at batch 1")
    inf.add_argument("--sizes", default="640x192")
    inf.add_argument("--precision", default="both", help="comma-separated fp32, bf16, both, auto")
    inf.add_argument("--steps", type=int, default=30)
    inf.add_argument("--warmup", type=int, default=5)
    inf.add_argument("--threads", type=int, default=2)
    inf.add_argument("--compile", choices=tuple(COMPILE_MODES), default="off",
                     help="the Predictor's compiled graphs (predict.py / evaluate.py compile=true): off, on, or both")
    sub.add_parser("render", help="synthetic world renderer frames/s").add_argument("--frames", type=int, default=20)
    sub.add_parser("eval", help="evaluation frames/s")
    args = parser.parse_args(argv)
    if args.what == "train":
        torch.set_num_threads(args.threads)
        for size in args.sizes.split(","):
            width, height = (int(x) for x in size.lower().split("x"))
            for precision in parse_precisions(args.precision):
                result = bench_train(height, width, args.batch_size, precision, args.steps, args.warmup, args.override,
                                     args.profile)
                print(json.dumps({k: float(f"{v:.4g}") if isinstance(v, float) else v for k, v in result.items()}), flush=True)
    elif args.what == "infer":
        torch.set_num_threads(args.threads)
        for size in args.sizes.split(","):
            width, height = (int(x) for x in size.lower().split("x"))
            for precision, compile in itertools.product(parse_precisions(args.precision), COMPILE_MODES[args.compile]):
                result = bench_infer(height, width, precision, args.steps, args.warmup, compile=compile)
                print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in result.items()}), flush=True)
    elif args.what == "loader":
        torch.set_num_threads(args.threads)
        result = bench_loader(args.override, args.batches, args.warmup)
        print(json.dumps({k: float(f"{v:.4g}") if isinstance(v, float) else v for k, v in result.items()}), flush=True)
    elif args.what == "render":
        from roadsfm.data.synthetic.bench import benchmark_render

        print(json.dumps(benchmark_render(frames=args.frames)))
    else:
        from roadsfm.evaluation.bench import benchmark_evaluation

        print(json.dumps(benchmark_evaluation()))


if __name__ == "__main__":
    main()
