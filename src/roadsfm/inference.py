"""Loading a trained model and running it: the one place below training and evaluation that does either.

`load_model` rebuilds the RoadSfMModule a checkpoint was trained with; `ModelSpec` is what the checkpoint
says the model needs (working resolution, camera height, frame ids, normal prior, the training camera).
`Predictor` runs the three networks through fixed-signature wrappers (`DepthGraph`, `PoseGraph`,
`GroundGraph`: the graphs export.py writes) and turns their outputs into metric depth, the trajectory, the
road plane, the road homography and the bird's-eye view:

    predictor = Predictor.from_checkpoint("last.ckpt", device="cpu")
    result = predictor.predict(frames, K)   # frames (N, H, W, 3) uint8, K (3, 3) at that size
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Iterable, Iterator, Mapping
from contextlib import nullcontext
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from roadsfm.checkpoint import check_compatible, load_checkpoint
from roadsfm.geometry import plane_homography
from roadsfm.geometry.bev import BevGrid, bird_eye_view
from roadsfm.hardware import resolve_channels_last
from roadsfm.models.resnet import fold_batchnorm
from roadsfm.visualize import to_uint8

log = logging.getLogger(__name__)

PRECISIONS = ("32", "bf16")


# ---------------------------------------------------------------------------- what a checkpoint carries
@dataclass(frozen=True)
class ModelSpec:
    """What a checkpoint says its model needs.

    height, width: the working resolution it was trained at (None in checkpoints older than this field).
    camera_height: h_c in metres, the scale step's calibrated height.
    frame_ids: the training frame offsets, target first.
    normal_prior: N_bar, the calibrated normal the Ground-CNN's residuals turn (None without a Ground-CNN).
    K: (3, 3) intrinsics of the training camera at the working resolution (None where not recorded).
    """

    height: int | None
    width: int | None
    camera_height: float
    frame_ids: tuple[int, ...]
    normal_prior: tuple[float, float, float] | None
    K: tuple[tuple[float, ...], ...] | None = None

    @property
    def size(self) -> tuple[int, int] | None:
        return (self.height, self.width) if self.height and self.width else None

    @classmethod
    def from_checkpoint(cls, checkpoint: Mapping, path: str | os.PathLike) -> ModelSpec:
        config = checkpoint.get("roadsfm_config")
        if config is None:
            raise ValueError(f"checkpoint {path} carries no roadsfm_config: it was not written by this project's train.py")
        model = config.get("model", {})
        data = config.get("data") or {}
        ground = model.get("ground_net")
        prior = config.get("normal_prior") or (ground.get("normal_prior") if ground else None)
        K = data.get("K")
        return cls(
            height=data.get("height"),
            width=data.get("width"),
            camera_height=float(config.get("camera_height", model.get("camera_height"))),
            frame_ids=tuple(int(f) for f in (data.get("frame_ids") or model["frame_ids"])),
            normal_prior=tuple(float(x) for x in prior) if ground and prior is not None else None,
            K=tuple(tuple(float(x) for x in row) for row in K) if K is not None else None,
        )


def resolve_device(device: str | torch.device) -> torch.device:
    """torch.device of a `device` setting, with a clear error for a CUDA device this machine does not have."""
    try:
        resolved = torch.device(device)
    except RuntimeError as exc:
        raise ValueError(f"device={device!r} is not a device torch knows (cpu, cuda, cuda:N): {exc}") from exc
    if resolved.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={device} was asked for, but torch sees no CUDA device here")
    return resolved


WEIGHTS = ("averaged", "trained")


def load_model(path: str | os.PathLike, device: str | torch.device = "cpu", weights: str = "averaged"):
    """(RoadSfMModule in eval mode on `device`, ModelSpec) of a checkpoint written by train.py.

    weights: "averaged", the checkpoint's state_dict: the weight average where training kept one
    (callbacks.weight_averaging, roadsfm.averaging), the trained weights otherwise; "trained", the weights
    training reached (the checkpoint's current_model_state where it averaged, else its state_dict).

    Clear errors for a missing or foreign file, a checkpoint without the project's config, and weights
    that do not fit the config they came with (checkpoint.load_checkpoint / check_compatible).
    """
    if weights not in WEIGHTS:
        raise ValueError(f"weights must be one of {', '.join(WEIGHTS)}, got {weights!r}")
    import hydra
    from omegaconf import OmegaConf

    device = resolve_device(device)
    checkpoint = load_checkpoint(path)
    spec = ModelSpec.from_checkpoint(checkpoint, path)
    config = OmegaConf.create(checkpoint["roadsfm_config"])
    model = hydra.utils.instantiate(config.model, loss=config.loss, optimizer=None, scheduler=None)
    check_compatible(model, checkpoint, path)
    if weights == "trained" and "current_model_state" in checkpoint:
        model.load_state_dict(checkpoint["current_model_state"])
    else:
        model.load_state_dict(checkpoint["state_dict"])
    return model.eval().to(device), spec


def log_contradictions(spec: ModelSpec, given: Mapping[str, object], source: str) -> list[str]:
    """Log (and return) one warning per value in `given` (name -> value the user set) that contradicts the
    checkpoint's: height, width, camera_height, frame_ids or normal_prior."""
    mine = {"height": spec.height, "width": spec.width, "camera_height": spec.camera_height,
            "frame_ids": list(spec.frame_ids), "normal_prior": list(spec.normal_prior) if spec.normal_prior else None}
    messages = []
    for name, value in given.items():
        theirs = mine.get(name)
        if theirs is None or value is None:
            continue
        same = (np.allclose(np.asarray(value, float), np.asarray(theirs, float))
                if np.shape(value) == np.shape(theirs) else False)
        if not same:
            messages.append(f"{source} sets {name}={value}, but the checkpoint's model was trained with {theirs}")
    for message in messages:
        log.warning(message)
    return messages


# ---------------------------------------------------------------------------- flip post-processing
POST_PROCESS_EDGE = 0.05  # the fraction of the width at each side taken from one prediction alone


def post_process_disparity(disp: torch.Tensor, flipped: torch.Tensor, edge: float = POST_PROCESS_EDGE) -> torch.Tensor:
    """Blend a disparity map (B, 1, H, W) with the prediction for the mirrored image, flipped back (same shape):
    the post-processing of Godard et al. (CVPR 2017, Sec. 4) that Monodepth2's `--post_process` evaluates.

    The middle of the image is the mean of the two; the leftmost `edge` of the width is the flipped-back map
    alone and the rightmost `edge` the direct one alone, with linear ramps over the next `edge` of the width.
    Each side's border, which the network sees with the least context, comes from the pass in which that side
    was the other one.
    """
    if disp.shape != flipped.shape or disp.dim() != 4:
        raise ValueError(f"disp and flipped must be (B, 1, H, W) of one shape, got {tuple(disp.shape)} and {tuple(flipped.shape)}")
    if not 0.0 < edge < 0.25:
        raise ValueError(f"edge must be in (0, 0.25) of the width, got {edge}")
    width = disp.shape[-1]
    x = torch.linspace(0.0, 1.0, width, device=disp.device, dtype=disp.dtype)
    left = (1.0 - (x - edge) / edge).clamp(0.0, 1.0)  # 1 over the left border, ramping to 0 at 2 * edge
    right = left.flip(0)
    return right * disp + left * flipped + (1.0 - left - right) * 0.5 * (disp + flipped)


# ---------------------------------------------------------------------------- fixed-signature networks
class DepthGraph(nn.Module):
    """image (B, 3, H, W) in [0, 1] -> depth (B, 1, H, W) in the network's units (scale 0 of the Depth-CNN)."""

    def __init__(self, depth_net: nn.Module) -> None:
        super().__init__()
        self.depth_net = depth_net

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.depth_net.disp_to_depth(self.depth_net(image)[0].float())


class PoseGraph(nn.Module):
    """(image_prev, image_curr), both (B, 3, H, W) in [0, 1] -> T_{curr->prev} (B, 4, 4): points of the
    current frame into the previous one (the Pose-CNN's T_{t->t-1}, METHOD.md)."""

    def __init__(self, pose_net: nn.Module) -> None:
        super().__init__()
        self.pose_net = pose_net

    def forward(self, image_prev: torch.Tensor, image_curr: torch.Tensor) -> torch.Tensor:
        return self.pose_net.transform(image_curr, image_prev, source_before_target=True).float()


class GroundGraph(nn.Module):
    """image (B, 3, H, W) in [0, 1] -> (normal (B, 3) unit, height (B,) metres) of the road plane
    N^T P + h = 0 in the camera frame."""

    def __init__(self, ground_net: nn.Module) -> None:
        super().__init__()
        self.ground_net = ground_net

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.ground_net(image)
        return out["normal"].float(), out["height"].float()


class ScaledDepthGraph(nn.Module):
    """image -> (depth (B, 1, H, W) in the network's units, scale (B,) = h_c / h_t from the Ground-CNN):
    depth * scale is metres. The depth graph export.py writes."""

    def __init__(self, depth: DepthGraph, ground: GroundGraph, camera_height: float) -> None:
        super().__init__()
        self.depth, self.ground, self.camera_height = depth, ground, float(camera_height)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        _, height = self.ground(image)
        return self.depth(image), self.camera_height / height


def compile_frozen(graph: nn.Module):
    """`graph` (in eval mode, run under torch.no_grad) compiled by inductor with its parameters frozen as
    constants: one specialisation per input shape, each compiled on its first call."""
    return torch.compile(graph, dynamic=False, options={"freezing": True})


# ---------------------------------------------------------------------------- predictions
@dataclass
class FramePrediction:
    """What the model says about one frame of a sequence (native resolution unless said otherwise).

    depth (H, W) float32 metres; normal (3,), height (m) of the road plane (None without a Ground-CNN);
    prev_T_t (4, 4) T_{t->t-1} and H (3, 3) H_{t->t-1} in native pixels (None for frame 0);
    world_T_t (4, 4) camera-to-world of frame 0; bev (rows, cols, 3) uint8 where asked for;
    model_s: seconds spent in the networks for this frame.
    """

    index: int
    image: np.ndarray
    depth: np.ndarray
    normal: np.ndarray | None
    height: float | None
    prev_T_t: np.ndarray | None
    world_T_t: np.ndarray
    H: np.ndarray | None
    bev: np.ndarray | None = None
    model_s: float = 0.0


@dataclass
class SequencePrediction:
    """`Predictor.predict` over N frames: depth (N, H, W), poses (N, 4, 4) camera-to-world of frame 0,
    rel_poses (N-1, 4, 4) T_{t->t-1}, normals (N, 3), heights (N,), homographies (N-1, 3, 3) H_{t->t-1}
    in native pixels, bev (N, rows, cols, 3) uint8 (None where not asked for)."""

    depth: np.ndarray
    poses: np.ndarray
    rel_poses: np.ndarray
    normals: np.ndarray | None
    heights: np.ndarray | None
    homographies: np.ndarray | None
    bev: np.ndarray | None = None
    model_s: list[float] = field(default_factory=list)


def _to_chw_float(image, device) -> torch.Tensor:
    """(H, W, 3) uint8 (numpy or torch) or (3, H, W) float in [0, 1] -> (1, 3, H, W) float32 on device."""
    if isinstance(image, np.ndarray) and not image.flags.writeable:
        image = np.array(image)  # decoders hand out read-only arrays, which torch will not wrap
    tensor = torch.as_tensor(image)
    if tensor.dtype == torch.uint8:
        if tensor.dim() != 3 or tensor.shape[-1] != 3:
            raise ValueError(f"uint8 images must be (H, W, 3) RGB, got shape {tuple(tensor.shape)}")
        return tensor.to(device).permute(2, 0, 1)[None].float().div_(255.0)
    if tensor.dim() != 3 or tensor.shape[0] != 3:
        raise ValueError(f"float images must be (3, H, W) in [0, 1], got shape {tuple(tensor.shape)}")
    return tensor.to(device, torch.float32)[None]


class Predictor:
    """Depth, ego-motion, road plane, homography and bird's-eye view from a trained model.

    Args:
        model: a RoadSfMModule (`load_model`).
        spec: its ModelSpec; the working resolution must be known.
        device: where the networks run (`cpu`, `cuda`, `cuda:1`, ...).
        precision: `32`, or `bf16` for the networks under autocast (geometry stays float32).
        camera_height: h_c in metres for the scale step; None: the checkpoint's.
        post_process: also run the Depth-CNN on each mirrored frame and blend the two disparities
            (post_process_disparity, Monodepth2's `--post_process`): twice the depth cost, depth only.
        compile: run the three graphs through torch.compile with their weights frozen as constants (inductor
            folds the casts and pre-packs the convolutions): the same outputs to float rounding, faster per
            frame after a one-off compile for each input shape (BENCHMARKS.md, "Inference").
    """

    def __init__(self, model, spec: ModelSpec, device: str | torch.device = "cpu", precision: str | int = "32",
                 camera_height: float | None = None, compile: bool = False, post_process: bool = False) -> None:
        precision = str(precision)
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        self.device = resolve_device(device)
        if spec.size is None:
            raise ValueError("the checkpoint does not record its working resolution: pass a ModelSpec with height and width")
        self.spec = spec
        self.precision = precision
        self.model = model.eval().to(self.device)
        self.camera_height = float(spec.camera_height if camera_height is None else camera_height)
        if not self.camera_height > 0:
            raise ValueError(f"camera_height must be > 0 metres, got {camera_height!r}")
        self.model.camera_height = self.camera_height
        self.post_process = bool(post_process)
        # The graphs run inference copies with the encoders' BatchNorms folded into their convs (the same
        # outputs to float rounding, one pass fewer per feature map); `model` itself is left as trained.
        self.depth = DepthGraph(fold_batchnorm(model.depth_net))
        self.pose = PoseGraph(fold_batchnorm(model.pose_net))
        self.ground = GroundGraph(fold_batchnorm(model.ground_net)) if model.ground_net is not None else None
        # the layout the graphs run in: the model's explicit setting, or for `auto` the one that suits this
        # device and precision (roadsfm.hardware), whatever layout the module was trained in
        setting = getattr(model, "channels_last_setting", bool(getattr(model, "channels_last", False)))
        self._channels_last = resolve_channels_last(setting, self.device.type, precision == "bf16")
        layout = torch.channels_last if self._channels_last else torch.contiguous_format
        for graph in (self.depth, self.pose, self.ground):
            if graph is not None:
                graph.to(memory_format=layout)
        # what infer() calls: the graphs themselves (export.py traces those), or their compiled forms
        self.compiled = bool(compile)
        run = compile_frozen if self.compiled else (lambda graph: graph)
        self._run_depth, self._run_pose = run(self.depth), run(self.pose)
        self._run_ground = run(self.ground) if self.ground is not None else None

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, device: str | torch.device = "cpu", precision: str | int = "32",
                        camera_height: float | None = None, compile: bool = False, post_process: bool = False) -> Predictor:
        model, spec = load_model(path, device)
        if spec.size is None:
            raise ValueError(f"checkpoint {path} does not record its working resolution (written before checkpoints "
                             "carried it): build the Predictor from load_model's model with ModelSpec(height=, width=, ...)")
        return cls(model, spec, device, precision, camera_height, compile, post_process)

    @property
    def size(self) -> tuple[int, int]:
        """The working resolution (H, W)."""
        return self.spec.size

    def autocast(self):
        if self.precision == "bf16":
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return nullcontext()

    def _layout(self, x: torch.Tensor) -> torch.Tensor:
        return x.contiguous(memory_format=torch.channels_last) if self._channels_last else x

    # -------------------------------------------------------------- the hot path (working resolution)
    @torch.no_grad()
    def infer(self, target: torch.Tensor, source: torch.Tensor | None = None, K: torch.Tensor | None = None) -> dict:
        """The networks on target frames (B, 3, h, w) in [0, 1] at the working resolution, with their previous
        frames `source` (B, 3, h, w) where given, on this predictor's device.

        Returns float32 tensors: raw_depth (B, 1, h, w) in the network's units; depth, metric where a
        Ground-CNN gives the scale (raw_depth h_c / h_t); normal (B, 3), height (B,) (None without a
        Ground-CNN); s_T_t (B, 4, 4) T_{t->t-1} (None without a source); H (B, 3, 3) H_{t->t-1} (float64) for
        the intrinsics K (B, 3, 3) of the pixels it should map (None without K, a source or a Ground-CNN).
        """
        if target.dim() != 4 or target.shape[1] != 3:
            raise ValueError(f"target must have shape (B, 3, H, W), got {tuple(target.shape)}")
        if source is not None and source.shape != target.shape:
            raise ValueError(f"source must have the target's shape {tuple(target.shape)}, got {tuple(source.shape)}")
        target = self._layout(target)
        out: dict = {"normal": None, "height": None, "s_T_t": None, "H": None}
        with self.autocast():
            out["raw_depth"] = self._depth(target)
            if self._run_ground is not None:
                out["normal"], out["height"] = self._run_ground(target)
            if source is not None:
                out["s_T_t"] = self._run_pose(self._layout(source), target)
        if out["height"] is not None:
            out["depth"] = out["raw_depth"] * (self.camera_height / out["height"]).view(-1, 1, 1, 1)
        else:
            out["depth"] = out["raw_depth"]
        if K is not None and out["s_T_t"] is not None and out["normal"] is not None:
            # in float64: native pixels reach ~1e3, where float32 would round H p by ~1e-4 px
            out["H"] = plane_homography(K.double(), out["s_T_t"].double(), out["normal"].double(), out["height"].double())
        return out

    def _depth(self, target: torch.Tensor) -> torch.Tensor:
        """The Depth-CNN's depth (B, 1, h, w), flip post-processed where this predictor does so."""
        if not self.post_process:
            return self._run_depth(target)
        direct, mirrored = self._run_depth(torch.cat([target, target.flip(-1)])).chunk(2)  # float32, as DepthGraph returns
        return 1.0 / post_process_disparity(1.0 / direct, 1.0 / mirrored.flip(-1))

    def to_working(self, image: torch.Tensor) -> torch.Tensor:
        """Images (B, 3, H0, W0) in [0, 1] resized to the working resolution as training resized them."""
        if tuple(image.shape[-2:]) == self.size:
            return image
        resized = F.interpolate(image, size=self.size, mode="bilinear", align_corners=False, antialias=True)
        return resized.clamp_(0.0, 1.0)

    # -------------------------------------------------------------- sequences (native resolution)
    def stream(self, frames: Iterable, K: np.ndarray, bev: BevGrid | None = None) -> Iterator[FramePrediction]:
        """Predictions frame by frame over consecutive frames ((H, W, 3) uint8 or (3, H, W) float in [0, 1], all
        of one size) with intrinsics K (3, 3) at that size. Only the previous frame is kept (constant memory)."""
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K must be a (3, 3) matrix, got shape {K.shape}")
        K_native = torch.as_tensor(K, dtype=torch.float64, device=self.device)[None]
        previous, world_T_t, native = None, np.eye(4), None
        for index, frame in enumerate(frames):
            image = _to_chw_float(frame, self.device)
            if native is None:
                native = tuple(image.shape[-2:])
            elif tuple(image.shape[-2:]) != native:
                raise ValueError(f"frame {index} is {image.shape[-1]}x{image.shape[-2]}, but frame 0 is "
                                 f"{native[1]}x{native[0]}: all frames of a sequence must have one size")
            work = self.to_working(image)
            start = time.perf_counter()
            out = self.infer(work, previous, K_native if previous is not None else None)
            if self.device.type == "cuda":
                torch.cuda.synchronize(self.device)
            model_s = time.perf_counter() - start
            previous = work
            prev_T_t = None
            if out["s_T_t"] is not None:
                prev_T_t = out["s_T_t"][0].double().cpu().numpy()
                world_T_t = world_T_t @ prev_T_t
                # float32 rotations chained over a long video drift off SO(3): project back (nearest rotation)
                U, _, Vt = np.linalg.svd(world_T_t[:3, :3])
                world_T_t[:3, :3] = U @ Vt
            view = None
            if bev is not None and out["normal"] is not None:
                view = self.bird_eye_view(image, K_native, out["normal"], out["height"], bev)
            yield FramePrediction(
                index=index,
                image=frame if isinstance(frame, np.ndarray) and frame.dtype == np.uint8 else to_uint8(image[0]),
                depth=self.depth_to_native(out["depth"], native)[0, 0].cpu().numpy(),
                normal=out["normal"][0].double().cpu().numpy() if out["normal"] is not None else None,
                height=float(out["height"][0]) if out["height"] is not None else None,
                prev_T_t=prev_T_t,
                world_T_t=world_T_t.copy(),
                H=out["H"][0].double().cpu().numpy() if out["H"] is not None else None,
                bev=view,
                model_s=model_s,
            )

    def predict(self, images, K: np.ndarray, bev: BevGrid | None = BevGrid()) -> SequencePrediction:
        """Predictions for consecutive frames `images` ((N, H, W, 3) uint8 or (N, 3, H, W) float in [0, 1])
        with intrinsics K (3, 3) at their size, with bird's-eye views over `bev` (None: none); see
        SequencePrediction."""
        if len(images) == 0:
            raise ValueError("images holds no frame")
        frames = list(self.stream(images, K, bev))
        ground = frames[0].normal is not None
        return SequencePrediction(
            depth=np.stack([f.depth for f in frames]),
            poses=np.stack([f.world_T_t for f in frames]),
            rel_poses=np.stack([f.prev_T_t for f in frames[1:]]) if len(frames) > 1 else np.zeros((0, 4, 4)),
            normals=np.stack([f.normal for f in frames]) if ground else None,
            heights=np.array([f.height for f in frames]) if ground else None,
            homographies=np.stack([f.H for f in frames[1:]]) if ground and len(frames) > 1 else None,
            bev=np.stack([f.bev for f in frames]) if bev is not None and ground else None,
            model_s=[f.model_s for f in frames],
        )

    @staticmethod
    def depth_to_native(depth: torch.Tensor, native: tuple[int, int]) -> torch.Tensor:
        """Depth (B, 1, h, w) resized to native (H0, W0) as disparity (Monodepth2's and the Eigen protocol's rule)."""
        if tuple(depth.shape[-2:]) == tuple(native):
            return depth
        disp = F.interpolate(1.0 / depth, size=native, mode="bilinear", align_corners=False)
        return 1.0 / disp

    @staticmethod
    def bird_eye_view(image: torch.Tensor, K: torch.Tensor, normal: torch.Tensor, height: torch.Tensor,
                      grid: BevGrid) -> np.ndarray:
        """(rows, cols, 3) uint8 BEV of one native image (1, 3, H, W) through the plane (geometry.bev)."""
        view, _ = bird_eye_view(image, K.to(normal.dtype), normal, height, grid)
        return to_uint8(view[0])


__all__ = [
    "BevGrid", "DepthGraph", "FramePrediction", "GroundGraph", "ModelSpec", "PoseGraph", "Predictor",
    "ScaledDepthGraph", "SequencePrediction", "load_model", "log_contradictions",
]
