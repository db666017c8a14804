"""Training losses of MapTR: focal classification, point L1 and edge direction (MapTR 3.3),
and MapTRv2's aids: one-to-many matching and dense auxiliary losses.

``SetCriterion`` matches every decoder layer on its own (auxiliary losses) and returns the
unweighted losses in one dict; ``weighted_total`` applies the loss weights, so every term can
also be logged unweighted. Keys of the final layer are plain (``loss_cls``), those of the
earlier layers carry the layer index (``loss_cls_d0``, ``loss_cls_d1``, ...); the
one-to-many group's carry ``_o2m`` (``loss_cls_o2m``, ``loss_cls_o2m_d0``), its GT tiled
``one2many_k`` times. ``dense_losses`` gives ``loss_bev_seg``, ``loss_pv_seg`` and
``loss_depth`` from the training-only heads (``maptr_ros.model.aux_heads``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.distributed as dist
from torch import Tensor, nn
from torch.nn import functional

from maptr_ros.frames import PC_RANGE
from maptr_ros.model.aux_heads import DEPTH_BINS, num_depth_bins
from maptr_ros.model.matcher import HungarianMatcher, Match
from maptr_ros.model.targets import Targets, batch_targets

#: Reference loss weights: classification, point L1, edge direction.
DEFAULT_LOSS_WEIGHTS: dict[str, float] = {"loss_cls": 2.0, "loss_pts": 5.0, "loss_dir": 0.005}
#: MapTRv2's dense loss weights and the positive-pixel weights of the segmentation BCEs.
DENSE_LOSS_WEIGHTS: dict[str, float] = {"loss_bev_seg": 1.0, "loss_pv_seg": 2.0, "loss_depth": 3.0}
BEV_SEG_POS_WEIGHT = 4.0
PV_SEG_POS_WEIGHT = 1.0
#: Suffix of the one-to-many group's losses.
ONE2MANY = "_o2m"


def sigmoid_focal_loss(
    logits: Tensor, targets: Tensor, alpha: float = 0.25, gamma: float = 2.0
) -> Tensor:
    """Element-wise sigmoid focal loss; ``targets`` is a 0/1 tensor shaped like ``logits``."""
    prob = logits.sigmoid()
    ce = functional.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    p_t = prob * targets + (1 - prob) * (1 - targets)
    alpha_t = alpha * targets + (1 - alpha) * (1 - targets)
    return alpha_t * (1 - p_t).pow(gamma) * ce


def count_positives(targets: Sequence[Targets], device: torch.device) -> float:
    """Number of GT elements, averaged over the ranks of a process group, at least 1.

    Each rank divides its loss sum by this; DDP then averages the gradients over the ranks,
    so the result equals one process normalising the global batch by its global count.
    """
    num = torch.tensor(float(sum(t.num_elements for t in targets)), device=device)
    if dist.is_available() and dist.is_initialized():
        dist.all_reduce(num)
        num = num / dist.get_world_size()
    return max(float(num), 1.0)


class SetCriterion(nn.Module):
    """Losses of all decoder layers against the matched ground truth.

    Args:
        matcher: the hierarchical matcher (run once per decoder layer).
        num_classes: number of map classes.
        pc_range: BEV range, to measure edge directions in metres.
        alpha, gamma: focal loss parameters.
        weights: loss weights by base name (see ``DEFAULT_LOSS_WEIGHTS``); a weight of 0
            skips that loss (e.g. ``loss_dir`` for the edge-direction ablation). The
            one-to-many terms (``loss_cls_o2m``, ...) and the dense ones
            (``DENSE_LOSS_WEIGHTS``) count with the weights given for them (0 if absent).
        one2many_k: how often the GT is repeated for the one-to-many queries (MapTRv2: 6).
    """

    def __init__(
        self,
        matcher: HungarianMatcher,
        num_classes: int,
        pc_range: Sequence[float] = PC_RANGE,
        alpha: float = 0.25,
        gamma: float = 2.0,
        weights: dict[str, float] | None = None,
        one2many_k: int = 6,
    ) -> None:
        super().__init__()
        self.one2many_k = one2many_k
        self.matcher = matcher
        self.num_classes = num_classes
        self.pc_range = tuple(float(v) for v in pc_range)
        self.alpha = alpha
        self.gamma = gamma
        self.weights = dict(DEFAULT_LOSS_WEIGHTS if weights is None else weights)

    def loss_cls(
        self, cls_logits: Tensor, targets: Sequence[Targets], matches: list[Match], num_pos: float
    ) -> dict[str, Tensor]:
        """Focal loss over all queries and classes, summed / positives."""
        target = torch.zeros_like(cls_logits)  # (B, N, C): unmatched queries are background
        for b, match in enumerate(matches):
            target[b, match.pred_idx, targets[b].labels[match.gt_idx]] = 1.0
        loss = sigmoid_focal_loss(cls_logits, target, self.alpha, self.gamma)
        return {"loss_cls": loss.sum() / num_pos}

    def loss_pts(self, src_pts: Tensor, tgt_pts: Tensor, num_pos: float) -> dict[str, Tensor]:
        """L1 between matched points ``(K, P, 2)`` (normalised), summed / positives."""
        return {"loss_pts": (src_pts - tgt_pts).abs().sum() / num_pos}

    def loss_dir(self, src_pts: Tensor, tgt_pts: Tensor, num_pos: float) -> dict[str, Tensor]:
        """``1 - cos`` between matched edges ``(K, P - 1)``, in metres, summed / positives."""
        scale = src_pts.new_tensor(
            [self.pc_range[3] - self.pc_range[0], self.pc_range[4] - self.pc_range[1]]
        )
        src_edges = (src_pts[:, 1:] - src_pts[:, :-1]) * scale  # (K, P-1, 2) metres
        tgt_edges = (tgt_pts[:, 1:] - tgt_pts[:, :-1]) * scale
        cos = functional.cosine_similarity(src_edges, tgt_edges, dim=-1, eps=1e-8)
        return {"loss_dir": (1 - cos).sum() / num_pos}

    def layer_losses(
        self,
        cls_logits: Tensor,
        pts_pred: Tensor,
        targets: Sequence[Targets],
        num_pos: float,
    ) -> dict[str, Tensor]:
        """Match one layer (``(B, N, C)``, ``(B, N, P, 2)``) and compute its losses."""
        cls_logits, pts_pred = cls_logits.float(), pts_pred.float()
        matches = self.matcher(cls_logits, pts_pred, targets)
        batch_idx = torch.cat(
            [torch.full_like(m.pred_idx, b) for b, m in enumerate(matches)]
        )  # (K,)
        pred_idx = torch.cat([m.pred_idx for m in matches])
        src_pts = pts_pred[batch_idx, pred_idx]  # (K, P, 2)
        tgt_pts = torch.cat(
            [targets[b].pts[m.gt_idx, m.perm_idx] for b, m in enumerate(matches)]
        ).to(src_pts)  # (K, P, 2): each GT in the permutation it was matched with
        losses = self.loss_cls(cls_logits, targets, matches, num_pos)
        losses.update(self.loss_pts(src_pts, tgt_pts, num_pos))
        if self.weights.get("loss_dir", 0.0) != 0.0:
            losses.update(self.loss_dir(src_pts, tgt_pts, num_pos))
        return losses

    def forward(
        self,
        cls_logits: Tensor,
        pts_pred: Tensor,
        targets: Sequence[Targets],
        num_pos: float | None = None,
    ) -> dict[str, Tensor]:
        """Unweighted losses of every decoder layer.

        Args:
            cls_logits: ``(L, B, N, C)`` logits, ``[-1]`` the final layer.
            pts_pred: ``(L, B, N, P, 2)`` normalised BEV points.
            targets: the ground truth of each sample.
            num_pos: normaliser; by default the batch's GT count averaged over the ranks
                (pass it to normalise several accumulated micro-batches as one batch).

        Returns:
            ``{"loss_cls": ..., "loss_pts": ..., "loss_dir": ..., "loss_cls_d0": ...}``.
        """
        if num_pos is None:
            num_pos = count_positives(targets, cls_logits.device)
        num_layers = cls_logits.shape[0]
        losses: dict[str, Tensor] = {}
        for layer in range(num_layers):
            layer_out = self.layer_losses(cls_logits[layer], pts_pred[layer], targets, num_pos)
            suffix = "" if layer == num_layers - 1 else f"_d{layer}"
            losses.update({f"{key}{suffix}": value for key, value in layer_out.items()})
        return losses

    def training_losses(
        self,
        outputs: dict[str, Tensor],
        batch: dict,
        num_pos: float | None = None,
        dense_scale: float = 1.0,
    ) -> dict[str, Tensor]:
        """Every loss of one training forward (``MapTR.forward_train`` outputs).

        Args:
            outputs: ``cls_logits``, ``pts`` and, when present, ``cls_logits_one2many``,
                ``pts_one2many``, ``bev_seg``, ``pv_seg``, ``depth``.
            batch: the collated batch (``gt_labels``, ``gt_pts``, ``gt_perm_mask``; the dense
                targets ``gt_bev_seg``, ``gt_pv_seg``, ``gt_depth`` for the dense heads).
            num_pos: positives normaliser of the one-to-one group (see ``forward``); the
                one-to-many group is normalised by ``one2many_k`` times as many.
            dense_scale: factor of the dense losses (means over pixels), e.g. this
                micro-batch's share of an accumulated batch.
        """
        targets = batch_targets(batch)
        if num_pos is None:
            num_pos = count_positives(targets, outputs["cls_logits"].device)
        losses = self(outputs["cls_logits"], outputs["pts"], targets, num_pos)
        if "cls_logits_one2many" in outputs:
            k = self.one2many_k
            tiled = [t.repeat(k) for t in targets]
            o2m = self(outputs["cls_logits_one2many"], outputs["pts_one2many"], tiled, num_pos * k)
            losses.update({_one2many_key(key): value for key, value in o2m.items()})
        for key, value in dense_losses(outputs, batch).items():
            losses[key] = value * dense_scale
        return losses

    def weighted_total(self, losses: dict[str, Tensor]) -> Tensor:
        """Sum of the losses times their weights (the suffix ``_dK`` is ignored)."""
        total = None
        for key, value in losses.items():
            weight = self.weights.get(_base_name(key), 0.0)
            term = weight * value
            total = term if total is None else total + term
        if total is None:
            msg = "no losses to sum"
            raise ValueError(msg)
        return total


def _one2many_key(key: str) -> str:
    """``loss_cls`` -> ``loss_cls_o2m``; ``loss_cls_d0`` -> ``loss_cls_o2m_d0``."""
    head, sep, tail = key.rpartition("_d")
    if sep and tail.isdigit():
        return f"{head}{ONE2MANY}_d{tail}"
    return f"{key}{ONE2MANY}"


def depth_classes(depth: Tensor, bins: tuple[float, float, float] = DEPTH_BINS) -> Tensor:
    """Bin index of depths in metres (``-1`` where there is no valid target: 0, or outside
    the bins)."""
    start, _, step = bins
    index = torch.floor((depth - start) / step).long()
    valid = (depth > 0) & (index >= 0) & (index < num_depth_bins(bins))
    return torch.where(valid, index, torch.full_like(index, -1))


def dense_losses(outputs: dict[str, Tensor], batch: dict) -> dict[str, Tensor]:
    """MapTRv2's dense auxiliary losses, for the heads present in ``outputs``.

    - ``loss_bev_seg``: BCE-with-logits of ``bev_seg (B, K, H, W)`` against ``gt_bev_seg``
      (positive pixels weighted ``BEV_SEG_POS_WEIGHT``), mean over pixels;
    - ``loss_pv_seg``: the same for ``pv_seg (B, N_cam, K, Hf, Wf)`` against ``gt_pv_seg``,
      over the cameras present (``camera_mask``);
    - ``loss_depth``: cross-entropy of ``depth (B, N_cam, D, Hf, Wf)`` logits at the cells
      with a depth target in ``gt_depth (B, N_cam, Hf, Wf)`` metres (0 = none), mean over
      those cells.
    """
    losses: dict[str, Tensor] = {}
    if "bev_seg" in outputs:
        logits = outputs["bev_seg"]
        target = batch["gt_bev_seg"].to(logits)
        pos = logits.new_tensor(BEV_SEG_POS_WEIGHT)
        losses["loss_bev_seg"] = functional.binary_cross_entropy_with_logits(
            logits, target, pos_weight=pos
        )
    mask = batch.get("camera_mask")
    if "pv_seg" in outputs:
        logits = outputs["pv_seg"]
        target = batch["gt_pv_seg"].to(logits)
        pos = logits.new_tensor(PV_SEG_POS_WEIGHT)
        per_pixel = functional.binary_cross_entropy_with_logits(
            logits, target, pos_weight=pos, reduction="none"
        )
        if mask is not None:
            keep = mask.to(logits)[:, :, None, None, None].expand_as(per_pixel)
            losses["loss_pv_seg"] = (per_pixel * keep).sum() / keep.sum().clamp(min=1.0)
        else:
            losses["loss_pv_seg"] = per_pixel.mean()
    if "depth" in outputs:
        logits = outputs["depth"]  # (B, N, D, Hf, Wf)
        classes = depth_classes(batch["gt_depth"].to(logits.device).float())
        if mask is not None:
            classes = torch.where(mask.bool()[:, :, None, None], classes, -1)
        flat = logits.permute(0, 1, 3, 4, 2).reshape(-1, logits.shape[2])
        target = classes.reshape(-1)
        if bool((target >= 0).any()):
            losses["loss_depth"] = functional.cross_entropy(flat, target, ignore_index=-1)
        else:
            losses["loss_depth"] = flat.sum() * 0.0
    return losses


def _base_name(key: str) -> str:
    head, sep, tail = key.rpartition("_d")
    return head if sep and tail.isdigit() else key


def build_criterion(
    num_classes: int,
    pc_range: Sequence[float] = PC_RANGE,
    cls_weight: float = 2.0,
    pts_weight: float = 5.0,
    dir_weight: float = 0.005,
    one2many_weight: float = 0.0,
    one2many_k: int = 6,
    dense_weights: dict[str, float] | None = None,
) -> SetCriterion:
    """The reference criterion: matcher costs and loss weights (2, 5) plus edge weight 0.005;
    the one-to-many group's losses weighted ``one2many_weight`` times those (MapTRv2: 1),
    and the dense losses by ``dense_weights`` (keys of ``DENSE_LOSS_WEIGHTS``)."""
    matcher = HungarianMatcher(cls_weight=cls_weight, pts_weight=pts_weight)
    weights = {"loss_cls": cls_weight, "loss_pts": pts_weight, "loss_dir": dir_weight}
    weights.update({f"{k}{ONE2MANY}": one2many_weight * w for k, w in list(weights.items())})
    weights.update(dense_weights or {})
    return SetCriterion(
        matcher, num_classes, pc_range=pc_range, weights=weights, one2many_k=one2many_k
    )
