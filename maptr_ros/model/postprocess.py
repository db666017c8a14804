"""From network outputs to map elements in metres (the reference's inference rule).

Scores are the sigmoid of the final layer's logits; the top ``k`` (query, class) pairs of a
sample become its elements (label = flat index % num_classes), without threshold or NMS.

Closed elements. Pedestrian crossings are polygons: they are always marked closed and their
ring is closed by setting the last point to the first (the network learns rings as 20 points
with the first repeated as the last, so this moves one point by its residual error).
A boundary is marked closed (and closed the same way) when its first and last points lie
within ``close_tol`` metres (default 1 m, under the smallest evaluation threshold of 1.5 m
but well above a trained ring's endpoint error); open boundaries end at the range edge,
far apart. Dividers are always open.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from maptr_ros.classes import MapClass
from maptr_ros.elements import MapElement
from maptr_ros.frames import PC_RANGE, denormalize_bev

#: Elements kept per sample (reference: 50).
DEFAULT_TOP_K: int = 50
#: Endpoint distance (metres) below which a boundary counts as a closed ring.
DEFAULT_CLOSE_TOL: float = 1.0


@torch.no_grad()
def topk_pairs(cls_logits: Tensor, top_k: int = DEFAULT_TOP_K) -> tuple[Tensor, Tensor, Tensor]:
    """The reference's top-k over all (query, class) pairs of ``(B, N, C)`` logits.

    Returns:
        scores ``(B, k)`` (sigmoid, descending), labels ``(B, k)`` (flat index % C) and query
        indices ``(B, k)`` (flat index // C), int64.
    """
    b, n, c = cls_logits.shape
    scores = cls_logits.float().sigmoid().reshape(b, n * c)  # (B, N*C)
    top_scores, flat_idx = scores.topk(min(top_k, n * c), dim=1)
    return top_scores, flat_idx % c, flat_idx // c


@torch.no_grad()
def decode_topk(
    cls_logits: Tensor, pts_norm: Tensor, top_k: int = DEFAULT_TOP_K
) -> tuple[Tensor, Tensor, Tensor]:
    """Top-k (query, class) pairs of one layer's outputs.

    Args:
        cls_logits: ``(B, N, C)`` logits.
        pts_norm: ``(B, N, P, 2)`` normalised BEV points.
        top_k: pairs kept per sample (clipped to ``N * C``).

    Returns:
        scores ``(B, k)`` descending, labels ``(B, k)`` int64, pts ``(B, k, P, 2)`` normalised.
    """
    top_scores, labels, query = topk_pairs(cls_logits, top_k)
    pts = torch.gather(
        pts_norm.float(), 1, query[..., None, None].expand(-1, -1, *pts_norm.shape[2:])
    )  # (B, k, P, 2)
    return top_scores, labels, pts


def to_elements(
    scores: np.ndarray,
    labels: np.ndarray,
    pts_bev: np.ndarray,
    score_threshold: float = 0.0,
    close_tol: float = DEFAULT_CLOSE_TOL,
) -> list[MapElement]:
    """Map elements of one sample from ``(k,)`` scores, ``(k,)`` labels, ``(k, P, 2)`` metres."""
    elements = []
    for score, label, pts_raw in zip(scores, labels, pts_bev, strict=True):
        if score < score_threshold:
            continue
        pts = np.array(pts_raw, dtype=np.float64)
        closed = label == MapClass.PED_CROSSING or (
            label == MapClass.BOUNDARY and float(np.linalg.norm(pts[0] - pts[-1])) < close_tol
        )
        if closed:
            pts[-1] = pts[0]
        elements.append(MapElement(int(label), pts, float(score), bool(closed)))
    return elements


@torch.no_grad()
def postprocess(
    cls_logits: Tensor,
    pts_norm: Tensor,
    pc_range: Sequence[float] = PC_RANGE,
    top_k: int = DEFAULT_TOP_K,
    score_threshold: float = 0.0,
    close_tol: float = DEFAULT_CLOSE_TOL,
) -> list[list[MapElement]]:
    """Map elements in metres (BEV frame) per sample from the model's outputs.

    Args:
        cls_logits: ``(L, B, N, C)`` or ``(B, N, C)`` logits; with ``L`` the last layer is used.
        pts_norm: ``(L, B, N, P, 2)`` or ``(B, N, P, 2)`` normalised BEV points.
        pc_range: the BEV range the points are normalised to.
        top_k: elements kept per sample before the threshold.
        score_threshold: drop elements scoring below this.
        close_tol: endpoint distance (metres) under which a boundary is closed.

    Returns:
        Per sample, elements in descending score.
    """
    if cls_logits.dim() == 4:
        cls_logits, pts_norm = cls_logits[-1], pts_norm[-1]
    scores, labels, pts = decode_topk(cls_logits, pts_norm, top_k)
    pts_bev = denormalize_bev(pts, tuple(pc_range)).cpu().numpy()  # (B, k, P, 2) metres
    scores_np, labels_np = scores.cpu().numpy(), labels.cpu().numpy()
    return [
        to_elements(scores_np[b], labels_np[b], pts_bev[b], score_threshold, close_tol)
        for b in range(len(scores_np))
    ]
