"""FPN neck with a single output level: the backbone's last stage to ``embed_dims`` channels."""

from __future__ import annotations

import torch
from torch import nn


class FPN(nn.Module):
    """One-level FPN: a 1x1 lateral convolution then a 3x3 output convolution.

    Args:
        in_channels: channels of the backbone's last stage (512 for R18, 2048 for R50).
        out_channels: output channels (``embed_dims``).
    """

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.lateral_conv = nn.Conv2d(in_channels, out_channels, 1)
        self.fpn_conv = nn.Conv2d(out_channels, out_channels, 3, padding=1)
        for conv in (self.lateral_conv, self.fpn_conv):
            nn.init.xavier_uniform_(conv.weight)
            nn.init.zeros_(conv.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, in_channels, h, w)`` -> ``(B, out_channels, h, w)``."""
        return self.fpn_conv(self.lateral_conv(x))
