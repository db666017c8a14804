"""Precision-recall curves and VOC area AP, with the reference's float32 arithmetic.

The reference keeps true/false positive flags as float32, so its cumulative counts, recall,
precision and AP are float32 too: perfect predictions give an AP of 0.99999994 rather than 1
(the float32 sum of the recall steps). These functions reproduce that arithmetic exactly.
"""

from __future__ import annotations

import numpy as np


def pr_curve(
    tp: np.ndarray, fp: np.ndarray, scores: np.ndarray, num_gt: int
) -> tuple[np.ndarray, np.ndarray]:
    """Recall and precision over all detections of a class, ranked by score.

    Args:
        tp: ``(D,)`` float32 true-positive flags, in the order of ``scores``.
        fp: ``(D,)`` float32 false-positive flags.
        scores: ``(D,)`` float64 scores; ranked with ``np.argsort(-scores)`` (numpy's
            default sort, as the reference, so ties fall the same way).
        num_gt: number of GT elements of the class.

    Returns:
        ``(recall, precision)``, each ``(D,)`` float32, in descending score order.
    """
    order = np.argsort(-scores)
    tp_cum = np.cumsum(tp[order], axis=0)
    fp_cum = np.cumsum(fp[order], axis=0)
    eps = np.finfo(np.float32).eps
    recall = tp_cum / np.maximum(num_gt, eps)
    precision = tp_cum / np.maximum(tp_cum + fp_cum, eps)
    return recall, precision


def average_precision(recall: np.ndarray, precision: np.ndarray) -> float:
    """VOC area AP in [0, 1]: recall padded with 0 and 1, precision with 0 and 0, the
    precision made monotonic from the right, then the sum of precision x recall steps
    (float32, as the reference)."""
    zeros = np.zeros(1, dtype=recall.dtype)
    mrec = np.concatenate([zeros, recall, np.ones(1, dtype=recall.dtype)])
    mpre = np.concatenate([zeros, precision, zeros])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    steps = np.flatnonzero(mrec[1:] != mrec[:-1])
    return float(np.float32(np.sum((mrec[steps + 1] - mrec[steps]) * mpre[steps + 1])))
