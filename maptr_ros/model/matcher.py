"""Hierarchical bipartite matching of predicted and ground-truth map elements (MapTR 3.2).

Instance level: a Hungarian assignment of queries to ground-truth elements with the cost
``w_cls * focal class cost + w_pts * min over the GT's permutations of the L1 point cost``.
Point level: the permutation that attains that minimum fixes the order in which the matched
prediction's points are compared with the ground truth. The cost of a whole batch is built
at once (ground truth padded to the largest element count of the batch); only
``linear_sum_assignment`` runs per sample.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from scipy.optimize import linear_sum_assignment
from torch import Tensor, nn

from maptr_ros.model.targets import Targets

#: Stands in for +inf in costs of padded permutations / padded GT (scipy needs finite costs).
MASKED_COST: float = 1e8


class Match(NamedTuple):
    """The matching of one sample: ``pred_idx[i]`` is matched to ``gt_idx[i]``, whose
    permutation ``perm_idx[i]`` gives the point order. All int64 ``(K,)``, sorted by pred."""

    pred_idx: Tensor
    gt_idx: Tensor
    perm_idx: Tensor


def focal_class_cost(
    cls_logits: Tensor, gt_labels: Tensor, alpha: float = 0.25, gamma: float = 2.0
) -> Tensor:
    """Focal-loss class cost of predicting each GT's class.

    Args:
        cls_logits: ``(..., N, C)`` logits.
        gt_labels: ``(..., M)`` int64 class ids (batched like ``cls_logits``).

    Returns:
        ``(..., N, M)``: positive minus negative focal term at the GT's class.
    """
    prob = cls_logits.float().sigmoid()
    neg = -(1 - prob + 1e-12).log() * (1 - alpha) * prob.pow(gamma)
    pos = -(prob + 1e-12).log() * alpha * (1 - prob).pow(gamma)
    cost = pos - neg  # (..., N, C)
    index = gt_labels.unsqueeze(-2).expand(*cost.shape[:-1], gt_labels.shape[-1])
    return cost.gather(-1, index)  # (..., N, M)


def permutation_point_cost(
    pts_pred: Tensor, gt_pts: Tensor, gt_perm_mask: Tensor
) -> tuple[Tensor, Tensor]:
    """L1 point cost minimised over each GT's permutations.

    Args:
        pts_pred: ``(B, N, P, 2)`` normalised BEV points.
        gt_pts: ``(B, M, G, P, 2)`` every permutation of every GT element, normalised.
        gt_perm_mask: ``(B, M, G)`` True for real permutations.

    Returns:
        ``(cost, perm)``, both ``(B, N, M)``: the L1 distance summed over points and
        coordinates to the best permutation, and that permutation's index.
    """
    b, n = pts_pred.shape[:2]
    m, g = gt_pts.shape[1:3]
    pred_flat = pts_pred.float().reshape(b, n, -1)  # (B, N, P*2)
    gt_flat = gt_pts.float().reshape(b, m * g, -1)  # (B, M*G, P*2)
    cost = torch.cdist(pred_flat, gt_flat, p=1).reshape(b, n, m, g)  # (B, N, M, G)
    cost = cost.masked_fill(~gt_perm_mask[:, None], MASKED_COST)
    return cost.min(dim=-1)


class HungarianMatcher(nn.Module):
    """Instance-level Hungarian matching with point-level permutation assignment.

    Args:
        cls_weight: weight of the focal class cost (reference 2).
        pts_weight: weight of the L1 point cost (reference 5).
        alpha, gamma: focal cost parameters.
    """

    def __init__(
        self,
        cls_weight: float = 2.0,
        pts_weight: float = 5.0,
        alpha: float = 0.25,
        gamma: float = 2.0,
    ) -> None:
        super().__init__()
        self.cls_weight = cls_weight
        self.pts_weight = pts_weight
        self.alpha = alpha
        self.gamma = gamma

    @torch.no_grad()
    def cost_matrices(
        self,
        cls_logits: Tensor,
        pts_pred: Tensor,
        targets: Sequence[Targets],
    ) -> tuple[Tensor, Tensor]:
        """Batched costs ``(B, N, M_max)`` and best permutations ``(B, N, M_max)``.

        Columns past a sample's GT count hold ``MASKED_COST``.
        """
        labels, pts, perm_mask, valid = pad_targets(targets)
        cls_cost = focal_class_cost(cls_logits, labels, self.alpha, self.gamma)  # (B, N, M)
        pts_cost, perm = permutation_point_cost(pts_pred, pts, perm_mask)  # (B, N, M)
        cost = self.cls_weight * cls_cost + self.pts_weight * pts_cost
        cost = cost.masked_fill(~valid[:, None, :], MASKED_COST)
        return cost, perm

    @torch.no_grad()
    def forward(
        self,
        cls_logits: Tensor,
        pts_pred: Tensor,
        targets: Sequence[Targets],
    ) -> list[Match]:
        """Match one decoder layer's predictions to the ground truth.

        Args:
            cls_logits: ``(B, N, C)`` class logits.
            pts_pred: ``(B, N, P, 2)`` normalised BEV points.
            targets: the ground truth of each sample (``M_b`` elements).

        Returns:
            One ``Match`` per sample (on the device of ``cls_logits``).
        """
        cost, perm = self.cost_matrices(cls_logits, pts_pred, targets)
        cost_cpu, perm_cpu = cost.cpu(), perm.cpu()
        device = cls_logits.device
        matches = []
        for b, sample in enumerate(targets):
            m = sample.num_elements
            rows, cols = linear_sum_assignment(cost_cpu[b, :, :m].numpy())
            rows_t = torch.as_tensor(rows, dtype=torch.int64)
            cols_t = torch.as_tensor(cols, dtype=torch.int64)
            perms = perm_cpu[b, rows_t, cols_t]
            matches.append(Match(rows_t.to(device), cols_t.to(device), perms.to(device)))
        return matches


def pad_targets(targets: Sequence[Targets]) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Stack per-sample GT to the batch's largest count ``M_max`` (at least 1).

    Returns:
        labels ``(B, M_max)``, pts ``(B, M_max, G, P, 2)``, perm_mask ``(B, M_max, G)``
        (padded GT get one valid permutation so that their costs stay finite before
        masking), valid ``(B, M_max)`` True for real GT.
    """
    b = len(targets)
    m_max = max([1, *(t.num_elements for t in targets)])
    g, p = targets[0].pts.shape[1:3]
    device = targets[0].pts.device
    labels = torch.zeros(b, m_max, dtype=torch.int64, device=device)
    pts = torch.zeros(b, m_max, g, p, 2, dtype=torch.float32, device=device)
    perm_mask = torch.zeros(b, m_max, g, dtype=torch.bool, device=device)
    perm_mask[..., 0] = True
    valid = torch.zeros(b, m_max, dtype=torch.bool, device=device)
    for i, sample in enumerate(targets):
        m = sample.num_elements
        labels[i, :m] = sample.labels
        pts[i, :m] = sample.pts
        perm_mask[i, :m] = sample.perm_mask
        valid[i, :m] = True
    return labels, pts, perm_mask, valid


def build_matcher(cls_weight: float = 2.0, pts_weight: float = 5.0) -> HungarianMatcher:
    """The matcher with the reference cost weights."""
    return HungarianMatcher(cls_weight=cls_weight, pts_weight=pts_weight)
