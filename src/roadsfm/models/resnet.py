"""ResNet encoders (torchvision) returning the 5 feature levels the three CNNs share.

ImageNet weights are never downloaded: they are read from the local torch hub cache
(or an explicit file), and a missing file is a clear error saying how to get it.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path

import torch
import torchvision
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

# ImageNet statistics torchvision's weights were trained with (torchvision docs).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

# torchvision's IMAGENET1K_V1 weight files (the names torch.hub caches them under).
WEIGHT_FILES = {
    18: "resnet18-f37072fd.pth",
    34: "resnet34-b627a593.pth",
    50: "resnet50-0676ba61.pth",
}
_WEIGHT_URL = "https://download.pytorch.org/models/{}"
# Channels of the 5 feature levels (strides 2, 4, 8, 16, 32).
ENCODER_CHANNELS = {18: (64, 64, 128, 256, 512), 34: (64, 64, 128, 256, 512), 50: (64, 256, 512, 1024, 2048)}


def check_positive_int(value, name: str, minimum: int = 1) -> int:
    """`value` if it is an int (not a bool) of at least `minimum`, else a ValueError naming `name`."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        kind = {0: "a non-negative integer", 1: "a positive integer"}.get(minimum, f"an integer >= {minimum}")
        raise ValueError(f"{name} must be {kind}, got {value!r}")
    return value


def check_input_downsample(factor) -> int:
    """An encoder's input_downsample (GroundNet, PoseNet): the integer factor of the average pooling before it."""
    return check_positive_int(factor, "input_downsample")


def default_weights_path(num_layers: int = 18) -> Path:
    """Where torch.hub caches torchvision's ImageNet ResNet weights: <torch.hub.get_dir()>/checkpoints/<file>."""
    return Path(torch.hub.get_dir()) / "checkpoints" / WEIGHT_FILES[num_layers]


def load_imagenet_state_dict(num_layers: int = 18, weights_path: str | os.PathLike | None = None) -> dict:
    """The ImageNet state dict of torchvision's ResNet, read from disk only (no download).

    Raises FileNotFoundError naming the expected path and how to fetch the file elsewhere.
    """
    path = Path(weights_path) if weights_path is not None else default_weights_path(num_layers)
    if not path.is_file():
        name = WEIGHT_FILES[num_layers]
        raise FileNotFoundError(
            f"pretrained=True needs torchvision's ImageNet ResNet-{num_layers} weights at {path}, which does not exist. "
            f"Nothing is downloaded at run time. On a machine with internet run\n"
            f"  python -c \"import torchvision; torchvision.models.resnet{num_layers}(weights='IMAGENET1K_V1')\"\n"
            f"(or fetch {_WEIGHT_URL.format(name)}), then copy {name} to {path} "
            f"(the checkpoints folder of torch.hub.get_dir(); set TORCH_HOME to move it), or pass its path explicitly. "
            f"Alternatively train from scratch with pretrained=false."
        )
    return torch.load(path, map_location="cpu", weights_only=True)


class ResnetEncoder(nn.Module):
    """A torchvision ResNet without its classifier, returning features at strides 2, 4, 8, 16, 32.

    Args:
        num_layers: 18, 34 or 50.
        pretrained: load ImageNet weights from disk (see `load_imagenet_state_dict`).
        num_input_images: images stacked along channels (2 for the Pose-CNN's pair); with
            pretrained weights the first conv's 3-channel weights are repeated and divided
            by num_input_images, so a pair of equal images gives ImageNet's response.
        weights_path: explicit weight file instead of the torch hub cache.

    forward(images (B, 3 num_input_images, H, W) in [0, 1]) -> list of 5 tensors
    (B, C_i, H / 2^(i+1), W / 2^(i+1)) with C_i = `num_ch_enc[i]`. ImageNet normalisation is
    done inside, per 3-channel image.
    """

    def __init__(
        self,
        num_layers: int = 18,
        pretrained: bool = False,
        num_input_images: int = 1,
        weights_path: str | os.PathLike | None = None,
    ):
        super().__init__()
        if num_layers not in WEIGHT_FILES:
            raise ValueError(f"num_layers must be one of {sorted(WEIGHT_FILES)}, got {num_layers}")
        if num_input_images < 1:
            raise ValueError(f"num_input_images must be >= 1, got {num_input_images}")
        self.num_input_images = num_input_images
        self.num_ch_enc = ENCODER_CHANNELS[num_layers]
        net = getattr(torchvision.models, f"resnet{num_layers}")(weights=None)
        if num_input_images > 1:
            net.conv1 = nn.Conv2d(3 * num_input_images, 64, kernel_size=7, stride=2, padding=3, bias=False)
            nn.init.kaiming_normal_(net.conv1.weight, mode="fan_out", nonlinearity="relu")
        if pretrained:
            state = {k: v for k, v in load_imagenet_state_dict(num_layers, weights_path).items() if not k.startswith("fc.")}
            if num_input_images > 1:
                state["conv1.weight"] = state["conv1.weight"].repeat(1, num_input_images, 1, 1) / num_input_images
            net.fc = nn.Identity()
            net.load_state_dict(state)
        # The classifier and its pooling are never used: drop them (no dead parameters for DDP).
        self.conv1, self.bn1, self.relu, self.maxpool = net.conv1, net.bn1, net.relu, net.maxpool
        self.layer1, self.layer2, self.layer3, self.layer4 = net.layer1, net.layer2, net.layer3, net.layer4
        # x_norm = x * scale + shift, one fused op (addcmul) instead of a subtraction and a division.
        std = torch.tensor(IMAGENET_STD * num_input_images).view(1, -1, 1, 1)
        mean = torch.tensor(IMAGENET_MEAN * num_input_images).view(1, -1, 1, 1)
        self.register_buffer("input_scale", 1.0 / std, persistent=False)
        self.register_buffer("input_shift", -mean / std, persistent=False)

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        f0, f1 = self.stem(images)
        return [f0, f1, *self.deeper(f1)]

    def stem(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The first two feature levels (strides 2 and 4) of `forward`, for networks that mix inputs after them."""
        expected = 3 * self.num_input_images
        if images.dim() != 4 or images.shape[1] != expected:
            raise ValueError(f"images must have shape (B, {expected}, H, W), got {tuple(images.shape)}")
        x = torch.addcmul(self.input_shift, images, self.input_scale)
        if self.conv1.weight.is_contiguous(memory_format=torch.channels_last):
            x = x.contiguous(memory_format=torch.channels_last)  # keep the whole encoder on oneDNN's NHWC path
        f0 = self.relu(self.bn1(self.conv1(x)))
        return f0, self.layer1(self.maxpool(f0))

    def deeper(self, f1: torch.Tensor) -> list[torch.Tensor]:
        """The last three feature levels (strides 8, 16, 32) from the stride-4 feature `f1` (B, C_1, H/4, W/4)."""
        f2 = self.layer2(f1)
        f3 = self.layer3(f2)
        return [f2, f3, self.layer4(f3)]


def fold_batchnorm(module: nn.Module) -> nn.Module:
    """An inference copy of `module` with every BatchNorm2d that follows a Conv2d folded into that conv.

    In eval mode a BatchNorm is an affine map per channel, so conv + BN is one conv with rescaled
    weights and a bias: the same outputs (to float rounding) without the BN's pass over each feature
    map. Folded pairs are the ResNet's: `convN` / `bnN` siblings and (Conv2d, BatchNorm2d) runs in a
    Sequential (`downsample`). The copy is in eval mode; `module` is not changed (its state dict, and
    so its checkpoints, keep the BatchNorms).
    """
    folded = copy.deepcopy(module).eval()
    for parent in folded.modules():
        children = dict(parent.named_children())
        if isinstance(parent, nn.Sequential):
            names = list(children)
            pairs = [(a, b) for a, b in zip(names, names[1:])
                     if isinstance(children[a], nn.Conv2d) and isinstance(children[b], nn.BatchNorm2d)]
        else:
            pairs = [("conv" + name[2:], name) for name, child in children.items()
                     if name.startswith("bn") and isinstance(child, nn.BatchNorm2d)
                     and isinstance(children.get("conv" + name[2:]), nn.Conv2d)]
        for conv_name, bn_name in pairs:
            conv = children[conv_name]
            channels_last = conv.weight.is_contiguous(memory_format=torch.channels_last) and conv.weight.dim() == 4
            fused = fuse_conv_bn_eval(conv, children[bn_name])
            if channels_last:
                fused = fused.to(memory_format=torch.channels_last)
            setattr(parent, conv_name, fused)
            setattr(parent, bn_name, nn.Identity())
    return folded
