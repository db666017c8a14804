"""A slow, plain, loop-based implementation of the same Chamfer-AP protocol.

This module exists only to check ``maptr_ros.evaluation.evaluate``: the tests and the
benchmark compare the two. It follows the reference implementation's structure step by step
(per class, per sample, per prediction/GT pair, shapely buffers, ``scipy`` ``cdist``, a
greedy loop over the predictions, the VOC area with an explicit loop) and shares no code
with the fast path except ``resample_polyline``. Do not use it for real evaluations: it is
one to two orders of magnitude slower.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import shapely
from scipy.spatial.distance import cdist

from maptr_ros.classes import NUM_CLASSES
from maptr_ros.elements import MapElement
from maptr_ros.geometry import resample_polyline


def _lines_of_class(
    elements: Sequence[MapElement], class_id: int, num_points: int, is_pred: bool
) -> tuple[list[np.ndarray], list[float]]:
    lines, scores = [], []
    for e in elements:
        if e.class_id != class_id:
            continue
        pts = np.asarray(e.pts_bev, dtype=np.float64).reshape(-1, 2)
        if is_pred and len(pts) < 2:
            continue
        if is_pred and len(pts) == num_points:
            lines.append(pts)
        else:
            lines.append(resample_polyline(pts, num_points))
        scores.append(float(e.score))
    return lines, scores


def _buffer(line: np.ndarray) -> shapely.Geometry:
    return shapely.LineString(line).buffer(2.0, cap_style="flat", join_style="mitre")


def _sample_tp_fp(
    pred_lines: list[np.ndarray], scores: list[float], gt_lines: list[np.ndarray], thr: float
) -> tuple[np.ndarray, np.ndarray]:
    n_pred, n_gt = len(pred_lines), len(gt_lines)
    tp = np.zeros(n_pred, dtype=np.float32)
    fp = np.zeros(n_pred, dtype=np.float32)
    if n_gt == 0:
        fp[:] = 1
        return tp, fp
    if n_pred == 0:
        return tp, fp
    score_matrix = np.full((n_pred, n_gt), -100.0)  # negative Chamfer distance
    pred_buffers = [_buffer(p) for p in pred_lines]
    gt_buffers = [_buffer(g) for g in gt_lines]
    for i in range(n_pred):
        for j in range(n_gt):
            if pred_buffers[i].intersects(gt_buffers[j]):
                d = cdist(pred_lines[i], gt_lines[j], "euclidean")
                score_matrix[i, j] = -(d.min(axis=0).mean() + d.min(axis=1).mean()) / 2
    best = score_matrix.max(axis=1)
    best_gt = score_matrix.argmax(axis=1)
    covered = np.zeros(n_gt, dtype=bool)
    for i in np.argsort(-np.array(scores)):
        if best[i] >= -thr and not covered[best_gt[i]]:
            covered[best_gt[i]] = True
            tp[i] = 1
        else:
            fp[i] = 1
    return tp, fp


def _voc_area(recall: np.ndarray, precision: np.ndarray) -> float:
    mrec = np.concatenate([[0], recall, [1]]).astype(recall.dtype)
    mpre = np.concatenate([[0], precision, [0]]).astype(precision.dtype)
    for i in range(len(mpre) - 1, 0, -1):
        mpre[i - 1] = max(mpre[i - 1], mpre[i])
    steps = [i for i in range(len(mrec) - 1) if mrec[i + 1] != mrec[i]]
    area = np.array([(mrec[i + 1] - mrec[i]) * mpre[i + 1] for i in steps], dtype=np.float32)
    return float(np.float32(area.sum()))


def evaluate_loop(
    preds: Mapping[str, Sequence[MapElement]],
    gts: Mapping[str, Sequence[MapElement]],
    thresholds: Sequence[float] = (0.5, 1.0, 1.5),
    num_points: int = 100,
) -> np.ndarray:
    """AP ``(num_classes, num_thresholds)`` as fractions in [0, 1], by plain loops.

    Samples are taken in ``gts`` order and paired by token, as ``evaluate`` does.
    """
    ap = np.zeros((NUM_CLASSES, len(thresholds)))
    for c in range(NUM_CLASSES):
        per_sample = []
        for token, gt_elements in gts.items():
            p_lines, p_scores = _lines_of_class(preds.get(token, ()), c, num_points, True)
            g_lines, _ = _lines_of_class(gt_elements, c, num_points, False)
            per_sample.append((p_lines, p_scores, g_lines))
        num_gt = sum(len(g) for _, _, g in per_sample)
        all_scores = np.array([s for _, scores, _ in per_sample for s in scores], dtype=np.float64)
        for k, thr in enumerate(thresholds):
            tps, fps = [], []
            for p_lines, p_scores, g_lines in per_sample:
                tp, fp = _sample_tp_fp(p_lines, p_scores, g_lines, thr)
                tps.append(tp)
                fps.append(fp)
            order = np.argsort(-all_scores)
            tp_all = np.concatenate([np.zeros(0, np.float32), *tps])[order]
            fp_all = np.concatenate([np.zeros(0, np.float32), *fps])[order]
            tp_cum = np.cumsum(tp_all)
            fp_cum = np.cumsum(fp_all)
            eps = np.finfo(np.float32).eps
            recall = tp_cum / np.maximum(num_gt, eps)
            precision = tp_cum / np.maximum(tp_cum + fp_cum, eps)
            ap[c, k] = _voc_area(recall, precision)
    return ap
