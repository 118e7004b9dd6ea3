"""The Depth-CNN: a Monodepth2-style ResNet encoder-decoder predicting sigmoid disparity at 4 scales."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .activations import ELU
from .resnet import ResnetEncoder

# Decoder widths per level, finest first (Monodepth2's DepthDecoder).
DECODER_CHANNELS = (16, 32, 64, 128, 256)
# The network's input size must be a multiple of the encoder's total stride.
ENCODER_STRIDE = 32
# Depth range of the disparity -> depth mapping (METHOD.md, Monodepth2).
MIN_DEPTH = 0.1
MAX_DEPTH = 100.0


def conv3x3(in_channels: int, out_channels: int) -> nn.Sequential:
    """3x3 convolution over a reflection-padded input (no zero borders leaking into disparity edges)."""
    return nn.Sequential(nn.ReflectionPad2d(1), nn.Conv2d(in_channels, out_channels, kernel_size=3))


def conv_elu(in_channels: int, out_channels: int, fused_elu: bool = True) -> nn.Sequential:
    # The ELU's backward needs only its output, the conv's only its input and weights: the conv output is freed.
    return nn.Sequential(conv3x3(in_channels, out_channels), ELU(fused=fused_elu))


def disp_to_depth(disp: torch.Tensor, min_depth: float = MIN_DEPTH, max_depth: float = MAX_DEPTH) -> torch.Tensor:
    """Depth in metres from sigmoid disparity (any shape): 1 / (1/max + (1/min - 1/max) disp).

    >>> disp_to_depth(torch.tensor([0.0, 1.0])).tolist()
    [100.0, 0.10000000149011612]
    """
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    return 1.0 / (min_disp + (max_disp - min_disp) * disp)


class DepthDecoder(nn.Module):
    """Upconv blocks (ELU, nearest x2 upsampling, skip connections) with sigmoid disparity heads."""

    def __init__(self, num_ch_enc: tuple[int, ...], scales: tuple[int, ...] = (0, 1, 2, 3), fused_elu: bool = True):
        """fused_elu: the activations' fused CPU path (roadsfm.models.activations.ELU); the same values."""
        super().__init__()
        if not scales or any(s not in range(4) for s in scales):
            raise ValueError(f"scales must be a non-empty subset of (0, 1, 2, 3), got {scales}")
        self.scales = tuple(sorted(scales))
        self.upconv0 = nn.ModuleList()  # before upsampling
        self.upconv1 = nn.ModuleList()  # after upsampling and concatenating the skip
        for i in range(5):
            c_in = num_ch_enc[-1] if i == 4 else DECODER_CHANNELS[i + 1]
            self.upconv0.append(conv_elu(c_in, DECODER_CHANNELS[i], fused_elu))
            c_skip = num_ch_enc[i - 1] if i > 0 else 0
            self.upconv1.append(conv_elu(DECODER_CHANNELS[i] + c_skip, DECODER_CHANNELS[i], fused_elu))
        self.dispconv = nn.ModuleDict({str(s): conv3x3(DECODER_CHANNELS[s], 1) for s in self.scales})

    def forward(self, features: list[torch.Tensor]) -> list[torch.Tensor]:
        x = features[-1]
        disps: dict[int, torch.Tensor] = {}
        for i in range(4, -1, -1):
            x = F.interpolate(self.upconv0[i](x), scale_factor=2.0, mode="nearest")
            if i > 0:
                x = torch.cat([x, features[i - 1]], dim=1)
            x = self.upconv1[i](x)
            if str(i) in self.dispconv:
                # float32 heads: disparity feeds depth and warping grids, which bf16 would put off by pixels.
                disps[i] = torch.sigmoid(self.dispconv[str(i)](x).float())
        return [disps[s] for s in self.scales]


class DepthNet(nn.Module):
    """Depth-CNN: ResNet encoder + Monodepth2 decoder on the target image.

    forward(image (B, 3, H, W) in [0, 1], H and W multiples of 32) -> list of float32
    disparities in (0, 1), one per scale s in `scales`, each (B, 1, H / 2^s, W / 2^s).
    `disp_to_depth(disp)` turns one into depth in metres in [min_depth, max_depth].
    """

    def __init__(
        self,
        num_layers: int = 18,
        pretrained: bool = False,
        scales: tuple[int, ...] = (0, 1, 2, 3),
        min_depth: float = MIN_DEPTH,
        max_depth: float = MAX_DEPTH,
        weights_path: str | None = None,
        init_depth: float | None = None,
        fused_elu: bool = True,
    ):
        """init_depth: None keeps Monodepth2's initialisation (sigmoid(0): about 0.2 m with the default
        range, a scale-free start); a depth in metres sets the disparity heads' biases so that training
        starts at that depth, which a metric model trained from scratch for few steps needs.
        fused_elu: the decoder's ELUs as one fused loop on CPUs (roadsfm.models.activations), the same values."""
        super().__init__()
        if not 0 < min_depth < max_depth:
            raise ValueError(f"need 0 < min_depth < max_depth, got min_depth={min_depth}, max_depth={max_depth}")
        self.min_depth, self.max_depth = float(min_depth), float(max_depth)
        self.encoder = ResnetEncoder(num_layers, pretrained, num_input_images=1, weights_path=weights_path)
        self.decoder = DepthDecoder(self.encoder.num_ch_enc, tuple(scales), fused_elu)
        self.scales = self.decoder.scales
        if init_depth is not None:
            if not self.min_depth < init_depth < self.max_depth:
                raise ValueError(f"init_depth must lie in ({min_depth}, {max_depth}) m, got {init_depth}")
            disp = (1.0 / init_depth - 1.0 / self.max_depth) / (1.0 / self.min_depth - 1.0 / self.max_depth)
            with torch.no_grad():
                for head in self.decoder.dispconv.values():
                    head[-1].bias.fill_(math.log(disp / (1.0 - disp)))  # sigmoid^-1

    def forward(self, image: torch.Tensor) -> list[torch.Tensor]:
        if image.dim() != 4 or image.shape[1] != 3:
            raise ValueError(f"image must have shape (B, 3, H, W), got {tuple(image.shape)}")
        h, w = image.shape[-2:]
        if h % ENCODER_STRIDE or w % ENCODER_STRIDE:
            raise ValueError(f"image height and width must be multiples of {ENCODER_STRIDE}, got {h}x{w}")
        return self.decoder(self.encoder(image))

    def disp_to_depth(self, disp: torch.Tensor) -> torch.Tensor:
        """Depth in metres (same shape as disp) with this network's depth range."""
        return disp_to_depth(disp, self.min_depth, self.max_depth)
