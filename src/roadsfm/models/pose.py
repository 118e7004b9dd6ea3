"""The Pose-CNN: a ResNet on the 6-channel image pair and Monodepth2's pose decoder, giving T_{t->s}."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from ..geometry import invert_transform, pose_vec_to_transform
from .resnet import ResnetEncoder, check_input_downsample

# Monodepth2 scales the decoder's raw outputs by 0.01 so that training starts near the identity.
POSE_OUTPUT_SCALE = 0.01
POSE_DECODER_CHANNELS = 256  # Monodepth2's PoseDecoder width


class PoseDecoder(nn.Module):
    """1x1 squeeze, two 3x3 convs with ReLU, a 1x1 conv to 6 values, mean over space, times a scale.

    The scale is output_scale (Monodepth2: 0.01) for the three axis-angle outputs and
    translation_scale (default: the same) for the three translation outputs.
    """

    def __init__(self, in_channels: int, output_scale: float = POSE_OUTPUT_SCALE, translation_scale: float | None = None):
        super().__init__()
        translation_scale = output_scale if translation_scale is None else translation_scale
        scale = torch.tensor([float(output_scale)] * 3 + [float(translation_scale)] * 3)
        self.register_buffer("scale", scale, persistent=False)
        c = POSE_DECODER_CHANNELS
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, c, kernel_size=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(c, c, kernel_size=3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(c, c, kernel_size=3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(c, 6, kernel_size=1),
        )

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        """(B, C, h, w) deepest encoder feature -> (B, 6) float32: axis-angle (rad) then translation."""
        # float32 before the mean: the pose feeds warping grids, which bf16 would put off by pixels.
        return self.net(feature).float().mean(dim=(2, 3)) * self.scale


class PoseNet(nn.Module):
    """Pose-CNN: a separate ResNet whose first conv takes two stacked images.

    forward(image_a, image_b) with both (B, 3, H, W) in [0, 1], fed in that order ->
    (axis_angle (B, 3) radians, translation (B, 3)) of the motion [R | t] the pair implies:
    for a pair in temporal order it is T_{a->b}, mapping points of frame a into frame b
    (Monodepth2's convention; the network learns it, METHOD.md fixes it).
    `transform` applies the convention and returns T_{t->s}.
    """

    def __init__(self, num_layers: int = 18, pretrained: bool = False, weights_path: str | None = None,
                 output_scale: float = POSE_OUTPUT_SCALE, translation_scale: float | None = None,
                 input_downsample: int = 1):
        """output_scale: factor on the decoder's raw outputs (Monodepth2's 0.01, METHOD.md).
        translation_scale: a separate factor for the translation outputs (None: output_scale).

        Adam moves each weight by about lr a step, so the fastest an output can change is about
        scale x lr x (the summed size of the decoder's last features, about 10 at initialisation).
        With 0.01 and lr 1e-4 that is 1e-5 a step: Monodepth2 lets depth and translation settle
        at a small common scale over ~100k steps, but a metric model (the homography ties t to
        the camera height in metres) trained for a few hundred steps needs translations of about
        a metre and rotations of about 0.01 rad within ~100 steps: the CPU quickstart uses 5 and
        0.1 (BENCHMARKS.md).
        input_downsample: average-pool the image pair by this integer factor before the encoder (1, the
        default: the paper's full resolution). The motion is a few numbers for the whole pair, and the
        Pose-CNN is about a third of a float32 training step, so a coarser input is a cheap option where
        training time matters; it changes the method (BENCHMARKS.md, issue 9 C)."""
        super().__init__()
        self.input_downsample = check_input_downsample(input_downsample)
        if not output_scale > 0:
            raise ValueError(f"output_scale must be > 0, got {output_scale}")
        if translation_scale is not None and not translation_scale > 0:
            raise ValueError(f"translation_scale must be > 0 or None, got {translation_scale}")
        self.encoder = ResnetEncoder(num_layers, pretrained, num_input_images=2, weights_path=weights_path)
        self.decoder = PoseDecoder(self.encoder.num_ch_enc[-1], output_scale, translation_scale)

    def forward(self, image_a: torch.Tensor, image_b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        for name, x in (("image_a", image_a), ("image_b", image_b)):
            if x.dim() != 4 or x.shape[1] != 3:
                raise ValueError(f"{name} must have shape (B, 3, H, W), got {tuple(x.shape)}")
        if image_a.shape != image_b.shape:
            raise ValueError(f"image_a and image_b must have equal shapes, got {tuple(image_a.shape)}, {tuple(image_b.shape)}")
        pair = torch.cat([image_a, image_b], dim=1)
        if self.input_downsample > 1:
            pair = F.avg_pool2d(pair, self.input_downsample)
        out = self.decoder(self.encoder(pair)[-1])
        return out[:, :3], out[:, 3:]

    def transform(self, image_target: torch.Tensor, image_source: torch.Tensor, source_before_target: bool) -> torch.Tensor:
        """s_T_t (B, 4, 4) = T_{t->s}, float32, mapping points of the target frame t into the source frame s.

        The pair is fed in temporal order, (I_s, I_t) when s < t and (I_t, I_s) when s > t, so
        the network always sees time run forwards. Its output for (I_earlier, I_later) is
        T_{later->earlier}, as the paper's Pose-CNN gives T_{t->t-1} from (I_{t-1}, I_t), so it is
        inverted when s > t (METHOD.md).
        """
        if source_before_target:
            axis_angle, translation = self(image_source, image_target)
        else:
            axis_angle, translation = self(image_target, image_source)
        # Outside autocast: its bf16 matmuls would round the transform before it reaches the warps.
        with torch.autocast(device_type=axis_angle.device.type, enabled=False):
            return pose_vec_to_transform(axis_angle, translation, invert=not source_before_target)

    def transforms(
        self, image_target: torch.Tensor, image_sources: torch.Tensor, source_before_target: Sequence[bool]
    ) -> torch.Tensor:
        """T_{t->s} (B, S, 4, 4) for S source frames (B, S, 3, H, W) in ONE encoder pass of batch B S.

        Same convention as `transform`, source by source (`source_before_target[i]` for source i);
        one large batch uses the CPU's matrix units better than S small ones. Batch norm then sees
        the S pairs together (Monodepth2 runs one pass per pair).
        """
        if image_target.dim() != 4 or image_target.shape[1] != 3:
            raise ValueError(f"image_target must have shape (B, 3, H, W), got {tuple(image_target.shape)}")
        b, _, h, w = image_target.shape
        if image_sources.dim() != 5 or image_sources.shape[0] != b or image_sources.shape[2:] != (3, h, w):
            raise ValueError(f"image_sources must have shape ({b}, S, 3, {h}, {w}), got {tuple(image_sources.shape)}")
        s = image_sources.shape[1]
        if len(source_before_target) != s:
            raise ValueError(f"source_before_target needs one flag per source ({s}), got {len(source_before_target)}")
        before = torch.tensor(list(source_before_target), dtype=torch.bool, device=image_target.device).view(1, s, 1, 1, 1)
        target = image_target.unsqueeze(1).expand_as(image_sources)
        first = torch.where(before, image_sources, target).reshape(b * s, 3, h, w)
        second = torch.where(before, target, image_sources).reshape(b * s, 3, h, w)
        axis_angle, translation = self(first, second)
        with torch.autocast(device_type=axis_angle.device.type, enabled=False):
            T = pose_vec_to_transform(axis_angle, translation).view(b, s, 4, 4)
            return torch.where(before.view(1, s, 1, 1), T, invert_transform(T))
