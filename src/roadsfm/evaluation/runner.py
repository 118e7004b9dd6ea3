"""The evaluation job behind evaluate.py: the paper's four evaluations, tables, metrics.json, figures.

One pass over each test sequence (frames t-1, t) gives everything the model is scored on:
depth, the chained ego-motion, the ground plane and the road homography H_{t->t-1}.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf, open_dict
from torch.utils.data import DataLoader

from roadsfm.data.dataset import FrameTupleDataset
from roadsfm.data.io import read_image, read_mask, read_velodyne
from roadsfm.data.kitti.depth import eigen_gt_depth
from roadsfm.data.kitti.odometry import KittiOdometryLayout
from roadsfm.data.kitti.raw import KittiRawLayout
from roadsfm.data.splits import SplitEntry
from roadsfm.geometry import plane_homography
from roadsfm.geometry.verticals import vertical_normal
from roadsfm.inference import Predictor, load_model, log_contradictions
from roadsfm.losses import scaled_height
from roadsfm.progress import counter, track
from roadsfm.road_step import INFERENCE_DOWNSAMPLE, check_downsample, road_steps, sweep_settings

from . import report
from .baselines import OrbVisualOdometry, estimate_road_homography
from .depth import DEPTH_METRICS, eigen_errors_by_mode, summarise_image_errors
from .ground import ground_normal_errors, plane_from_depth
from .homography import dense_homography_error
from roadsfm.atomic import atomic_write_text

from .metrics_io import get_metric, set_metric, write_metrics_json
from .odometry import (ALIGN_MODES, align_trajectory, chain_relative_poses, frame_pair_errors, kitti_odometry_errors,
                       write_pose_file)
from .pairs import build_homography_pairs, load_pairs, pairs_file, save_pairs, score_on_pairs

log = logging.getLogger(__name__)

EVALUATIONS = ("depth", "vo", "homography", "ground")
# KITTI's odometry test sequences (the paper's Table 2)
KITTI_VO_SEQUENCES = ("09", "10")


# ---------------------------------------------------------------------------- model
# checkpoint values a user may set in the eval config: (eval config key, ModelSpec field)
CHECKPOINT_KEYS = (("data.height", "height"), ("data.width", "width"), ("camera_height", "camera_height"),
                   ("normal_prior", "normal_prior"))


def override_keys(overrides) -> set[str]:
    """The config keys of command-line overrides, e.g. ['data.height=96', '+x=1'] -> {'data.height', 'x'}."""
    return {o.split("=", 1)[0].lstrip("+~") for o in overrides}


def _explicit_overrides() -> set[str]:
    """Config keys set on the command line (Hydra's task overrides), e.g. {'data.height', 'camera_height'}."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return set()
    return override_keys(HydraConfig.get().overrides.task)


def load_predictor(cfg: DictConfig, ckpt_path: str, explicit: set[str]) -> Predictor:
    """The Predictor of a checkpoint on cfg.device / cfg.precision. The working resolution, camera height and
    normal prior come from the checkpoint; a command-line value that contradicts it wins and is logged, and
    cfg is set to the checkpoint's values otherwise (so that the data is read at the model's resolution)."""
    model, spec = load_model(ckpt_path, cfg.device, weights=str(cfg.get("weights", "averaged")))
    given = {field: OmegaConf.select(cfg, key) for key, field in CHECKPOINT_KEYS if key in explicit}
    given = {k: (OmegaConf.to_container(v) if OmegaConf.is_config(v) else v) for k, v in given.items()}
    log_contradictions(spec, given, "the evaluate command line")
    size = spec.size
    if size is None:
        size = (int(cfg.data.height), int(cfg.data.width))
        log.warning("checkpoint %s does not record its working resolution: evaluating at data.height=%d data.width=%d "
                    "(set them to the training resolution)", ckpt_path, *size)
    with open_dict(cfg):
        for key, field in (("data.height", "height"), ("data.width", "width")):
            if key not in explicit and getattr(spec, field) is not None:
                OmegaConf.update(cfg, key, getattr(spec, field))
    spec = dataclasses.replace(spec, height=int(cfg.data.height), width=int(cfg.data.width))
    height = float(cfg.camera_height) if "camera_height" in explicit else None
    return Predictor(model, spec, device=cfg.device, precision=str(cfg.precision), camera_height=height,
                     compile=bool(cfg.get("compile", False)), post_process=bool(cfg.get("post_process", False)))


# ---------------------------------------------------------------------------- sequence pass
def _depth_store() -> dict[str, tuple[list, list]]:
    """Per scale mode: the per-image error rows (DEPTH_METRICS order) and scale ratios."""
    return {"median": ([], []), "height": ([], [])}


@dataclass
class SequencePrediction:
    """What a model predicts over frames 1..N-1 of a sequence (frame 0 has no predecessor)."""

    frames: list[int]
    rel_poses: np.ndarray  # (N-1, 4, 4) T_{t->t-1}
    normals: np.ndarray | None  # (N-1, 3)
    heights: np.ndarray | None  # (N-1,)
    homographies: dict[int, np.ndarray] = field(default_factory=dict)  # frame t -> H_{t->t-1}, native pixels
    depth: dict[str, tuple[list, list]] = field(default_factory=_depth_store)  # mode -> (error rows, ratios)
    depth_examples: list = field(default_factory=list)
    road_rel_poses: np.ndarray | None = None  # (N-1, 4, 4) rel_poses with each step's length from the road (road_step)
    road_used: np.ndarray | None = None  # (N-1,) bool: the pairs whose length came from the road
    road_homographies: dict[int, np.ndarray] = field(default_factory=dict)  # frame t -> H_{t->t-1} of road_rel_poses


def sequence_dataset(layout, seq: str, frames: list[int], size) -> FrameTupleDataset:
    """The pairs (t, t-1) of `frames` (t >= 1) of one sequence at size (H, W), in order, unaugmented."""
    entries = [SplitEntry(folder=seq, frame=f, side="l") for f in frames]
    return FrameTupleDataset(
        layout, entries, size[0], size[1], frame_ids=(0, -1), train=False, load_depth=False,
        missing_mask="skip_homography",
    )


def predict_sequence(predictor: Predictor, layout, seq: str, frames: list[int], batch_size: int,
                     gt_depth_fn=None, keep_examples: int = 3, progress: bool = True,
                     road_step: bool = False, road_step_downsample: int = INFERENCE_DOWNSAMPLE) -> SequencePrediction:
    """Run the predictor over consecutive pairs (t-1, t) of `frames` (t >= 1) and score depth on the fly.

    road_step: also give each pair's transform with its step length from the road (roadsfm.road_step), where the
    model has a Ground-CNN: `road_rel_poses` and `road_used` (a frame without a road mask keeps the Pose-CNN's).
    road_step_downsample: the sweep's scoring resolution, 1 the working resolution (road_step.INFERENCE_DOWNSAMPLE);
    the length and rotation grids are the model's E_t's."""
    dataset = sequence_dataset(layout, seq, frames, predictor.size)
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=0)
    # H_{t->t-1} between native pixels straight from the native K (the working K is its resized copy)
    K_native = torch.as_tensor(layout.intrinsics(seq, "l"), dtype=torch.float64, device=predictor.device)
    rel, normals, heights, road_rel, road_used = [], [], [], [], []
    grids = sweep_settings(getattr(predictor.model, "loss_settings", None), road_step_downsample) if road_step else {}
    pred = SequencePrediction(frames=list(frames), rel_poses=np.zeros((0, 4, 4)), normals=None, heights=None)
    bar = counter(len(dataset), f"sequence {seq}", enabled=progress)
    for batch in loader:
        images = batch["image"].to(predictor.device)
        b = images.shape[0]
        out = predictor.infer(images[:, 0], images[:, 1], K_native.expand(b, 3, 3))
        if road_step and out["normal"] is not None:
            mask = batch["road_mask"].float() * batch["road_mask_valid"].float().view(-1, 1, 1, 1)
            # the plane at the metric height s h_t (the predictor's scale step): L* in metres, as s_T_t and the
            # depth are; with h_t it would be in the network's units, off by h_t / h_c
            height = scaled_height(out["height"], predictor.camera_height, "height")
            steps = road_steps(images[:, 0], images[:, 1], batch["K"].to(predictor.device), out["s_T_t"], out["normal"],
                               height, mask.to(predictor.device), source_before_target=True, **grids)
            road_rel.append(steps.s_T_t.double().cpu().numpy())
            road_used.append(steps.used.cpu().numpy())
            road_H = plane_homography(K_native.expand(b, 3, 3), steps.s_T_t.double(), out["normal"].double(),
                                      height.double()).cpu().numpy()
            for k in range(b):
                pred.road_homographies[frames[int(batch["index"][k])]] = road_H[k]
        out = {k: (v.cpu() if torch.is_tensor(v) else v) for k, v in out.items()}
        rel.append(out["s_T_t"].double().numpy())
        if out["normal"] is not None:
            normals.append(out["normal"].double().numpy())
            heights.append(out["height"].double().numpy())
        for k in range(b):
            index = int(batch["index"][k])
            frame = frames[index]
            if out["H"] is not None:
                pred.homographies[frame] = out["H"][k].double().numpy()
            if gt_depth_fn is not None:
                gt = gt_depth_fn(seq, frame)
                if gt is not None:
                    _score_depth(pred.depth, gt, out, k, skip_empty=True)
                    if len(pred.depth_examples) < keep_examples and index % max(len(frames) // keep_examples, 1) == 0:
                        image = (batch["image"][k, 0].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
                        pred.depth_examples.append((image, out["depth"][k, 0].float().numpy()))
        bar.update(b)
    bar.close()
    pred.rel_poses = np.concatenate(rel)
    if road_rel:
        pred.road_rel_poses, pred.road_used = np.concatenate(road_rel), np.concatenate(road_used)
    if normals:
        pred.normals, pred.heights = np.concatenate(normals), np.concatenate(heights)
    return pred


def _score_depth(store: dict, gt: np.ndarray, out: dict, k: int, skip_empty: bool) -> None:
    """Add image k's Eigen errors in both scale modes (median on the network's depth, height on the metric one).

    skip_empty: leave out an image with no valid GT pixel in the crop instead of raising.
    """
    metric = out["depth"][k, 0].float().numpy() if out["height"] is not None else None
    try:
        scores = eigen_errors_by_mode(gt, out["raw_depth"][k, 0].float().numpy(), metric)
    except ValueError:
        if skip_empty:
            return
        raise
    for mode, (errors, ratio) in scores.items():
        store[mode][0].append([errors[m] for m in DEPTH_METRICS])
        store[mode][1].append(ratio)


def _store_depth_summaries(metrics: dict, store: dict) -> None:
    for mode, (rows, ratios) in store.items():
        if rows:
            metrics.setdefault("depth", {})[mode] = summarise_image_errors(rows, ratios)


# ---------------------------------------------------------------------------- data access
class EvaluationData:
    """Uniform access to the test data of a DataModule: sequences, native frames, masks and GT."""

    def __init__(self, datamodule, cfg: DictConfig) -> None:
        self.dm = datamodule
        self.size = (int(datamodule.height), int(datamodule.width))
        self.kind = type(datamodule).__name__
        if self.kind == "SyntheticDataModule":
            world = datamodule.resolve_world(("test",))  # a cached world renders its test split on first use
            self.layout = KittiOdometryLayout(world / "odometry")
            info = datamodule.world_info()
            folder_of = {seq["id"]: seq["odometry"] for seq in info["sequences"]}
            self.sequences = [folder_of[s] for s in info["splits"]["test"]]
        elif self.kind == "KittiOdometryDataModule":
            datamodule.prepare_data()
            self.layout = KittiOdometryLayout(datamodule.root, camera=datamodule.camera)
            self.sequences = list(KITTI_VO_SEQUENCES)
        elif self.kind == "KittiRawDataModule":
            datamodule.prepare_data()
            self.layout = KittiRawLayout(datamodule.root, image_ext=datamodule.image_ext)
            self.sequences = []
        else:
            raise ValueError(f"evaluate.py does not know the data module {self.kind}")
        if cfg.get("vo_sequences"):
            self.sequences = [str(s) for s in cfg.vo_sequences]
        self.mask_rule = datamodule.mask_rule
        self.max_frames = cfg.get("max_frames")

    @property
    def is_odometry(self) -> bool:
        return isinstance(self.layout, KittiOdometryLayout)

    def frames(self, seq: str) -> list[int]:
        """Frame indices 0..N-1 of a sequence (capped by max_frames)."""
        folder = self.layout.image_path(seq, 0, "l").parent
        if not folder.is_dir():
            raise FileNotFoundError(f"sequence {seq}: image folder {folder} does not exist")
        n = len([p for p in folder.iterdir() if p.suffix in (".png", ".jpg")])
        if self.max_frames:
            n = min(n, int(self.max_frames))
        return list(range(n))

    def image(self, seq: str, frame: int) -> np.ndarray:
        return read_image(self.layout.image_path(seq, frame, "l"))

    def road_mask(self, seq: str, frame: int) -> np.ndarray | None:
        path = self.mask_rule.mask_path(self.layout.image_path(seq, frame, "l"), self.layout.root)
        return read_mask(path) > 0 if path.is_file() else None

    def gt_depth(self, seq: str, frame: int) -> np.ndarray | None:
        if self.is_odometry:
            path = self.layout.depth_path(seq, frame, "l")
            return self.layout.load_depth_native(seq, frame, "l") if path.is_file() else None
        velo = self.layout.velodyne_path(seq, frame)
        if not velo.is_file():
            return None
        return eigen_gt_depth(self.layout.calib(seq, "l"), read_velodyne(velo), self.image(seq, frame).shape[:2])

    def gt_poses(self, seq: str) -> np.ndarray | None:
        return self.layout.poses(seq, "l")

    def gt_planes(self, seq: str) -> np.ndarray | None:
        return self.layout.planes(seq, "l") if self.is_odometry else None

    def native_K(self, seq: str) -> np.ndarray:
        return np.asarray(self.layout.intrinsics(seq, "l"), dtype=np.float64)


# ---------------------------------------------------------------------------- the job
def evaluate(cfg: DictConfig) -> dict:
    """Run the evaluations named in cfg.evaluations; write metrics.json, report.md and figures."""
    out_dir = Path(cfg.paths.output_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    wanted = [str(e) for e in cfg.evaluations]
    unknown = sorted(set(wanted) - set(EVALUATIONS))
    if unknown:
        raise ValueError(f"evaluations {unknown} unknown; choose from {list(EVALUATIONS)}")
    if cfg.precision not in (32, "32", "bf16"):
        raise ValueError(f"precision must be 32 or bf16, got {cfg.precision!r}")
    check_downsample(cfg.get("road_step_downsample", INFERENCE_DOWNSAMPLE), "road_step_downsample")
    torch.manual_seed(int(cfg.seed))
    explicit = _explicit_overrides()
    model = load_predictor(cfg, cfg.ckpt_path, explicit) if cfg.get("ckpt_path") else None
    ablation = load_predictor(cfg, cfg.ablation_ckpt_path, explicit) if cfg.get("ablation_ckpt_path") else None
    if model is not None and ablation is not None and ablation.size != model.size:
        raise ValueError(f"the ablation {cfg.ablation_ckpt_path} was trained at {ablation.size}, "
                         f"ours {cfg.ckpt_path} at {model.size}: evaluate them at one resolution")
    if model is None:
        log.info("no ckpt_path: evaluating the classical baselines alone")
    data = EvaluationData(hydra.utils.instantiate(cfg.data), cfg)
    metrics: dict = {}
    figures: list[Path] = []
    precision = str(cfg.precision)
    progress = bool(cfg.get("progress", True))

    if not data.is_odometry:  # KITTI raw: Eigen depth (and ground from lidar) over the test split
        if model is not None and ("depth" in wanted or "ground" in wanted):
            _evaluate_raw(model, data, cfg, metrics, figures, out_dir, wanted, precision, progress)
    for seq in data.sequences:
        _evaluate_sequence(seq, model, ablation, data, cfg, metrics, figures, out_dir, wanted, precision, progress)

    if "depth" in metrics:  # which depth it was: Monodepth2's tables give the post-processed rows apart
        metrics["depth"]["post_process"] = model.post_process
    for private in [k for k in metrics if k.startswith("_")]:
        metrics.pop(private)  # per-image accumulators of the pooled means
    tables = report.format_tables(metrics)
    write_metrics_json(out_dir / "metrics.json", metrics)
    _write_report(out_dir / "report.md", cfg, tables, figures, out_dir)
    print(tables)
    _log_to_wandb(cfg, metrics, figures)
    return metrics


def _evaluate_sequence(seq, model, ablation, data, cfg, metrics, figures, out_dir, wanted, precision, progress):
    frames = data.frames(seq)
    if len(frames) < 2:
        raise ValueError(f"sequence {seq} has {len(frames)} frame(s): nothing to evaluate")
    gt_poses = data.gt_poses(seq)
    gt_planes = data.gt_planes(seq)
    K_native = data.native_K(seq)
    want_depth = "depth" in wanted and model is not None
    road_step_downsample = int(cfg.get("road_step_downsample", INFERENCE_DOWNSAMPLE))  # checked by evaluate()
    preds = {}
    for name, net in (("ours", model), ("monodepth2", ablation)):
        if net is not None:
            preds[name] = predict_sequence(
                net, data.layout, seq, frames[1:], int(cfg.batch_size),
                gt_depth_fn=data.gt_depth if (want_depth and name == "ours") else None, progress=progress,
                road_step=name == "ours" and bool({"vo", "homography"} & set(wanted)) and bool(cfg.get("road_step", True)),
                road_step_downsample=road_step_downsample,
            )
    # depth: accumulated over all test sequences
    if want_depth and "ours" in preds:
        _merge_depth(metrics, preds["ours"])
        if preds["ours"].depth_examples:
            images, depths = zip(*preds["ours"].depth_examples)
            figures.append(report.plot_depth_maps(list(images), list(depths), out_dir / f"depth_{seq}.png"))
    if "vo" in wanted and gt_poses is not None:
        _evaluate_vo(seq, preds, data, frames, gt_poses[frames[0]: frames[-1] + 1], K_native, metrics, figures, out_dir, progress)
    if "homography" in wanted:
        _evaluate_homography(seq, preds.get("ours"), data, frames, gt_poses, gt_planes, K_native, cfg, metrics, figures, out_dir, progress)
    if "ground" in wanted and "ours" in preds and preds["ours"].normals is not None:
        prior = np.asarray(model.spec.normal_prior, dtype=np.float64)
        _evaluate_ground(seq, preds["ours"], prior, data, gt_planes, K_native, metrics, figures, out_dir)


def _merge_depth(metrics: dict, pred: SequencePrediction) -> None:
    store = metrics.setdefault("_depth_rows", _depth_store())
    for mode, (rows, ratios) in pred.depth.items():
        store[mode][0].extend(rows)
        store[mode][1].extend(ratios)
    _store_depth_summaries(metrics, store)


def _evaluate_vo(seq, preds, data, frames, gt, K_native, metrics, figures, out_dir, progress):
    trajectories = {name: chain_relative_poses(pred.rel_poses, direction="prev_T_t") for name, pred in preds.items()}
    ours = preds.get("ours")
    if ours is not None and ours.road_rel_poses is not None:  # roadsfm.road_step: the road's step lengths
        trajectories["road_step"] = chain_relative_poses(ours.road_rel_poses, direction="prev_T_t")
    bar = counter(len(frames), f"ORB-VO sequence {seq}", enabled=progress)
    orb = OrbVisualOdometry(K_native).run((data.image(seq, f) for f in frames), progress=lambda i: bar.update())
    bar.close()
    trajectories["orb_vo"] = orb.poses
    aligned = {}
    for name, poses in trajectories.items():
        prefix = f"vo.{seq}" if name == "ours" else f"vo.{seq}.{name}"  # report.py reads ours at vo.<seq>.<align>
        metric = name in ("ours", "road_step")  # metric scale needs our Ground-CNN
        for align in ALIGN_MODES if metric else ("scale", "7dof"):
            set_metric(metrics, f"{prefix}.{align}", _vo_entry(kitti_odometry_errors(gt, poses, align=align)))
        steps = frame_pair_errors(gt, poses)
        if name == "road_step":
            steps["road_pairs"] = int(ours.road_used.sum())  # pairs whose length came from the road
        set_metric(metrics, f"{prefix}.steps", steps)
        # the predicted trajectory as a KITTI pose file (first frame at the origin), for kitti-odom-eval and plots
        write_pose_file(out_dir / f"poses_{seq}_{name}.txt", poses)
        label = {"ours": "ours (metric)", "road_step": "ours, road steps (metric)"}.get(name, name)
        aligned[label] = poses if metric else align_trajectory(gt, poses, "scale")[0]
    figures.append(report.plot_trajectories(gt, aligned, out_dir / f"trajectory_{seq}.png", title=f"sequence {seq}"))


def _vo_entry(result: dict) -> dict:
    keys = ("t_err", "r_err", "ate", "segments", "scale", "note")
    return {k: result.get(k) for k in keys if k in result}


def _frame_stream(data, seq, frames) -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    for f in frames:
        mask = data.road_mask(seq, f)
        if mask is None:
            continue
        yield str(f), data.image(seq, f), mask


# on synthetic data every method is also scored against the exact H on up to this many frame pairs
DENSE_HOMOGRAPHY_PAIRS = 200


def _estimate_baselines(data, seq, t: int, s: int) -> dict[str, np.ndarray | None]:
    image_t, image_s = data.image(seq, t), data.image(seq, s)
    mask_t, mask_s = data.road_mask(seq, t), data.road_mask(seq, s)
    return {m: estimate_road_homography(image_t, image_s, mask_t, mask_s, method=m).H for m in ("orb", "sift")}


def _evaluate_homography(seq, pred, data, frames, gt_poses, gt_planes, K_native, cfg, metrics, figures, out_dir, progress):
    """Every method on the RANSAC-selected validation pairs (METHOD.md) and, where the exact H is known
    (synthetic world), on a dense grid of road pixels of evenly spaced consecutive frames."""
    pairs_path = pairs_file(cfg.homography_pairs if cfg.get("homography_pairs") else out_dir, seq)
    if pairs_path.is_file():
        pairs = load_pairs(pairs_path)
    else:
        bar = counter(len(frames), f"homography pairs sequence {seq}", enabled=progress)
        pairs = build_homography_pairs(_frame_stream(data, seq, frames), progress=lambda f: bar.update())
        bar.close()
        save_pairs(pairs_path, pairs)
    per_pair: dict[str, np.ndarray] = {}
    per_pair_title = "road homography reprojection error on the validation pairs"
    examples: dict[str, np.ndarray] = {}
    if pairs:
        methods: dict[str, list] = {"orb": [], "sift": []}
        for method, by_frame in _our_homographies(pred).items():
            methods[method] = [by_frame.get(int(p.target)) for p in pairs]
        for p in pairs:
            for method, H in _estimate_baselines(data, seq, int(p.target), int(p.source)).items():
                methods[method].append(H)
        for method, Hs in methods.items():
            entry, per_pair[method] = score_on_pairs(pairs, Hs)
            _accumulate(metrics, f"homography.{method}", entry)
        first = pairs[0]
        t, s, pts_t, pts_s = int(first.target), int(first.source), first.pts_t, first.pts_s
        examples = {m: H[0] for m, H in methods.items() if H[0] is not None}
    else:
        set_metric(metrics, f"notes.homography.{seq}",
                   "no validation pair passed the selection (more than 50 RANSAC inliers at 0.5 px, spread over the road)")
    if gt_poses is not None and gt_planes is not None:
        dense = _dense_homography(seq, pred, data, frames, gt_poses, gt_planes, K_native, metrics)
        if not pairs and dense is not None:
            t, s, pts_t, pts_s, examples, per_pair = dense  # Fig. 6 from the exact-H errors instead
            per_pair_title = "road homography error against the exact H (road pixels, synthetic frame pairs)"
    if examples:
        figures.append(report.plot_homography_points(data.image(seq, s), pts_t, pts_s, examples, out_dir / f"homography_points_{seq}.png"))
        figures.append(report.plot_homography_error_maps(data.image(seq, t), data.image(seq, s), data.road_mask(seq, t), examples, out_dir / f"homography_error_{seq}.png"))
    if per_pair:
        figures.append(report.plot_reprojection_errors(per_pair, out_dir / f"homography_reprojection_{seq}.png", per_pair_title))


def _our_homographies(pred: SequencePrediction | None) -> dict[str, dict[int, np.ndarray]]:
    """Our methods' H_{t->t-1} by frame t: `ours`, and `road_step` where it was computed (none without a model)."""
    if pred is None:
        return {}
    return {"ours": pred.homographies} | ({"road_step": pred.road_homographies} if pred.road_homographies else {})


def dense_homography_targets(data, seq, frames) -> dict[int, np.ndarray]:
    """The frames t whose pair (t, t - 1) is scored against the exact H, with their road masks (H, W) bool:
    up to DENSE_HOMOGRAPHY_PAIRS of them, evenly spaced, each with a road mask, in frame order."""
    step = max(1, (len(frames) - 1) // DENSE_HOMOGRAPHY_PAIRS)
    masks = {f: data.road_mask(seq, f) for f in frames[1::step]}
    return {f: mask for f, mask in masks.items() if mask is not None}


def _dense_homography(seq, pred, data, frames, gt_poses, gt_planes, K_native, metrics):
    """Mean distance between each method's H p and the exact H p over the road pixels of frame t."""
    targets = dense_homography_targets(data, seq, frames)
    if not targets:
        return None
    ours = _our_homographies(pred)
    errors: dict[str, list] = {"orb": [], "sift": [], **{method: [] for method in ours}}
    failures = dict.fromkeys(errors, 0)
    example = None
    for t, mask in targets.items():
        s = t - 1
        H_gt = _gt_homography(gt_poses, gt_planes, t, s, K_native)
        estimates = _estimate_baselines(data, seq, t, s)
        estimates.update({method: by_frame.get(t) for method, by_frame in ours.items()})
        for method, H in estimates.items():
            if H is None:  # a RANSAC failure is scored as no motion, as on the validation pairs
                failures[method] += 1
                H = np.eye(3)
            errors[method].append(dense_homography_error(H, H_gt, mask))
        if example is None:
            v, u = np.nonzero(mask)
            pick = np.linspace(0, len(u) - 1, min(150, len(u))).astype(int)
            pts_t = np.stack([u[pick], v[pick]], axis=1).astype(np.float64)
            mapped = np.c_[pts_t, np.ones(len(pts_t))] @ H_gt.T
            example = [t, s, pts_t, mapped[:, :2] / mapped[:, 2:], {m: H for m, H in estimates.items() if H is not None}]
    for method, values in errors.items():
        key = f"homography.{method}"
        entry = dict(get_metric(metrics, key) or {"mean_px": None, "median_px": None, "pairs": 0})
        entry.update(dense_px=float(np.mean(values)), dense_median_px=float(np.median(values)),
                     dense_pairs=len(values), dense_failures=failures[method])
        set_metric(metrics, key, entry)
    return (*example, {m: np.asarray(v) for m, v in errors.items()})


def _accumulate(metrics: dict, key: str, entry: dict) -> None:
    """Pairs of several sequences are pooled: means weighted by pair counts, medians of the last sequence."""
    old = get_metric(metrics, key)
    if old is None:
        set_metric(metrics, key, entry)
        return
    n_old, n_new = old["pairs"], entry["pairs"]
    merged = dict(entry)
    merged["pairs"] = n_old + n_new
    for k in ("mean_px", "median_px", "dense_px"):
        if old.get(k) is not None and entry.get(k) is not None:
            merged[k] = (old[k] * n_old + entry[k] * n_new) / (n_old + n_new)
    merged["failures"] = old.get("failures", 0) + entry.get("failures", 0)
    set_metric(metrics, key, merged)


def _gt_homography(gt_poses, gt_planes, t: int, s: int, K: np.ndarray) -> np.ndarray:
    s_T_t = np.linalg.solve(gt_poses[s], gt_poses[t])
    Kt = torch.as_tensor(K)[None]
    return plane_homography(
        Kt, torch.as_tensor(s_T_t)[None], torch.as_tensor(gt_planes[t, :3])[None], torch.as_tensor(gt_planes[t, 3:4])
    )[0].numpy()


def _vertical_normal(image: np.ndarray, K: np.ndarray, road: np.ndarray | None, prior) -> tuple[np.ndarray, bool]:
    """The geometric baseline's normal (3,) of one native RGB frame: the vanishing point of its vertical
    structures (geometry.verticals) outside the road mask, or the prior where it finds none; and whether
    it found one."""
    est = vertical_normal(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), np.asarray(K, dtype=np.float64), road)
    return (est.normal, True) if est.valid else (np.asarray(prior, dtype=np.float64), False)


def _vertical_normals(seq, frames, prior, data, K_native) -> tuple[np.ndarray, int]:
    """_vertical_normal over a sequence's frames: the normals (N, 3) and how many frames had an estimate."""
    found = [_vertical_normal(data.image(seq, f), K_native, data.road_mask(seq, f), prior) for f in frames]
    return np.stack([n for n, _ in found]), sum(ok for _, ok in found)


def _ground_rows(pred: np.ndarray, gt: np.ndarray, prior, verticals: np.ndarray, found: int, source: str) -> dict:
    """metrics["ground"]: our normals (N, 3) against the GT's (N, 3, NaN where a frame has none), with the
    calibrated prior N_bar's row under "prior" and the vertical vanishing point's under "verticals", on the
    same frames."""
    rows = ground_normal_errors(pred, gt)
    rows["gt"] = source
    summary = ("mean_deg", "median_deg", "frames", "offset_removed_mean_deg")
    at_prior = ground_normal_errors(np.tile(np.asarray(prior, dtype=np.float64), (len(gt), 1)), gt)
    rows["prior"] = {k: at_prior[k] for k in summary}
    at_verticals = ground_normal_errors(verticals, gt)
    rows["verticals"] = {k: at_verticals[k] for k in summary} | {"found": int(found)}
    return rows


def _evaluate_ground(seq, pred, prior, data, gt_planes, K_native, metrics, figures, out_dir):
    """Ground-normal errors of ours, of the calibrated prior N_bar (3,) that training starts from, and of the
    vertical vanishing point (geometry), pooled over the test sequences into metrics["ground"] (the prior's
    under metrics["ground"]["prior"], the vanishing point's under ["verticals"])."""
    frames = pred.frames
    if gt_planes is not None:
        gt = gt_planes[frames, :3]
        source = "exact (synthetic planes_2.txt)"
    else:
        gt = np.full((len(frames), 3), np.nan)
        for i, f in enumerate(frames):
            depth, mask = data.gt_depth(seq, f), data.road_mask(seq, f)
            if depth is not None and mask is not None:
                plane = plane_from_depth(depth, mask, K_native)
                if plane is not None:
                    gt[i] = plane[0]
        source = "RANSAC plane fit to GT-depth road points (inlier ratio >= 0.6)"
    result = ground_normal_errors(pred.normals, gt)
    result["gt"] = source
    store = metrics.setdefault("_ground", {"pred": [], "gt": [], "verticals": [], "found": 0})
    store["pred"].append(pred.normals)
    store["gt"].append(gt)
    verticals, found = _vertical_normals(seq, frames, prior, data, K_native)
    store["verticals"].append(verticals)
    store["found"] += found
    metrics["ground"] = _ground_rows(np.concatenate(store["pred"]), np.concatenate(store["gt"]), prior,
                                     np.concatenate(store["verticals"]), store["found"], source)
    if gt_planes is not None:
        i = len(frames) // 2
        figures.append(report.plot_normal_arrows(
            data.image(seq, frames[i]), K_native, (gt_planes[frames[i], :3], float(gt_planes[frames[i], 3])),
            {"ours": pred.normals[i]}, out_dir / f"ground_normal_{seq}.png",
        ))


def _evaluate_raw(model, data, cfg, metrics, figures, out_dir, wanted, precision, progress):
    """Eigen depth over the KITTI raw test split and, where a frame has a road mask, its ground normal
    against a plane fitted to its velodyne road points, beside the prior's and the vanishing point's."""
    dataset = data.dm.dataset("test")
    rows = _depth_store()
    prior = np.asarray(model.spec.normal_prior, dtype=np.float64)
    gts, preds, verticals, found = [], [], [], 0
    examples = []
    loader = DataLoader(dataset, batch_size=int(cfg.batch_size), shuffle=False, num_workers=0)
    for batch in track(loader, len(dataset), "eigen depth", enabled=progress, size=lambda b: b["image"].shape[0]):
        out = {k: (v.cpu() if torch.is_tensor(v) else v) for k, v in model.infer(batch["image"][:, 0].to(model.device)).items()}
        for k in range(batch["image"].shape[0]):
            e = dataset.entries[int(batch["index"][k])]
            image_path = data.layout.image_path(e.folder, e.frame, e.side)
            native = read_image(image_path)
            gt = eigen_gt_depth(data.layout.calib(e.folder, e.side), read_velodyne(data.layout.velodyne_path(e.folder, e.frame)),
                                native.shape[:2])
            _score_depth(rows, gt, out, k, skip_empty=False)
            if out["normal"] is not None and "ground" in wanted:
                mask_path = data.mask_rule.mask_path(image_path, data.layout.root)
                if mask_path.is_file():
                    road, K = read_mask(mask_path) > 0, data.layout.intrinsics(e.folder, e.side)
                    plane = plane_from_depth(gt, road, K)
                    gts.append(plane[0] if plane is not None else np.full(3, np.nan))
                    preds.append(out["normal"][k].double().numpy())
                    normal, ok = _vertical_normal(native, K, road, prior)
                    verticals.append(normal)
                    found += ok
            if len(examples) < 3:
                examples.append(((batch["image"][k, 0].permute(1, 2, 0).numpy() * 255).astype(np.uint8), out["depth"][k, 0].float().numpy()))
    _store_depth_summaries(metrics, rows)
    if preds:
        metrics["ground"] = _ground_rows(np.stack(preds), np.stack(gts), prior, np.stack(verticals), found,
                                         "RANSAC plane fit to velodyne road points (inlier ratio >= 0.6)")
    if examples:
        images, depths = zip(*examples)
        figures.append(report.plot_depth_maps(list(images), list(depths), out_dir / "depth_eigen.png"))


def _write_report(path: Path, cfg: DictConfig, tables: str, figures: list[Path], out_dir: Path) -> None:
    lines = [
        "# roadsfm evaluation",
        "",
        f"- checkpoint: `{cfg.get('ckpt_path')}`",
        f"- ablation (xi = 0, no Ground-CNN): `{cfg.get('ablation_ckpt_path')}`",
        f"- data: `{cfg.data._target_}` at `{cfg.data.get('root')}`",
        "- SURF is not in free OpenCV builds: SIFT + RANSAC stands in for it.",
        "- ORB-VO and the ablation have no metric scale: reported after scale and 7-DoF alignment; "
        "ours is also reported without alignment (`none`: metric scale from the predicted camera height).",
        "",
        tables,
        "",
        "## Figures",
        "",
    ]
    lines += [f"![{p.stem}]({p.relative_to(out_dir)})" for p in figures]
    atomic_write_text(path, "\n".join(lines) + "\n")


def _log_to_wandb(cfg: DictConfig, metrics: dict, figures: list[Path]) -> None:
    if not cfg.get("logger") or "wandb" not in cfg.logger:
        return
    import wandb

    run = hydra.utils.instantiate(cfg.logger.wandb).experiment
    flat = {}

    def walk(prefix, node):
        for k, v in node.items():
            if k.startswith("_"):
                continue
            if isinstance(v, dict):
                walk(f"{prefix}{k}/", v)
            elif isinstance(v, (int, float)) and v is not None:
                flat[f"eval/{prefix}{k}"] = v

    walk("", metrics)
    run.log({**flat, **{f"eval/figures/{p.stem}": wandb.Image(str(p)) for p in figures}})
    wandb.finish()
