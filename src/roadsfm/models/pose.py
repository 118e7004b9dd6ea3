"""The Pose-CNN: a ResNet on the 6-channel image pair and Monodepth2's pose decoder, giving T_{t->s}.

Optionally (`correlation_radius` > 0) a motion branch adds the two images' local correlation volume to the
encoder's stride-4 level (BENCHMARKS.md, issue 9 C).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from ..geometry import invert_transform, pose_vec_to_transform
from .resnet import ResnetEncoder, check_input_downsample, check_positive_int

# Monodepth2 scales the decoder's raw outputs by 0.01 so that training starts near the identity.
POSE_OUTPUT_SCALE = 0.01
POSE_DECODER_CHANNELS = 256  # Monodepth2's PoseDecoder width
MOTION_CHANNELS = 16  # the motion branch's width: the correlation's cost is linear in it (16: ~5 % of a float32 step)
_NORM_EPS = 1e-6


def local_correlation(feature_a: torch.Tensor, feature_b: torch.Tensor, radius: int) -> torch.Tensor:
    """Cosine similarity of each position of `feature_a` with the (2r+1)^2 positions of `feature_b` around it.

    feature_a, feature_b: (B, C, h, w). Returns (B, (2r+1)^2, h, w) in [-1, 1], in the feature's dtype:
    channel (dy + r) (2r + 1) + (dx + r) holds cos(a[:, :, y, x], b[:, :, y + dy, x + dx]); positions
    outside `feature_b` count as zero vectors (similarity 0). FlowNetC's correlation layer, with the features
    normalised per position so that its values are bounded from the first step of training.

    >>> a = torch.zeros(1, 2, 3, 3); a[0, 0, 1, 1] = 1.0
    >>> b = torch.zeros(1, 2, 3, 3); b[0, 0, 1, 2] = 1.0
    >>> local_correlation(a, b, 1)[0, :, 1, 1].tolist()   # b's match sits one column to the right: dx = +1
    [0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    """
    if feature_a.dim() != 4 or feature_a.shape != feature_b.shape:
        raise ValueError(f"feature_a and feature_b must be equal (B, C, h, w) shapes, got {tuple(feature_a.shape)}, "
                         f"{tuple(feature_b.shape)}")
    check_positive_int(radius, "radius")
    a = F.normalize(feature_a, dim=1, eps=_NORM_EPS)
    b = F.normalize(feature_b, dim=1, eps=_NORM_EPS)
    h, w = a.shape[-2:]
    b = F.pad(b, (radius, radius, radius, radius))
    span = range(2 * radius + 1)
    return torch.stack([(a * b[:, :, dy:dy + h, dx:dx + w]).sum(dim=1) for dy in span for dx in span], dim=1)


class MotionFeatures(nn.Module):
    """The correlation variant's per-image features at stride 4: two strided convs with BatchNorm, a ReLU between.

    The output has no ReLU: signed features make the cosine of `local_correlation` use its whole range.

    forward((B, 3, H, W) in [0, 1]) -> (B, channels, ceil(H/4), ceil(W/4)).
    """

    def __init__(self, channels: int = MOTION_CHANNELS):
        super().__init__()
        check_positive_int(channels, "correlation_channels")
        self.net = nn.Sequential(
            nn.Conv2d(3, channels, kernel_size=5, stride=2, padding=2, bias=False),
            nn.BatchNorm2d(channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, kernel_size=3, stride=2, padding=1, bias=False),
            nn.BatchNorm2d(channels),
        )

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.net(images)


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
                 input_downsample: int = 1, correlation_radius: int = 0,
                 correlation_channels: int = MOTION_CHANNELS):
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
        training time matters; it changes the method (BENCHMARKS.md, issue 9 C).
        correlation_radius: 0 (the default, the paper's and Monodepth2's Pose-CNN) or r > 0: a motion branch
        beside the encoder. A small CNN (`MotionFeatures`, stride 4) runs on each image alone, and the
        `local_correlation` of the two over (2r+1)^2 offsets of up to r cells of 4 pixels enters the encoder
        at its stride-4 level through a 1x1 conv, added to that level's feature. The conv starts at zero,
        so the network starts as the plain Pose-CNN, and the motion is an input it can read rather than
        something its first layers must learn to measure. It changes the method.
        correlation_channels: the motion branch's feature channels (the correlation's cost is linear in them).
        """
        super().__init__()
        self.input_downsample = check_input_downsample(input_downsample)
        self.correlation_radius = check_positive_int(correlation_radius, "correlation_radius", minimum=0)
        if not output_scale > 0:
            raise ValueError(f"output_scale must be > 0, got {output_scale}")
        if translation_scale is not None and not translation_scale > 0:
            raise ValueError(f"translation_scale must be > 0 or None, got {translation_scale}")
        self.encoder = ResnetEncoder(num_layers, pretrained, num_input_images=2, weights_path=weights_path)
        self.decoder = PoseDecoder(self.encoder.num_ch_enc[-1], output_scale, translation_scale)
        if correlation_radius:
            self.motion = MotionFeatures(correlation_channels)
            self.motion_in = nn.Conv2d((2 * correlation_radius + 1) ** 2, self.encoder.num_ch_enc[1], kernel_size=1)
            nn.init.zeros_(self.motion_in.weight)
            nn.init.zeros_(self.motion_in.bias)

    def forward(self, image_a: torch.Tensor, image_b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        for name, x in (("image_a", image_a), ("image_b", image_b)):
            if x.dim() != 4 or x.shape[1] != 3:
                raise ValueError(f"{name} must have shape (B, 3, H, W), got {tuple(x.shape)}")
        if image_a.shape != image_b.shape:
            raise ValueError(f"image_a and image_b must have equal shapes, got {tuple(image_a.shape)}, {tuple(image_b.shape)}")
        pair = torch.cat([image_a, image_b], dim=1)
        if self.input_downsample > 1:
            pair = F.avg_pool2d(pair, self.input_downsample)
        if not self.correlation_radius:
            deepest = self.encoder(pair)[-1]
        else:
            f1 = self.encoder.stem(pair)[1]
            # Each image's motion features in one batch; they meet only in the correlation volume.
            m_a, m_b = self.motion(torch.cat(pair.chunk(2, dim=1), dim=0)).chunk(2, dim=0)
            corr = local_correlation(m_a, m_b, self.correlation_radius)
            if corr.shape[-2:] != f1.shape[-2:]:  # odd sizes round differently in the two strided paths
                corr = F.interpolate(corr, size=f1.shape[-2:], mode="bilinear", align_corners=False)
            deepest = self.encoder.deeper(f1 + self.motion_in(corr.to(f1.dtype)))[-1]
        out = self.decoder(deepest)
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
