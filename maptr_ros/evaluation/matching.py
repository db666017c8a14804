"""Greedy per-sample matching of predictions to ground truth, vectorised over all samples.

The reference walks the predictions of one sample and class in descending score; each takes
its nearest GT (smallest Chamfer distance among the GT whose buffers meet its own) if that GT
is within the threshold and not yet taken; otherwise it is a false positive (there is no
fall-back to the second-nearest GT). Since a prediction's nearest GT does not depend on the
others, this equals: among the predictions whose nearest GT is within the threshold, the
best-ranked one per GT is the true positive, every other prediction a false positive. That
is what ``tp_fp`` computes, for all samples at once.
"""

from __future__ import annotations

import numpy as np


def nearest_gt(
    num_preds: int, pred_idx: np.ndarray, gt_idx: np.ndarray, dist: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Each prediction's nearest GT among the scored pairs.

    Args:
        num_preds: number of predictions.
        pred_idx, gt_idx, dist: ``(K,)`` the scored (prediction, GT) pairs and their Chamfer
            distances; GT indices of one sample increase in the sample's GT order.

    Returns:
        ``(gt, dist)``, each ``(num_preds,)``: the nearest GT (-1 when a prediction has no
        scored pair) and its distance (inf when none). Ties go to the first GT, as
        ``argmax`` does in the reference.
    """
    best_gt = np.full(num_preds, -1, dtype=np.int64)
    best_dist = np.full(num_preds, np.inf)
    if len(pred_idx):
        order = np.lexsort((gt_idx, dist, pred_idx))
        first = np.ones(len(order), dtype=bool)
        first[1:] = pred_idx[order][1:] != pred_idx[order][:-1]
        chosen = order[first]
        best_gt[pred_idx[chosen]] = gt_idx[chosen]
        best_dist[pred_idx[chosen]] = dist[chosen]
    return best_gt, best_dist


def sample_ranks(sample: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """Rank ``(N,)`` of every prediction within its sample, by descending score.

    Reproduces the reference's per-sample ``np.argsort(-scores)``: where a sample has tied
    scores, numpy's default (unstable) sort is called on that sample alone, so ties are
    broken exactly as the reference breaks them.

    Args:
        sample: ``(N,)`` sample ids, sorted ascending (predictions grouped by sample, in
            file order within a sample).
        scores: ``(N,)`` float64 scores.
    """
    n = len(sample)
    rank = np.empty(n, dtype=np.int64)
    if n == 0:
        return rank
    order = np.lexsort((-scores, sample))
    start = np.searchsorted(sample, sample)  # first index of each prediction's sample
    rank[order] = np.arange(n) - start[order]
    s_sorted, v_sorted = sample[order], scores[order]
    tied = (s_sorted[1:] == s_sorted[:-1]) & (v_sorted[1:] == v_sorted[:-1])
    for s in np.unique(s_sorted[1:][tied]):
        lo, hi = np.searchsorted(sample, [s, s + 1])
        local = np.argsort(-scores[lo:hi])
        rank[lo + local] = np.arange(hi - lo)
    return rank


def tp_fp(
    best_gt: np.ndarray, best_dist: np.ndarray, rank: np.ndarray, threshold: float
) -> tuple[np.ndarray, np.ndarray]:
    """True/false positive flags ``(N,)`` float32 (as the reference) at one threshold.

    Args:
        best_gt: ``(N,)`` nearest GT of each prediction (global ids, -1 for none).
        best_dist: ``(N,)`` its Chamfer distance, metres.
        rank: ``(N,)`` rank of each prediction within its sample (0 = highest score).
        threshold: metres; a match needs ``distance <= threshold``.
    """
    n = len(best_gt)
    tp = np.zeros(n, dtype=np.float32)
    within = np.flatnonzero((best_gt >= 0) & (best_dist <= threshold))
    if len(within):
        order = within[np.lexsort((rank[within], best_gt[within]))]
        first = np.ones(len(order), dtype=bool)
        first[1:] = best_gt[order][1:] != best_gt[order][:-1]
        tp[order[first]] = 1.0
    fp = (1.0 - tp).astype(np.float32)
    return tp, fp
