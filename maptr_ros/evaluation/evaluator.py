"""The Chamfer-AP evaluator: ``evaluate(preds, gts) -> EvalResult``.

See ``maptr_ros.evaluation`` for the protocol and where it follows or departs from the
reference implementation.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from maptr_ros.classes import CLASS_NAMES, NUM_CLASSES
from maptr_ros.elements import MapElement
from maptr_ros.errors import MaptrError
from maptr_ros.evaluation.ap import average_precision, pr_curve
from maptr_ros.evaluation.chamfer import (
    Lines,
    all_pairs,
    box_distance,
    buffers_intersect,
    candidate_pairs,
    decisive_chamfer,
)
from maptr_ros.evaluation.matching import nearest_gt, sample_ranks, tp_fp
from maptr_ros.formats.reference_json import gc_paused
from maptr_ros.geometry import resample_polylines_xy

#: Chamfer thresholds of the reference protocol, metres.
THRESHOLDS: tuple[float, ...] = (0.5, 1.0, 1.5)
#: Points both sides are resampled to before the Chamfer distance.
EVAL_POINTS: int = 100
#: Pairs per block in the vectorised pair tests (small temporaries, reused memory).
_PAIR_BLOCK: int = 16384


class EvalError(MaptrError, ValueError):
    """Predictions and ground truth cannot be evaluated together."""


@dataclass(frozen=True)
class EvalResult:
    """Chamfer AP of a set of predictions. All APs are percentages (0-100).

    Attributes:
        thresholds: the Chamfer thresholds, metres.
        class_names: class names in class-id order.
        ap_pct: ``(num_classes, num_thresholds)`` AP per class and threshold.
        class_ap_pct: ``(num_classes,)`` AP per class (mean over thresholds).
        map_pct: the mean of ``class_ap_pct`` (classes without GT count as 0).
        num_gt: ``(num_classes,)`` GT elements per class.
        num_pred: ``(num_classes,)`` predictions per class (those with >= 2 points).
        num_samples: samples evaluated.
        curves: ``{(class_id, threshold): (recall, precision)}`` float32 arrays in
            descending score order, for precision-recall plots.
    """

    thresholds: tuple[float, ...]
    class_names: tuple[str, ...]
    ap_pct: np.ndarray
    class_ap_pct: np.ndarray
    map_pct: float
    num_gt: np.ndarray
    num_pred: np.ndarray
    num_samples: int
    curves: dict[tuple[int, float], tuple[np.ndarray, np.ndarray]] = field(repr=False)

    def format_table(self) -> str:
        """A plain-text table: AP per class at each threshold, AP per class, mAP."""
        thr_cols = [f"AP@{t:g}m" for t in self.thresholds]
        header = ["class", "GT", "pred", *thr_cols, "AP"]
        rows = [
            [
                name,
                str(int(self.num_gt[c])),
                str(int(self.num_pred[c])),
                *(f"{v:.2f}" for v in self.ap_pct[c]),
                f"{self.class_ap_pct[c]:.2f}",
            ]
            for c, name in enumerate(self.class_names)
        ]
        map_row = [
            "mAP",
            "",
            "",
            *(f"{v:.2f}" for v in self.ap_pct.mean(axis=0)),
            f"{self.map_pct:.2f}",
        ]
        table = [header, *rows, map_row]
        widths = [max(len(r[i]) for r in table) for i in range(len(header))]

        def line(r: list[str]) -> str:
            return "  ".join(
                v.ljust(w) if i == 0 else v.rjust(w)
                for i, (v, w) in enumerate(zip(r, widths, strict=True))
            )

        rule = "-" * len(line(header))
        return "\n".join([line(header), rule, *map(line, rows), rule, line(map_row)])

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary (percentages), without the curves."""
        return {
            "unit": "percent",
            "thresholds_m": list(self.thresholds),
            "num_samples": self.num_samples,
            "mAP": self.map_pct,
            "classes": {
                name: {
                    "AP": float(self.class_ap_pct[c]),
                    "AP_per_threshold": {
                        f"{t:g}": float(self.ap_pct[c, k]) for k, t in enumerate(self.thresholds)
                    },
                    "num_gt": int(self.num_gt[c]),
                    "num_pred": int(self.num_pred[c]),
                }
                for c, name in enumerate(self.class_names)
            },
            "mAP_per_threshold": {
                f"{t:g}": float(self.ap_pct[:, k].mean()) for k, t in enumerate(self.thresholds)
            },
        }


@dataclass(frozen=True)
class _ClassData:
    """One class over all samples: raw vertices, sample ids (ascending), scores.

    Predictions of fewer than 2 points are left out (the reference skips them).
    """

    pred_pts: list[np.ndarray]  # Np arrays (K_i, 2)
    pred_sample: np.ndarray  # (Np,) int64
    pred_scores: np.ndarray  # (Np,) float64
    gt_pts: list[np.ndarray]  # Ng arrays (K_j, 2)
    gt_sample: np.ndarray  # (Ng,) int64
    pred_index: np.ndarray  # (Np,) int64 position in its sample's list of predictions
    gt_index: np.ndarray  # (Ng,) int64 position in its sample's list of GT elements


def _check_tokens(
    preds: Mapping[str, Sequence[MapElement]], gts: Mapping[str, Sequence[MapElement]]
) -> None:
    extra = [t for t in preds if t not in gts]
    if extra:
        msg = (
            f"predictions for {len(extra)} sample(s) without ground truth "
            f"(first: {extra[0]!r}); results pair with ground truth by sample_token"
        )
        raise EvalError(msg)


def _resampled_xy(
    lines: list[np.ndarray], num_points: int, keep_exact: bool
) -> tuple[np.ndarray, np.ndarray]:
    """x, y ``(N, num_points)``; with ``keep_exact``, lines of num_points points are kept."""
    as_is = np.array([keep_exact and len(p) == num_points for p in lines], dtype=bool)
    if not as_is.any():
        return resample_polylines_xy(lines, num_points)
    x = np.empty((len(lines), num_points))
    y = np.empty((len(lines), num_points))
    kept = np.stack([np.asarray(p, np.float64) for p, a in zip(lines, as_is, strict=True) if a])
    x[as_is], y[as_is] = kept[:, :, 0], kept[:, :, 1]
    if (~as_is).any():
        rest = [p for p, a in zip(lines, as_is, strict=True) if not a]
        x[~as_is], y[~as_is] = resample_polylines_xy(rest, num_points)
    return x, y


def _gather(
    preds: Mapping[str, Sequence[MapElement]], gts: Mapping[str, Sequence[MapElement]]
) -> list[_ClassData]:
    """Every element's vertices split by class, samples in ground-truth order."""
    gt_pts: list[np.ndarray] = []
    gt_cls: list[int] = []
    gt_sample: list[int] = []
    pred_pts: list[np.ndarray] = []
    pred_cls: list[int] = []
    pred_sample: list[int] = []
    pred_score: list[float] = []
    gt_index: list[int] = []
    pred_index: list[int] = []
    for s, (token, gt_elements) in enumerate(gts.items()):
        gt_pts += [e.pts_bev for e in gt_elements]
        gt_cls += [e.class_id for e in gt_elements]
        gt_sample += [s] * len(gt_elements)
        gt_index += range(len(gt_elements))
        elements = preds.get(token, ())
        pred_pts += [e.pts_bev for e in elements]
        pred_cls += [e.class_id for e in elements]
        pred_sample += [s] * len(elements)
        pred_score += [e.score for e in elements]
        pred_index += range(len(elements))
    # The reference skips predictions of fewer than 2 points.
    usable = np.fromiter(map(len, pred_pts), dtype=np.int64, count=len(pred_pts)) >= 2
    p_cls = np.array(pred_cls, dtype=np.int64)
    p_sample = np.array(pred_sample, dtype=np.int64)
    p_score = np.array(pred_score, dtype=np.float64)
    g_cls = np.array(gt_cls, dtype=np.int64)
    g_sample = np.array(gt_sample, dtype=np.int64)
    p_index = np.array(pred_index, dtype=np.int64)
    g_index = np.array(gt_index, dtype=np.int64)
    out = []
    for c in range(NUM_CLASSES):
        pm = np.flatnonzero((p_cls == c) & usable)
        gm = np.flatnonzero(g_cls == c)
        out.append(
            _ClassData(
                pred_pts=[pred_pts[i] for i in pm.tolist()],
                pred_sample=p_sample[pm],
                pred_scores=p_score[pm],
                gt_pts=[gt_pts[i] for i in gm.tolist()],
                gt_sample=g_sample[gm],
                pred_index=p_index[pm],
                gt_index=g_index[gm],
            )
        )
    return out


def _vertex_boxes(lines: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Bounding boxes ``lo, hi (N, 2)`` of the vertices of lines ``(K_i, 2)``, K_i >= 1.

    Raises:
        ValueError: a line is not ``(K, 2)`` with ``K >= 1`` (as resampling would).
    """
    if not lines:
        return np.zeros((0, 2)), np.zeros((0, 2))
    counts = np.fromiter(map(len, lines), dtype=np.int64, count=len(lines))
    try:
        flat = np.concatenate(lines).astype(np.float64, copy=False)
    except ValueError:
        flat = np.zeros((0, 0))
    if flat.ndim != 2 or flat.shape[1] != 2 or np.any(counts < 1):
        resample_polylines_xy(lines, 2)  # raises, naming the line
    starts = np.cumsum(counts) - counts
    return np.minimum.reduceat(flat, starts), np.maximum.reduceat(flat, starts)


def _box_size(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``(N,)`` the largest coordinate magnitude of each box ``(N, 2)``, at least 1."""
    return np.abs(np.concatenate([lo, hi], axis=1)).max(axis=1, initial=1.0)


def _reachable_pairs(
    data: _ClassData, max_dist: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The (prediction, GT) pairs of a sample whose vertex boxes are within ``max_dist``.

    The resampled points lie on the segments between the vertices (to within rounding), so
    their boxes lie inside the vertex boxes and the gap between the vertex boxes is a lower
    bound of the gap between the resampled boxes, which ``candidate_pairs`` tests first:
    with a margin far above the rounding, no pair that it would keep is lost here. Only the
    elements of the pairs kept need resampling.

    Returns:
        ``(pred_used, gt_used, pred_idx, gt_idx)``: the predictions and GT elements in some
        pair (ascending indices into the class's), and the pairs as indices into those two.
    """
    p_lo, p_hi = _vertex_boxes(data.pred_pts)
    g_lo, g_hi = _vertex_boxes(data.gt_pts)
    p_size, g_size = _box_size(p_lo, p_hi), _box_size(g_lo, g_hi)
    pi, gi = all_pairs(data.pred_sample, data.gt_sample)
    keep = np.zeros(len(pi), dtype=bool)
    for s in range(0, len(pi), _PAIR_BLOCK):  # blocks keep the temporaries small
        bp, bg = pi[s : s + _PAIR_BLOCK], gi[s : s + _PAIR_BLOCK]
        gap = box_distance(p_lo[bp], p_hi[bp], g_lo[bg], g_hi[bg])
        keep[s : s + _PAIR_BLOCK] = gap <= max_dist + 1e-6 * np.maximum(p_size[bp], g_size[bg])
    pi, gi = pi[keep], gi[keep]
    p_mask = np.zeros(len(data.pred_sample), dtype=bool)
    g_mask = np.zeros(len(data.gt_sample), dtype=bool)
    p_mask[pi] = True
    g_mask[gi] = True
    p_rank = np.cumsum(p_mask) - 1  # index among the used ones
    g_rank = np.cumsum(g_mask) - 1
    return np.flatnonzero(p_mask), np.flatnonzero(g_mask), p_rank[pi], g_rank[gi]


def _nearest_gt_of_class(
    data: _ClassData, thresholds: tuple[float, ...], num_points: int
) -> tuple[np.ndarray, np.ndarray]:
    """Each prediction's nearest GT (whose buffer meets its own) within the largest threshold.

    Returns ``(gt, dist)``, each ``(Np,)``: GT indices into the class's (-1 for none) and
    the distances (inf for none).
    """
    max_dist = max(thresholds)
    pred_used, gt_used, pred_idx, gt_idx = _reachable_pairs(data, max_dist)
    # The reference resamples every GT, but uses a prediction that already has num_points
    # points as it is.
    pred = Lines.from_xy(
        *_resampled_xy([data.pred_pts[i] for i in pred_used.tolist()], num_points, True)
    )
    gt = Lines.from_xy(
        *_resampled_xy([data.gt_pts[i] for i in gt_used.tolist()], num_points, False)
    )
    keep = candidate_pairs(pred, gt, pred_idx, gt_idx, max_dist)
    pred_idx, gt_idx = pred_idx[keep], gt_idx[keep]
    dist = decisive_chamfer(pred, gt, pred_idx, gt_idx, thresholds)
    near = dist <= max_dist
    pred_idx, gt_idx, dist = pred_idx[near], gt_idx[near], dist[near]
    meet = buffers_intersect(pred, gt, pred_idx, gt_idx)
    best, best_dist = nearest_gt(len(pred_used), pred_idx[meet], gt_idx[meet], dist[meet])
    out_gt = np.full(len(data.pred_sample), -1, dtype=np.int64)
    out_dist = np.full(len(data.pred_sample), np.inf)
    found = best >= 0
    out_gt[pred_used[found]] = gt_used[best[found]]
    out_dist[pred_used] = best_dist
    return out_gt, out_dist


def _nearest_gt_by_class(
    per_class: list[_ClassData], thresholds: tuple[float, ...], num_points: int
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``_nearest_gt_of_class`` for every class, in threads.

    The classes are independent and numpy releases the GIL in its array loops, so the
    resampling and distance work of the classes runs in threads, one per core.
    """
    workers = max(1, min(NUM_CLASSES, os.cpu_count() or 1))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(lambda d: _nearest_gt_of_class(d, thresholds, num_points), per_class))


@dataclass(frozen=True)
class ClassDetections:
    """Every detection of one class, decided: what AP needs, per sample.

    Attributes:
        pred_sample: ``(Np,)`` int64 sample index (ground-truth order) of each prediction.
        pred_scores: ``(Np,)`` float64 scores.
        tp: ``(T, Np)`` float32 true-positive flags at each threshold (false positive
            where 0).
        gt_sample: ``(Ng,)`` int64 sample index of each GT element.
        matched_gt: ``(T, Np)`` int64 the GT element (index into this class's, as
            ``gt_sample``) each true positive matched at each threshold, -1 for a false
            positive; None where not kept (re-scored copies).
        pred_index: ``(Np,)`` int64 each prediction's position in its sample's list.
        gt_index: ``(Ng,)`` int64 each GT element's position in its sample's list.
    """

    pred_sample: np.ndarray
    pred_scores: np.ndarray
    tp: np.ndarray
    gt_sample: np.ndarray
    matched_gt: np.ndarray | None = None
    pred_index: np.ndarray | None = None
    gt_index: np.ndarray | None = None


def match_detections(
    preds: Mapping[str, Sequence[MapElement]],
    gts: Mapping[str, Sequence[MapElement]],
    thresholds: Sequence[float] = THRESHOLDS,
    num_points: int = EVAL_POINTS,
) -> list[ClassDetections]:
    """Decide every prediction (true or false positive at each threshold), per class.

    The expensive half of ``evaluate``; matching is per sample, so the result can be
    re-scored over any selection of samples (``maptr_ros.evaluation.bootstrap``). Arguments
    and errors as ``evaluate``.
    """
    _check_tokens(preds, gts)
    thresholds = tuple(float(t) for t in thresholds)
    with gc_paused():
        per_class = _gather(preds, gts)
        nearest = _nearest_gt_by_class(per_class, thresholds, num_points)
    out = []
    for data, (best_gt, best_dist) in zip(per_class, nearest, strict=True):
        rank = sample_ranks(data.pred_sample, data.pred_scores)
        tp = np.zeros((len(thresholds), len(data.pred_scores)), dtype=np.float32)
        for k, thr in enumerate(thresholds):
            tp[k] = tp_fp(best_gt, best_dist, rank, thr)[0]
        matched = np.where(tp > 0, best_gt[None, :], -1)
        out.append(
            ClassDetections(
                data.pred_sample, data.pred_scores, tp, data.gt_sample,
                matched, data.pred_index, data.gt_index,
            )
        )  # fmt: skip
    return out


def score_detections(
    detections: Sequence[ClassDetections], thresholds: Sequence[float], num_samples: int
) -> EvalResult:
    """The APs of decided detections (``match_detections``) over all their samples."""
    thresholds = tuple(float(t) for t in thresholds)
    ap = np.zeros((NUM_CLASSES, len(thresholds)))
    curves: dict[tuple[int, float], tuple[np.ndarray, np.ndarray]] = {}
    for c, det in enumerate(detections):
        for k, thr in enumerate(thresholds):
            tp = det.tp[k]
            recall, precision = pr_curve(tp, 1.0 - tp, det.pred_scores, len(det.gt_sample))
            ap[c, k] = average_precision(recall, precision)
            curves[(c, thr)] = (recall, precision)
    class_ap = ap.mean(axis=1)
    return EvalResult(
        thresholds=thresholds,
        class_names=CLASS_NAMES,
        ap_pct=ap * 100.0,
        class_ap_pct=class_ap * 100.0,
        map_pct=float(class_ap.mean() * 100.0),
        num_gt=np.array([len(d.gt_sample) for d in detections]),
        num_pred=np.array([len(d.pred_scores) for d in detections]),
        num_samples=num_samples,
        curves=curves,
    )


def evaluate(
    preds: Mapping[str, Sequence[MapElement]],
    gts: Mapping[str, Sequence[MapElement]],
    thresholds: Sequence[float] = THRESHOLDS,
    num_points: int = EVAL_POINTS,
) -> EvalResult:
    """Chamfer AP of predictions against ground truth, the reference protocol.

    Args:
        preds: ``{sample_token: [MapElement]}`` predictions (metres, BEV frame), with scores.
        gts: ``{sample_token: [MapElement]}`` ground truth, raw vertices. Every sample here
            is evaluated; a sample missing from ``preds`` has no predictions.
        thresholds: Chamfer thresholds, metres.
        num_points: points both sides are resampled to.

    Returns:
        The APs in percent (see ``EvalResult``).

    Raises:
        EvalError: ``preds`` holds a sample token that ``gts`` lacks.
    """
    detections = match_detections(preds, gts, thresholds, num_points)
    return score_detections(detections, thresholds, len(gts))
