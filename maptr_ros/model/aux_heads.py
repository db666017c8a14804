"""Training-only dense heads (MapTRv2's auxiliary supervision): BEV segmentation of the map
classes on the BEV features, perspective-view (PV) segmentation of the map classes and depth
on each camera's image features.

Each head is ``conv3x3 (no bias), ReLU, conv1x1``. They feed nothing at inference (the
``Predictor`` never calls them, and ``maptr_ros.training.release`` drops them); their losses
(``maptr_ros.model.losses.dense_losses``) send dense gradients into the encoder and the
backbone. Depth is classified into ``DEPTH_BINS`` bins as MapTRv2 does.
"""

from __future__ import annotations

import torch
from torch import nn

#: Depth bins ``(start, stop, step)`` in metres: bin k covers [start + k step, start + (k+1) step).
DEPTH_BINS: tuple[float, float, float] = (1.0, 35.0, 0.5)


def num_depth_bins(bins: tuple[float, float, float] = DEPTH_BINS) -> int:
    """Number of depth classes."""
    start, stop, step = bins
    return round((stop - start) / step)


def _head(in_channels: int, out_channels: int) -> nn.Sequential:
    head = nn.Sequential(
        nn.Conv2d(in_channels, in_channels, 3, padding=1, bias=False),
        nn.ReLU(inplace=True),
        nn.Conv2d(in_channels, out_channels, 1),
    )
    nn.init.zeros_(head[2].bias)
    return head


class DenseHeads(nn.Module):
    """The enabled auxiliary heads.

    Args:
        embed_dims: channels of the BEV and image features.
        num_classes: map classes (segmentation channels).
        bev_seg, pv_seg, depth: which heads to build.
    """

    def __init__(
        self, embed_dims: int, num_classes: int, bev_seg: bool, pv_seg: bool, depth: bool
    ) -> None:
        super().__init__()
        self.bev_seg = _head(embed_dims, num_classes) if bev_seg else None
        self.pv_seg = _head(embed_dims, num_classes) if pv_seg else None
        self.depth = _head(embed_dims, num_depth_bins()) if depth else None

    def forward(self, bev: torch.Tensor, image_features: torch.Tensor) -> dict[str, torch.Tensor]:
        """Logits of the enabled heads.

        Args:
            bev: ``(B, C, bev_h, bev_w)``.
            image_features: ``(B, N_cam, C, Hf, Wf)``.

        Returns:
            ``bev_seg (B, K, bev_h, bev_w)``, ``pv_seg (B, N_cam, K, Hf, Wf)``, ``depth
            (B, N_cam, D, Hf, Wf)``, for the heads that exist.
        """
        out: dict[str, torch.Tensor] = {}
        if self.bev_seg is not None:
            out["bev_seg"] = self.bev_seg(bev).float()
        b, n = image_features.shape[:2]
        flat = image_features.flatten(0, 1)
        for name in ("pv_seg", "depth"):
            head = getattr(self, name)
            if head is not None:
                logits = head(flat).float()
                out[name] = logits.view(b, n, *logits.shape[1:])
        return out
