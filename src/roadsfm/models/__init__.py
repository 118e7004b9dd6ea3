"""The three CNNs: Depth-CNN, Pose-CNN and Ground-CNN on torchvision ResNet backbones (METHOD.md)."""

from .depth import MAX_DEPTH, MIN_DEPTH, DepthDecoder, DepthNet, disp_to_depth
from .ground import GroundNet
from .pose import PoseDecoder, PoseNet
from .resnet import ResnetEncoder, default_weights_path, load_imagenet_state_dict

__all__ = [
    "MAX_DEPTH",
    "MIN_DEPTH",
    "DepthDecoder",
    "DepthNet",
    "GroundNet",
    "PoseDecoder",
    "PoseNet",
    "ResnetEncoder",
    "default_weights_path",
    "disp_to_depth",
    "load_imagenet_state_dict",
]
