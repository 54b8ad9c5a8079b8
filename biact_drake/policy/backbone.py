"""A ResNet-18-style image backbone (He et al. 2016), shared by the cameras.

torchvision does not import beside this project's torch 2.13 CPU wheel, so the network is written
here, with torchvision's module names: a torchvision ``resnet18`` state_dict (ImageNet weights from
a local file, never downloaded) loads into it at base width 64. A narrower base width scales every
stage's channels, which is what the cpu config uses.

Normalisation: ``group`` (GroupNorm, trainable; what a from-scratch ResNet trains well with, as in
Diffusion Policy) or ``frozen_batchnorm`` (ACT's choice: ImageNet statistics and affine, fixed).

    image (B, 3, H, W) in [0, 1]
      -> ImageNet mean/std -> conv 7×7/2 -> norm -> ReLU -> maxpool 3×3/2
      -> layer1 (w) -> layer2 (2w, /2) -> layer3 (4w, /2) -> layer4 (8w, /2)
      -> features (B, 8w, H/32, W/32)
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class FrozenBatchNorm2d(nn.Module):
    """BatchNorm2d with fixed statistics and affine parameters (buffers, never trained)."""

    def __init__(self, channels: int, eps: float = 1e-5):
        super().__init__()
        self.eps = eps
        self.register_buffer("weight", torch.ones(channels))
        self.register_buffer("bias", torch.zeros(channels))
        self.register_buffer("running_mean", torch.zeros(channels))
        self.register_buffer("running_var", torch.ones(channels))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        state_dict.pop(prefix + "num_batches_tracked", None)  # torchvision's BatchNorm carries it
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        scale = self.weight * (self.running_var + self.eps).rsqrt()
        shift = self.bias - self.running_mean * scale
        return x * scale[None, :, None, None] + shift[None, :, None, None]


def _norm(kind: str, channels: int) -> nn.Module:
    if kind == "frozen_batchnorm":
        return FrozenBatchNorm2d(channels)
    return nn.GroupNorm(max(1, channels // 16), channels)


class BasicBlock(nn.Module):
    def __init__(self, in_channels: int, channels: int, stride: int, norm: str):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, channels, 3, stride, 1, bias=False)
        self.bn1 = _norm(norm, channels)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(channels, channels, 3, 1, 1, bias=False)
        self.bn2 = _norm(norm, channels)
        self.downsample = None
        if stride != 1 or in_channels != channels:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_channels, channels, 1, stride, bias=False), _norm(norm, channels)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18Backbone(nn.Module):
    """ResNet-18 without its classifier: (B, 3, H, W) in [0, 1] -> (B, 8·width, ⌈H/32⌉, ⌈W/32⌉)."""

    def __init__(self, width: int = 64, norm: str = "group"):
        super().__init__()
        self.out_channels = 8 * width
        self.register_buffer("pixel_mean", torch.tensor(IMAGENET_MEAN)[None, :, None, None], persistent=False)
        self.register_buffer("pixel_std", torch.tensor(IMAGENET_STD)[None, :, None, None], persistent=False)
        self.conv1 = nn.Conv2d(3, width, 7, 2, 3, bias=False)
        self.bn1 = _norm(norm, width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        stages = []
        in_channels = width
        for i in range(4):
            channels = width * 2**i
            stride = 1 if i == 0 else 2
            stages.append(
                nn.Sequential(BasicBlock(in_channels, channels, stride, norm), BasicBlock(channels, channels, 1, norm))
            )
            in_channels = channels
        self.layer1, self.layer2, self.layer3, self.layer4 = stages
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = (images - self.pixel_mean) / self.pixel_std
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))

    def load_torchvision_weights(self, path: str | Path) -> None:
        """Loads a torchvision ``resnet18`` state_dict from a local file (its ``fc`` is dropped)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"backbone weights {path} do not exist (they are never downloaded)")
        state = torch.load(path, map_location="cpu", weights_only=True)
        if isinstance(state, dict) and "state_dict" in state:
            state = state["state_dict"]
        state = {k: v for k, v in state.items() if not k.startswith("fc.")}
        missing, unexpected = self.load_state_dict(state, strict=False)
        if missing or unexpected:
            raise ValueError(
                f"{path} is not a torchvision resnet18 state_dict for width {self.out_channels // 8}: "
                f"missing {missing[:4]}{'...' if len(missing) > 4 else ''}, unexpected {unexpected[:4]}"
            )
