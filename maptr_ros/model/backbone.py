"""ResNet backbone (18/34/50) returning the last stage, with torchvision parameter names.

The names (``conv1``, ``bn1``, ``layer1`` .. ``layer4``, ``downsample.0/1``) match
``torchvision.models.resnet`` so that a torchvision state dict loads with
``load_torchvision_resnet``; nothing is downloaded here.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import nn


def _conv3x3(in_ch: int, out_ch: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(in_ch, out_ch, 3, stride=stride, padding=1, bias=False)


def _downsample(in_ch: int, out_ch: int, stride: int) -> nn.Sequential | None:
    if stride == 1 and in_ch == out_ch:
        return None
    return nn.Sequential(
        nn.Conv2d(in_ch, out_ch, 1, stride=stride, bias=False), nn.BatchNorm2d(out_ch)
    )


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with a residual (ResNet-18/34)."""

    expansion = 1

    def __init__(self, in_ch: int, width: int, stride: int = 1) -> None:
        super().__init__()
        out_ch = width * self.expansion
        self.conv1 = _conv3x3(in_ch, width, stride)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = _conv3x3(width, width)
        self.bn2 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = _downsample(in_ch, out_ch, stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, C_in, H, W)`` -> ``(B, C_out, H / stride, W / stride)``."""
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class Bottleneck(nn.Module):
    """1x1 - 3x3 - 1x1 bottleneck with the stride on the 3x3 (torchvision's ResNet-50)."""

    expansion = 4

    def __init__(self, in_ch: int, width: int, stride: int = 1) -> None:
        super().__init__()
        out_ch = width * self.expansion
        self.conv1 = nn.Conv2d(in_ch, width, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = _conv3x3(width, width, stride)
        self.bn2 = nn.BatchNorm2d(width)
        self.conv3 = nn.Conv2d(width, out_ch, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(out_ch)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = _downsample(in_ch, out_ch, stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, C_in, H, W)`` -> ``(B, C_out, H / stride, W / stride)``."""
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


_LAYOUTS: dict[int, tuple[type[BasicBlock] | type[Bottleneck], tuple[int, int, int, int]]] = {
    18: (BasicBlock, (2, 2, 2, 2)),
    34: (BasicBlock, (3, 4, 6, 3)),
    50: (Bottleneck, (3, 4, 6, 3)),
}


class ResNet(nn.Module):
    """ResNet trunk without the classifier; returns the stride-32 feature map.

    Args:
        depth: 18, 34 or 50.
        num_stages: residual stages used: 4 (output stride 32) or 3 (stride 16).
        freeze_bn: keep every BatchNorm in eval mode with fixed affine parameters, as the
            reference does when it starts from ImageNet weights.
    """

    def __init__(self, depth: int = 18, freeze_bn: bool = False, num_stages: int = 4) -> None:
        super().__init__()
        if depth not in _LAYOUTS:
            msg = f"unsupported ResNet depth {depth}; expected one of {sorted(_LAYOUTS)}"
            raise ValueError(msg)
        block, counts = _LAYOUTS[depth]
        self.freeze_bn = freeze_bn
        self.conv1 = nn.Conv2d(3, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        in_ch = 64
        self.num_stages = num_stages
        widths = (64, 128, 256, 512)[:num_stages]
        for i, (count, width) in enumerate(zip(counts[:num_stages], widths, strict=True)):
            blocks = []
            for j in range(count):
                stride = 2 if (j == 0 and i > 0) else 1
                blocks.append(block(in_ch, width, stride))
                in_ch = width * block.expansion
            self.add_module(f"layer{i + 1}", nn.Sequential(*blocks))
        self.out_channels = in_ch
        self._init_weights()
        if freeze_bn:
            for m in self.modules():
                if isinstance(m, nn.BatchNorm2d):
                    m.weight.requires_grad_(False)
                    m.bias.requires_grad_(False)

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        # Zero the last BN of each residual branch so that every block starts as identity.
        for m in self.modules():
            if isinstance(m, Bottleneck):
                nn.init.zeros_(m.bn3.weight)
            elif isinstance(m, BasicBlock):
                nn.init.zeros_(m.bn2.weight)

    def train(self, mode: bool = True) -> ResNet:
        """Switch modes; frozen BatchNorm layers stay in eval mode."""
        super().train(mode)
        if self.freeze_bn:
            for m in self.modules():
                if isinstance(m, nn.BatchNorm2d):
                    m.eval()
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Images ``(B, 3, H, W)`` -> features ``(B, out_channels, H / s, W / s)``, s = 32
        (four stages) or 16 (three)."""
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        for i in range(self.num_stages):
            x = getattr(self, f"layer{i + 1}")(x)
        return x


def load_torchvision_resnet(
    module: ResNet, state_dict: Mapping[str, torch.Tensor], prefix: str = ""
) -> tuple[list[str], list[str]]:
    """Load a torchvision ResNet state dict (its ``fc.*`` classifier is ignored).

    Args:
        module: the backbone to fill.
        state_dict: e.g. ``torchvision.models.resnet18(weights=...).state_dict()`` or a file
            loaded with ``torch.load(path, weights_only=True)``.
        prefix: a key prefix to strip first (e.g. ``"backbone."``).

    Returns:
        ``(missing, unexpected)`` key lists, as ``nn.Module.load_state_dict`` reports them.

    Raises:
        ValueError: if no key matches (wrong depth or prefix).
    """
    own = set(module.state_dict())
    stripped = {k[len(prefix) :]: v for k, v in state_dict.items() if k.startswith(prefix)}
    filtered = {k: v for k, v in stripped.items() if not k.startswith("fc.")}
    if not own & set(filtered):
        msg = "no key of the state dict matches a torchvision ResNet; check depth and prefix"
        raise ValueError(msg)
    result = module.load_state_dict(filtered, strict=False)
    return list(result.missing_keys), list(result.unexpected_keys)
