"""``Targets``: the ground truth of one sample, as the matcher and the losses take it."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from torch import Tensor


@dataclass(frozen=True)
class Targets:
    """The ground-truth map elements of one sample (the dataset contract's ``gt_labels``,
    ``gt_pts`` and ``gt_perm_mask``), ``M`` elements of ``P`` points each.

    Attributes:
        labels: int64 ``(M,)`` class ids.
        pts: float32 ``(M, G, P, 2)``: every equivalent point order (permutation) of each
            element, ``G`` the largest group, in normalised BEV coordinates ([0, 1] over
            ``pc_range``, ``maptr_ros.frames.normalize_bev``); padded orders hold
            ``maptr_ros.geometry.PERMUTATION_FILL``.
        perm_mask: bool ``(M, G)``, True for real orders.
    """

    labels: Tensor
    pts: Tensor
    perm_mask: Tensor

    @property
    def num_elements(self) -> int:
        """``M``, the number of ground-truth elements."""
        return len(self.labels)

    def repeat(self, k: int) -> Targets:
        """The elements tiled ``k`` times (``k * M`` elements), as one-to-many matching
        takes them."""
        return Targets(
            self.labels.repeat(k), self.pts.repeat(k, 1, 1, 1), self.perm_mask.repeat(k, 1)
        )


def batch_targets(batch: Mapping[str, Any]) -> list[Targets]:
    """The ``Targets`` of each sample of a collated batch (its per-sample ``gt_labels``,
    ``gt_pts`` and ``gt_perm_mask`` lists)."""
    return [
        Targets(labels, pts, perm_mask)
        for labels, pts, perm_mask in zip(
            batch["gt_labels"], batch["gt_pts"], batch["gt_perm_mask"], strict=True
        )
    ]
