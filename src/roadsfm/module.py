"""The LightningModule: owns the Depth-, Pose- and Ground-CNN and the optimizer, delegates losses.

E = mu E_p + lambda E_s + xi E_h (METHOD.md) + road_depth E_r + vertical E_v + step_sweep E_t + vehicle_contact E_c
(losses.road_depth, losses.vertical, losses.step_sweep, losses.vehicle_contact: this project's additions; 0 under
loss=paper).
Networks may run under bf16 autocast; geometry and losses always run in float32.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields

import lightning as L
from lightning.pytorch.utilities import rank_zero_warn
import torch
import torch.nn.functional as F
from omegaconf import DictConfig, OmegaConf

from roadsfm.geometry import plane_homography, warp_by_depth, warp_by_depths
from roadsfm.hardware import check_channels_last, resolve_channels_last
from roadsfm.losses import (
    apply_scale,
    height_prior_loss,
    homography_loss,
    identity_error,
    lateral_motion_loss,
    ROUTINGS,
    min_reprojection_losses,
    reprojection_loss,
    road_depth_loss,
    vehicle_contact_loss,
    road_forward,
    smoothness_loss,
    step_sweep_loss,
    sweep_grids,
    sweep_step_length,
    vertical_loss,
)
from roadsfm.metrics import TrainingValidationMetrics
from roadsfm.optimization import apply_lr_scale, check_lr_scale, check_resumed_groups, parameter_groups
from roadsfm.visualize import log_images, validation_panels

SCALE_MODES = ("height", "none")
NONFINITE_POLICIES = ("raise", "skip")
LOGGED_TERMS = ("photometric", "smoothness", "homography", "road_depth", "lateral", "vertical", "step_sweep",
                "vehicle_contact", "height_prior")


@dataclass(frozen=True)
class LossSettings:
    """The loss weights and options of the `loss` config group (paper Sec. 3.3, METHOD.md).

    These defaults are the paper's energy (conf/loss/paper.yaml) for a module built in Python; the
    config a user trains with, conf/loss/default.yaml, adds E_r (road_depth 0.1, routing and cut-off there).
    """

    mu: float = 1.0
    smoothness: float = 1e-3  # the paper's lambda; the config key is `lambda`
    xi: float = 0.1
    alpha: float = 0.85
    scale_mode: str = "height"
    automask: bool = True
    # The road depth-plane consistency E_r (losses.road_depth), not in the paper: 0 is the paper's E.
    road_depth: float = 0.0
    road_depth_routing: str = "plane"  # plane | both | depth: which networks E_r trains
    road_depth_ramp_steps: int = 0  # the weight rises linearly from 0 over this many optimizer steps
    road_depth_max_m: float = 40.0  # road pixels whose plane-induced depth is beyond this are left out
    # The lateral motion prior E_l (losses.motion), not in the paper: a car does not slide sideways.
    lateral: float = 0.0
    # The vertical-structure term E_v (losses.vertical), not in the paper: the Ground-CNN's normal
    # against the up direction of each frame's walls and poles (its label, data.vertical_labels).
    vertical: float = 0.0
    # The road step sweep E_t (losses.step_sweep), not in the paper: the Pose-CNN's step along the road against
    # the length whose homography best fits the road, searched over a grid with the rotation's yaw.
    step_sweep: float = 0.0
    step_sweep_max_m: float = 3.0
    step_sweep_resolution_m: float = 0.1
    step_sweep_rotation_deg: float = 1.0
    step_sweep_rotation_resolution_deg: float = 0.25
    step_sweep_downsample: int = 2
    # The vehicle contact ceiling E_c (losses.vehicle_contact), not in the paper: a vehicle pixel's depth at most
    # where the ray of its column's lowest vehicle pixel meets the Ground-CNN's plane (masks: data.vehicle_masks).
    vehicle_contact: float = 0.0
    vehicle_contact_max_height_m: float = 1.4  # the pixels bounded: up to this height above the ground there
    vehicle_contact_max_m: float = 40.0  # columns whose ceiling lies beyond this are left out
    # The height prior E_a (losses.scale), not in the paper: the batch's mean h_t near the calibrated h_c, which
    # holds the gauge that D and h_t otherwise share.
    height_prior: float = 0.0
    height_prior_sd_m: float = 0.05

    def __post_init__(self) -> None:
        if self.scale_mode not in SCALE_MODES:
            raise ValueError(f"loss.scale_mode must be one of {SCALE_MODES}, got {self.scale_mode!r}")
        if self.road_depth_routing not in ROUTINGS:
            raise ValueError(f"loss.road_depth_routing must be one of {ROUTINGS}, got {self.road_depth_routing!r}")
        if not (isinstance(self.road_depth_ramp_steps, int) and self.road_depth_ramp_steps >= 0):
            raise ValueError(f"loss.road_depth_ramp_steps must be an integer >= 0, got {self.road_depth_ramp_steps!r}")
        if not (isinstance(self.road_depth_max_m, (int, float)) and self.road_depth_max_m > 0):
            raise ValueError(f"loss.road_depth_max_m must be > 0 metres, got {self.road_depth_max_m!r}")
        if not (isinstance(self.step_sweep_downsample, int) and not isinstance(self.step_sweep_downsample, bool)
                and self.step_sweep_downsample >= 1):
            raise ValueError(f"loss.step_sweep_downsample must be an integer >= 1, got {self.step_sweep_downsample!r}")
        sweep_grids(self.step_sweep_max_m, self.step_sweep_resolution_m, self.step_sweep_rotation_deg,
                    self.step_sweep_rotation_resolution_deg)
        for name in ("vehicle_contact_max_height_m", "vehicle_contact_max_m", "height_prior_sd_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0):
                raise ValueError(f"loss.{name} must be > 0 metres, got {value!r}")
        for name in ("mu", "smoothness", "xi", "road_depth", "lateral", "vertical", "step_sweep", "vehicle_contact",
                     "height_prior"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                key = "lambda" if name == "smoothness" else name
                raise ValueError(f"loss.{key} must be a finite number >= 0, got {value!r}")
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"loss.alpha must lie in [0, 1], got {self.alpha!r}")

    @classmethod
    def from_mapping(cls, cfg: Mapping | None) -> LossSettings:
        """Build from a config mapping whose smoothness weight is spelled `lambda`, as in the paper."""
        if cfg is None:
            return cls()
        data = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
        if "lambda" in data:
            data["smoothness"] = data.pop("lambda")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown loss option(s) {unknown}; known: {sorted(known - {'smoothness'}) + ['lambda']}")
        return cls(**data)


class RoadSfMModule(L.LightningModule):
    """Depth-CNN + Pose-CNN + Ground-CNN trained with photometric, smoothness and road-homography losses.

    Args:
        depth_net: roadsfm.models.DepthNet (image -> 4 disparity scales).
        pose_net: roadsfm.models.PoseNet (pair -> T_{t->s}).
        ground_net: roadsfm.models.GroundNet (image -> normal, height), or None for the
            Monodepth2-equivalent ablation (then xi must be 0 and scale_mode `none`).
        loss: mapping with mu, lambda, xi, alpha, scale_mode, automask.
        optimizer: a partial taking the parameters (Hydra `_partial_: true`).
        scheduler: a partial taking the optimizer, or None.
        frame_ids: frame offsets of the samples, target first (default [0, -1, 1]).
        camera_height: h_c, the calibrated camera height in metres used by the scale step.
        nonfinite: `raise` stops with the step and term named; `skip` skips the batch. Gradients are
            checked too, before each optimizer step: a finite loss can still have a NaN gradient (a
            masked-out division by zero), which Adam would write into the weights. `raise` names the
            networks, `skip` drops that step's gradients (Adam leaves every weight as it was).
        log_images_every_n_epochs: how often the first validation batch is drawn into the logger.
        channels_last: run the CNNs in channels-last memory format (true), NCHW (false), or `auto`:
            decided when training starts (`setup`) by roadsfm.hardware.prefer_channels_last from the
            Trainer's device and precision (channels-last on GPUs and for bf16 on a CPU with native bf16,
            NCHW for float32 on a CPU).
        compile_photometric: torch.compile the fused photometric loss (SSIM, L1 and the minimum over
            sources, all scales at once), the largest elementwise cost of a step; a one-off compile
            of 30-80 s on 2 CPU cores (cached by inductor for later runs), and again for each new
            batch shape (e.g. validation). Only the fused path is compiled.
        ground_warmup_steps: for this many optimizer steps the Ground-CNN's per-frame residuals are
            held (the plane stays at the calibrated prior, plus the learned mounting, which E_v alone
            trains; the other losses see the plane detached) while the homography loss pulls the
            Pose-CNN's translation to metric scale; then it trains with the rest. 0: from the first
            step (the paper).
        fused_photometric: warp every source with every scale's depth in one sampling call and score
            them in one pass that filters the target's SSIM moments once (`geometry.warp_by_depths`,
            `losses.min_reprojection_losses`); False: the plain loop, scale by scale and source by
            source. Both give the same losses and gradients to float rounding (tests/test_fused_losses.py).
        ground_unflipped: the Ground-CNN sees a horizontally flipped training sample mirrored back, and its
            plane is mirrored to the flipped sample's camera (n_x -> -n_x, geometry.camera.flip_intrinsics);
            the depth and pose still train on the flipped images. A camera's mounting roll is one constant
            for all unflipped frames; seen flipped half the time its sign flips with the image, so under flip
            augmentation a constant roll offset gets no net gradient. False: the Ground-CNN sees the flipped
            images as the other networks do.
        lr_scale: {module prefix: factor} on the optimizer's lr for the parameters under that submodule
            (`pose_net`, `pose_net.encoder`, ...; roadsfm.optimization, conf/optim's `lr_scale`); None or {}:
            one lr for all, the paper's.
    """

    def __init__(
        self,
        depth_net: torch.nn.Module,
        pose_net: torch.nn.Module,
        ground_net: torch.nn.Module | None,
        loss: Mapping | None = None,
        optimizer: Callable | None = None,
        scheduler: Callable | None = None,
        frame_ids: Sequence[int] = (0, -1, 1),
        camera_height: float = 1.65,
        nonfinite: str = "raise",
        log_images_every_n_epochs: int = 1,
        channels_last: bool | str = "auto",
        compile_photometric: bool = False,
        ground_warmup_steps: int = 0,
        fused_photometric: bool = True,
        ground_unflipped: bool = True,
        lr_scale: Mapping[str, float] | None = None,
    ) -> None:
        super().__init__()
        self.loss_settings = LossSettings.from_mapping(loss)
        self.lr_scale = check_lr_scale(lr_scale)
        frame_ids = [int(f) for f in frame_ids]
        if not frame_ids or frame_ids[0] != 0 or len(set(frame_ids)) != len(frame_ids) or len(frame_ids) < 2:
            raise ValueError(f"frame_ids must start with the target 0 and list distinct source offsets, got {frame_ids}")
        if nonfinite not in NONFINITE_POLICIES:
            raise ValueError(f"nonfinite must be one of {NONFINITE_POLICIES}, got {nonfinite!r}")
        if not (isinstance(ground_warmup_steps, int) and ground_warmup_steps >= 0):
            raise ValueError(f"ground_warmup_steps must be an integer >= 0, got {ground_warmup_steps!r}")
        if not camera_height > 0:
            raise ValueError(f"camera_height must be > 0 metres, got {camera_height!r}")
        settings = self.loss_settings
        if ground_net is None and (
            settings.xi > 0 or settings.road_depth > 0 or settings.vertical > 0 or settings.step_sweep > 0
            or settings.vehicle_contact > 0 or settings.height_prior > 0 or settings.scale_mode != "none"
        ):
            raise ValueError(
                "without a Ground-CNN (model.ground_net=null) the homography loss, the road depth-plane term, the "
                "vertical-structure term, the road step sweep, the vehicle contact ceiling, the height prior and the "
                "height scale step are undefined: set loss.xi=0, loss.road_depth=0, loss.vertical=0, loss.step_sweep=0, "
                "loss.vehicle_contact=0, loss.height_prior=0 and loss.scale_mode=none (got "
                f"xi={settings.xi}, road_depth={settings.road_depth}, vertical={settings.vertical}, "
                f"step_sweep={settings.step_sweep}, vehicle_contact={settings.vehicle_contact}, "
                f"height_prior={settings.height_prior}, scale_mode={settings.scale_mode!r})"
            )
        self.depth_net = depth_net
        self.pose_net = pose_net
        self.ground_net = ground_net
        self.optimizer_factory = optimizer
        self.scheduler_factory = scheduler
        self.frame_ids = frame_ids
        self.camera_height = float(camera_height)
        self.nonfinite = nonfinite
        self.log_images_every_n_epochs = int(log_images_every_n_epochs)
        self.channels_last_setting = check_channels_last(channels_last)
        self.channels_last = False
        self.ground_warmup_steps = int(ground_warmup_steps)
        if channels_last is True:
            self.set_channels_last(True)
        self.fused_photometric = bool(fused_photometric)
        self.ground_unflipped = bool(ground_unflipped)
        self.reprojection_fn = torch.compile(min_reprojection_losses, dynamic=False) if compile_photometric else min_reprojection_losses
        # plain types only: checkpoints must load with torch.load(weights_only=True)
        self.save_hyperparameters(
            {
                "loss": {f.name: getattr(self.loss_settings, f.name) for f in fields(LossSettings)},
                "frame_ids": frame_ids,
                "camera_height": self.camera_height,
                "nonfinite": nonfinite,
                "ground_net": ground_net is not None,
            }
        )
        self.val_metrics = TrainingValidationMetrics()
        # The config that built this module (set by roadsfm.training.build_model), stored in every
        # checkpoint so that evaluate.py can rebuild the networks from the checkpoint alone.
        self.build_config: dict | None = None

    def set_channels_last(self, enabled: bool) -> None:
        """Put the networks' 4-D weights (and the inputs `_layout` gives them) in channels-last or NCHW."""
        self.channels_last = bool(enabled)
        self.to(memory_format=torch.channels_last if self.channels_last else torch.contiguous_format)

    def setup(self, stage: str) -> None:
        # Before the strategy moves the module to its device (and wraps it for DDP): the layout of
        # `channels_last: auto` follows the Trainer's device and precision (roadsfm.hardware).
        if self.channels_last_setting == "auto":
            bf16 = str(self.trainer.precision).startswith("bf16")
            self.set_channels_last(resolve_channels_last("auto", self.trainer.strategy.root_device.type, bf16))

    # ------------------------------------------------------------------ inference
    def forward(self, images: torch.Tensor, flipped: torch.Tensor | None = None) -> dict[str, torch.Tensor | list[torch.Tensor]]:
        """Network outputs for frames (B, F, 3, H, W) in [0, 1], target at index 0 (docs/DESIGN.md).

        flipped: (B,) bool, the samples that were mirrored by flip augmentation (the batch's `flipped`);
        with ground_unflipped the Ground-CNN sees them mirrored back (None: no sample is mirrored).

        Returns disp (4 scales, each at its own resolution), raw_depth (4 full-resolution depths,
        one per scale), depth (the same after the scale step of the loss scale mode),
        s_T_t (B, F-1, 4, 4), normal (B, 3) and height (B,) (None without a Ground-CNN).
        """
        if images.dim() != 5 or images.shape[1] != len(self.frame_ids) or images.shape[2] != 3:
            raise ValueError(
                f"images must have shape (B, {len(self.frame_ids)}, 3, H, W) for frame_ids {self.frame_ids}, "
                f"got {tuple(images.shape)}"
            )
        target = self._layout(images[:, 0])
        disps = self.depth_net(target)
        # both pairs in one Pose-CNN pass: one large batch keeps the CPU's matrix units busy
        before = [fid < 0 for fid in self.frame_ids[1:]]
        out: dict = {"disp": disps, "s_T_t": self.pose_net.transforms(target, images[:, 1:], before).float()}
        if self.ground_net is not None:
            out["normal"], out["height"], out["normal_vertical"] = self._plane(target, flipped)
        else:
            out["normal"] = out["height"] = out["normal_vertical"] = None
        size = target.shape[-2:]
        out["raw_depth"] = [self._full_res_depth(d, size) for d in disps]
        out["depth"] = [self._scaled(d, out["height"]) for d in out["raw_depth"]]
        return out

    def _plane(self, target: torch.Tensor, flipped: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The Ground-CNN's (normal (B, 3), height (B,), normal for E_v (B, 3)) in each sample's own camera,
        flipped or not. In the warm-up with E_v the first two are detached and only the third carries gradient."""
        mirrored = flipped is not None and self.ground_unflipped and bool(flipped.any())
        if mirrored:
            flip = flipped.view(-1, 1, 1, 1).to(target.device)
            target = torch.where(flip, target.flip(-1), target)
        ground = self._ground(target)
        normal, height = ground["normal"].float(), ground["height"].float()
        if mirrored:
            sign = torch.ones_like(normal)
            sign[:, 0] = torch.where(flipped.to(normal.device), -1.0, 1.0)
            normal = normal * sign
        if self.holding_ground and self.loss_settings.vertical > 0:
            return normal.detach(), height.detach(), normal
        return normal, height, normal

    def _ground(self, target: torch.Tensor) -> dict[str, torch.Tensor]:
        if not self.holding_ground:
            return self.ground_net(target)
        single = self._trainer is None or self.trainer.world_size == 1
        mounting = getattr(self.ground_net, "mounting", None)
        if self.loss_settings.vertical > 0 and mounting is not None:
            # E_v trains the mounting in the warm-up: one offset for every frame keeps the plane that the
            # other losses see steady while the translation takes its metric scale
            if single:
                return self.ground_net(target, per_frame_gradient=False)
            out = self.ground_net(target)  # DDP: every parameter in the backward, the per-frame part at zero gradient
            return self.ground_net.plane((out["residuals"] - mounting).detach() + 0.0 * out["residuals"] + mounting)
        if single:
            with torch.no_grad():  # no backward through the held network: a cheaper step
                return self.ground_net(target)
        # Under DDP every parameter must take part in the backward: a zero gradient holds it (plain Adam).
        return {k: v.detach() + 0.0 * v for k, v in self.ground_net(target).items()}

    @property
    def holding_ground(self) -> bool:
        """True while training is in the Ground-CNN's warm-up (`ground_warmup_steps`)."""
        return self.training and self.global_step < self.ground_warmup_steps

    def _layout(self, image: torch.Tensor) -> torch.Tensor:
        return image.contiguous(memory_format=torch.channels_last) if self.channels_last else image

    def _full_res_depth(self, disp: torch.Tensor, size) -> torch.Tensor:
        # Monodepth2 v2: every scale is upsampled to full resolution before warping.
        disp = disp.float()
        if disp.shape[-2:] != size:
            disp = F.interpolate(disp, size=size, mode="bilinear", align_corners=False)
        return self.depth_net.disp_to_depth(disp)

    def _scaled(self, depth: torch.Tensor, height: torch.Tensor | None) -> torch.Tensor:
        if self.loss_settings.scale_mode == "none" or height is None:
            return depth
        return apply_scale(depth, height, self.camera_height, self.loss_settings.scale_mode)

    # ------------------------------------------------------------------ losses
    def compute_losses(self, batch: Mapping[str, torch.Tensor], out: Mapping) -> dict[str, torch.Tensor]:
        """All loss terms in float32 for a batch and the network outputs of `forward`."""
        s = self.loss_settings
        with torch.autocast(device_type=self.device.type, enabled=False):
            images = batch["image"].float()
            target, sources = images[:, 0], images[:, 1:]
            K, inv_K = batch["K"].float(), batch["inv_K"].float()
            terms = {
                "photometric": self.photometric_loss(target, sources, K, inv_K, out),
                "smoothness": self._smoothness_loss(target, out["disp"]),
            }
            if self.ground_net is not None:
                homog, pixels = [], []
                valid = batch.get("road_mask_valid")
                for j in range(sources.shape[1]):
                    H = plane_homography(K, out["s_T_t"][:, j], out["normal"], out["height"])
                    loss_h, _, weight = homography_loss(target, sources[:, j], H, batch["road_mask"].float(), valid)
                    homog.append(loss_h)
                    pixels.append(weight.sum())
                terms["homography"] = torch.stack(homog).mean()
                terms["homography_pixels"] = torch.stack(pixels).mean().detach()
            else:
                terms["homography"] = target.new_zeros(())
            terms["total"] = s.mu * terms["photometric"] + s.smoothness * terms["smoothness"] + s.xi * terms["homography"]
            if self.ground_net is not None and s.road_depth > 0:
                # the network's depth D with the Ground-CNN's h_t: the same residual as s D with h_c
                terms["road_depth"] = road_depth_loss(
                    out["raw_depth"][0], out["normal"], out["height"], inv_K, batch["road_mask"].float(),
                    batch.get("road_mask_valid"), routing=s.road_depth_routing, max_plane_depth=s.road_depth_max_m,
                ).loss
                terms["total"] = terms["total"] + self.road_depth_weight * terms["road_depth"]
            if self.ground_net is not None and s.vehicle_contact > 0:
                if "vehicle_mask" not in batch:
                    raise ValueError("loss.vehicle_contact > 0 needs the frames' vehicle masks: set data.vehicle_masks=true "
                                     "(the data configs set it from loss.vehicle_contact) or loss.vehicle_contact=0")
                # the network's depth D with the Ground-CNN's h_t, as E_r
                terms["vehicle_contact"] = vehicle_contact_loss(
                    out["raw_depth"][0], out["normal"], out["height"], inv_K, batch["vehicle_mask"].float(),
                    batch.get("vehicle_mask_valid"), max_height_m=s.vehicle_contact_max_height_m,
                    max_plane_depth=s.vehicle_contact_max_m,
                ).loss
                terms["total"] = terms["total"] + s.vehicle_contact * terms["vehicle_contact"]
            if self.ground_net is not None and s.height_prior > 0:
                terms["height_prior"] = height_prior_loss(out["height"], self.camera_height, s.height_prior_sd_m)
                terms["total"] = terms["total"] + s.height_prior * terms["height_prior"]
            if self.ground_net is not None and s.step_sweep > 0:
                terms["step_sweep"], terms["step_sweep_trusted"] = self._step_sweep_loss(target, sources, K, batch, out)
                terms["total"] = terms["total"] + s.step_sweep * terms["step_sweep"]
            if s.lateral > 0:
                terms["lateral"] = lateral_motion_loss(out["s_T_t"])
                terms["total"] = terms["total"] + s.lateral * terms["lateral"]
            if self.ground_net is not None and s.vertical > 0:
                if "vertical_normal" not in batch:
                    raise ValueError("loss.vertical > 0 needs the frames' vertical labels: set data.vertical_labels=true "
                                     "(the data configs set it from loss.vertical) or loss.vertical=0")
                terms["vertical"] = vertical_loss(out["normal_vertical"], batch["vertical_normal"].float(),
                                                  batch["vertical_valid"].bool())
                terms["total"] = terms["total"] + s.vertical * terms["vertical"]
        return terms

    @property
    def road_depth_weight(self) -> float:
        """The weight of E_r at this optimizer step: loss.road_depth, ramped up over road_depth_ramp_steps."""
        s = self.loss_settings
        if s.road_depth_ramp_steps == 0:
            return s.road_depth
        return s.road_depth * min(1.0, self.global_step / s.road_depth_ramp_steps)

    def _step_sweep_loss(self, target, sources, K, batch, out) -> tuple[torch.Tensor, torch.Tensor]:
        """E_t averaged over the sources, and the fraction of samples whose sweep was trusted (detached)."""
        s = self.loss_settings
        lengths, offsets = sweep_grids(s.step_sweep_max_m, s.step_sweep_resolution_m, s.step_sweep_rotation_deg,
                                       s.step_sweep_rotation_resolution_deg)
        mask = batch["road_mask"].float()
        valid = batch.get("road_mask_valid")
        if valid is not None:
            mask = mask * valid.to(mask.dtype).view(-1, 1, 1, 1)
        losses, trusted = [], []
        for j, fid in enumerate(self.frame_ids[1:]):
            s_T_t = out["s_T_t"][:, j]
            forward = road_forward(out["normal"], fid < 0)
            sweep = sweep_step_length(target, sources[:, j], K, s_T_t[:, :3, :3], forward, out["normal"], out["height"],
                                      mask, lengths, yaw_deg=offsets, downsample=s.step_sweep_downsample)
            losses.append(step_sweep_loss(s_T_t, sweep, forward, source_before_target=fid < 0))
            trusted.append(sweep.trusted.float().mean())
        return torch.stack(losses).mean(), torch.stack(trusted).mean()

    def photometric_identity(self, target, sources) -> torch.Tensor | None:
        """The auto-mask's error of the unwarped sources (B, S, H, W), None where the auto-mask is off. It does
        not depend on the depth or the pose."""
        return identity_error(target, sources, self.loss_settings.alpha) if self.loss_settings.automask else None

    def photometric_loss(self, target, sources, K, inv_K, out, identity=None) -> torch.Tensor:
        """E_p: the auto-masked minimum reprojection loss of each scale's full-resolution depth, averaged over scales.

        target (B, 3, H, W), sources (B, S, 3, H, W), K / inv_K (B, 3, 3); out holds "depth" (a list of
        (B, 1, H, W) full-resolution depths, `forward`'s) and "s_T_t" (B, S, 4, 4). identity: the batch's
        `photometric_identity`, for a caller that scores several poses or depths of one batch (`diagnose yaw`);
        None computes it."""
        s = self.loss_settings
        # the unwarped sources' error does not depend on the scale: computed once, not once per scale
        if identity is None:
            identity = self.photometric_identity(target, sources)
        if self.fused_photometric:
            warped = warp_by_depths(sources, torch.stack(out["depth"], dim=1), K, inv_K, out["s_T_t"])
            return self.reprojection_fn(target, warped, identity, s.alpha).mean()
        # the plain path, one scale and one source at a time (the reference the fused path is tested against)
        per_scale = []
        for depth in out["depth"]:
            warped = torch.stack(
                [warp_by_depth(sources[:, j], depth, K, inv_K, out["s_T_t"][:, j])[0] for j in range(sources.shape[1])],
                dim=1,
            )
            loss, _ = reprojection_loss(target, warped, sources, s.alpha, s.automask, identity=identity)
            per_scale.append(loss)
        return torch.stack(per_scale).mean()

    def _smoothness_loss(self, target: torch.Tensor, disps: Sequence[torch.Tensor]) -> torch.Tensor:
        """E_s at each disparity's own resolution, divided by 2^scale (Monodepth2), averaged over scales."""
        per_scale = []
        for scale, disp in enumerate(disps):
            image = target if disp.shape[-2:] == target.shape[-2:] else F.interpolate(target, size=disp.shape[-2:], mode="area")
            per_scale.append(smoothness_loss(disp.float(), image) / (2**scale))
        return torch.stack(per_scale).mean()

    def _check_finite(self, terms: Mapping[str, torch.Tensor]) -> bool:
        bad = [name for name, value in terms.items() if not torch.isfinite(value).all()]
        if not bad:
            return True
        self._nonfinite("loss", ": " + ", ".join(f"{name} = {terms[name].item()}" for name in bad), "batches", "batch")
        return False

    def on_before_optimizer_step(self, optimizer) -> None:
        # A NaN or inf anywhere makes a tensor's sum non-finite: one read of each gradient and one sync a
        # step (16 ms for the quickstart's 38.5M parameters on one CPU thread, against 180 ms for isfinite)
        sums = {name: p.grad.sum() for name, p in self.named_parameters() if p.grad is not None}
        if not sums or bool(torch.stack(list(sums.values())).isfinite().all()):
            return
        nets = sorted({name.split(".")[0] for name, total in sums.items() if not bool(total.isfinite())})
        self._nonfinite("gradient", " in " + ", ".join(nets), "steps", "optimizer step")
        for p in self.parameters():
            p.grad = None

    def _nonfinite(self, what: str, detail: str, such: str, skipped: str) -> None:
        """The `nonfinite` policy for a non-finite `what` (loss, gradient): raise naming the step, or
        (skip) warn that this `skipped` (batch, optimizer step) is skipped."""
        message = f"non-finite {what} at global step {self.global_step} (epoch {self.current_epoch}){detail}"
        if self.nonfinite == "raise":
            raise FloatingPointError(f"{message} (set model.nonfinite=skip to skip such {such} instead)")
        rank_zero_warn(f"{message}: {skipped} skipped")

    # ------------------------------------------------------------------ Lightning hooks
    def training_step(self, batch, batch_idx):
        out = self(batch["image_aug"], batch.get("flipped"))
        terms = self.compute_losses(batch, out)
        if not self._check_finite(terms):
            return None
        batch_size = batch["image"].shape[0]
        self.log("train/loss", terms["total"], prog_bar=True, batch_size=batch_size)
        for name in LOGGED_TERMS:
            if name in terms:
                self.log(f"train/loss/{name}", terms[name], batch_size=batch_size)
        if "homography_pixels" in terms:
            self.log("train/homography_pixels", terms["homography_pixels"], batch_size=batch_size)
        if "step_sweep_trusted" in terms:
            self.log("train/step_sweep_trusted", terms["step_sweep_trusted"], batch_size=batch_size)
        if out["height"] is not None:
            self.log("train/height", out["height"].mean(), batch_size=batch_size)
        mounting = getattr(self.ground_net, "mounting", None)
        if mounting is not None:  # the learned mounting's curve: pitch, roll (deg), height (m)
            pitch, roll, height = mounting.detach().float().tolist()
            self.log_dict({"train/mounting_pitch_deg": math.degrees(pitch), "train/mounting_roll_deg": math.degrees(roll),
                           "train/mounting_height_m": height}, batch_size=batch_size)
        return terms["total"]

    def validation_step(self, batch, batch_idx):
        out = self(batch["image"])
        terms = self.compute_losses(batch, out)
        batch_size = batch["image"].shape[0]
        self.log("val/loss", terms["total"], prog_bar=True, batch_size=batch_size, sync_dist=True)
        for name in LOGGED_TERMS:
            if name in terms:
                self.log(f"val/loss/{name}", terms[name], batch_size=batch_size, sync_dist=True)
        self.val_metrics.update(batch, out, self.frame_ids, self.camera_height)
        if batch_idx == 0 and self.current_epoch % max(self.log_images_every_n_epochs, 1) == 0:
            panels = validation_panels(batch, out)
            for logger in self.loggers:
                log_images(logger, "val", panels, step=self.global_step)

    def on_validation_epoch_end(self) -> None:
        for name, value in self.val_metrics.compute().items():
            self.log(f"val/{name}", value, sync_dist=False)
        self.val_metrics.reset()

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        # only a resumed fit restores the optimizer; loading weights for evaluation never does
        trainer = self._trainer
        if trainer is not None and trainer.state.fn == "fit":
            check_resumed_groups(checkpoint, self, self.lr_scale, str(trainer.ckpt_path or "the checkpoint"))

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        if self.build_config is not None:
            checkpoint["roadsfm_config"] = self.build_config

    def configure_optimizers(self):
        if self.optimizer_factory is None:
            raise ValueError("no optimizer configured: pass optimizer=<partial taking the parameters> (conf/optim)")
        optimizer = apply_lr_scale(self.optimizer_factory(params=parameter_groups(self, self.lr_scale)))
        if self.scheduler_factory is None:
            return optimizer
        scheduler = self.scheduler_factory(optimizer=optimizer)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "epoch"}}
