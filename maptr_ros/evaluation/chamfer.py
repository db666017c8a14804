"""Chamfer distances between resampled map elements, for the pairs that can matter.

All lines here are ``(N, 100, 2)`` arrays of resampled points in metres (BEV frame). The
evaluator needs, for every prediction, the Chamfer distance to the ground-truth elements of
the same sample and class that lie within the largest threshold; farther pairs can only be
false positives, whatever their exact distance. So the work is:

1. ``candidate_pairs``: every (prediction, GT) pair of a sample, pruned by two exact lower
   bounds of the Chamfer distance (the gap between bounding boxes, and the mean distance of
   each side's points to the other's bounding box);
2. ``chamfer_pairs``: the exact distance of the pairs left, as the reference computes it
   (``cdist`` of the point sets, mean of row minima and of column minima, halved), in blocks;
3. ``buffers_intersect``: the reference's 2 m buffer test (flat caps, mitre joins) for the
   pairs within the threshold; see ``maptr_ros.evaluation`` for why it is kept.
"""

from __future__ import annotations

import numpy as np
import shapely

#: Half-width of the reference's buffers (``linewidth=2.`` in its scorer), metres.
BUFFER_WIDTH: float = 2.0
#: Margin of the fast buffer test against GEOS's input simplification (1 % of the width).
_BUFFER_MARGIN: float = 0.1
#: Lines shorter than this go to shapely for the buffer test (degenerate buffers).
_MIN_FAST_LENGTH: float = 1e-3


def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Reference Chamfer distance of two point sets ``(n, 2)`` and ``(m, 2)``, metres."""
    d2 = np.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=-1)
    return float((np.sqrt(d2.min(axis=1)).mean() + np.sqrt(d2.min(axis=0)).mean()) / 2)


def _bbox(lines: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return lines.min(axis=1), lines.max(axis=1)  # (N, 2) each


def _mean_dist_to_box(pts: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Mean distance of ``pts (P, n, 2)`` to the boxes ``lo, hi (P, 2)``: ``(P,)``."""
    out = np.maximum(lo[:, None, :] - pts, 0.0) + np.maximum(pts - hi[:, None, :], 0.0)
    return np.sqrt(np.sum(out * out, axis=-1)).mean(axis=1)


def all_pairs(pred_sample: np.ndarray, gt_sample: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every (prediction, GT) index pair that shares a sample id.

    Args:
        pred_sample: ``(Np,)`` sample ids of the predictions, sorted ascending.
        gt_sample: ``(Ng,)`` sample ids of the GT elements, sorted ascending.

    Returns:
        ``(pred_idx, gt_idx)``, each ``(num_pairs,)``, grouped by sample and, within one,
        ordered by prediction then GT.
    """
    num_samples = int(max(pred_sample.max(initial=-1), gt_sample.max(initial=-1))) + 1
    ng_per = np.bincount(gt_sample, minlength=num_samples)
    g_start = np.cumsum(ng_per) - ng_per
    # Every prediction pairs with all GT of its sample.
    ng_of_pred = ng_per[pred_sample]
    pred_idx = np.repeat(np.arange(len(pred_sample)), ng_of_pred)
    first = np.cumsum(ng_of_pred) - ng_of_pred
    offset = np.arange(len(pred_idx)) - np.repeat(first, ng_of_pred)
    gt_idx = g_start[pred_sample[pred_idx]] + offset
    return pred_idx, gt_idx


def candidate_pairs(
    pred_lines: np.ndarray,
    gt_lines: np.ndarray,
    pred_idx: np.ndarray,
    gt_idx: np.ndarray,
    max_dist: float,
) -> np.ndarray:
    """Mask ``(num_pairs,)`` of the pairs whose Chamfer distance may be ``<= max_dist``.

    Both bounds are exact lower bounds, so no pair with a distance ``<= max_dist`` is dropped.
    """
    p_lo, p_hi = _bbox(pred_lines)
    g_lo, g_hi = _bbox(gt_lines)
    gap = np.maximum(p_lo[pred_idx] - g_hi[gt_idx], 0.0) + np.maximum(
        g_lo[gt_idx] - p_hi[pred_idx], 0.0
    )
    keep = np.hypot(gap[:, 0], gap[:, 1]) <= max_dist
    sel = np.flatnonzero(keep)
    for s in range(0, len(sel), 4096):
        block = sel[s : s + 4096]
        pi, gi = pred_idx[block], gt_idx[block]
        ab = _mean_dist_to_box(pred_lines[pi], g_lo[gi], g_hi[gi])
        ba = _mean_dist_to_box(gt_lines[gi], p_lo[pi], p_hi[pi])
        keep[block] = (ab + ba) / 2 <= max_dist
    return keep


def chamfer_pairs(
    pred_lines: np.ndarray,
    gt_lines: np.ndarray,
    pred_idx: np.ndarray,
    gt_idx: np.ndarray,
    block: int = 16,
) -> np.ndarray:
    """Exact Chamfer distance ``(num_pairs,)`` of the pairs ``(pred_idx[k], gt_idx[k])``.

    Equal bit for bit to the reference's ``cdist``-based value (the square root is taken of
    the minima, which is exact because it is monotonic and correctly rounded).
    """
    out = np.empty(len(pred_idx))
    for s in range(0, len(pred_idx), block):
        p = pred_lines[pred_idx[s : s + block]]  # (b, n, 2)
        g = gt_lines[gt_idx[s : s + block]]  # (b, m, 2)
        dx = p[:, :, None, 0] - g[:, None, :, 0]  # (b, n, m)
        dy = p[:, :, None, 1] - g[:, None, :, 1]
        dx *= dx
        dy *= dy
        dx += dy
        ab = np.sqrt(dx.min(axis=2)).mean(axis=1)
        ba = np.sqrt(dx.min(axis=1)).mean(axis=1)
        out[s : s + block] = (ba + ab) / 2
    return out


def _lengths(lines: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.diff(lines, axis=1), axis=2).sum(axis=1)


def buffers_intersect(
    pred_lines: np.ndarray,
    gt_lines: np.ndarray,
    pred_idx: np.ndarray,
    gt_idx: np.ndarray,
    width: float = BUFFER_WIDTH,
) -> np.ndarray:
    """The reference's buffer test for pairs: ``(num_pairs,)`` bool.

    True when the flat-capped, mitre-joined buffers of half-width ``width`` of the two lines
    intersect (shapely/GEOS, as the reference). A fast sufficient test settles most pairs:
    an interior point of the prediction (inside its own buffer) whose nearest GT point is an
    interior GT point closer than ``width`` (less a margin for GEOS's simplification) lies
    inside the GT's buffer too. The remaining pairs are buffered with shapely.
    """
    result = np.zeros(len(pred_idx), dtype=bool)
    if len(pred_idx) == 0:
        return result
    n_pred, n_gt = pred_lines.shape[1], gt_lines.shape[1]
    probes = pred_lines[pred_idx][:, [n_pred // 4, n_pred // 2, (3 * n_pred) // 4]]  # (k, 3, 2)
    gts = gt_lines[gt_idx]  # (k, m, 2)
    d2 = np.sum((probes[:, :, None, :] - gts[:, None, :, :]) ** 2, axis=-1)  # (k, 3, m)
    nearest = d2.argmin(axis=2)
    near_d = np.sqrt(np.take_along_axis(d2, nearest[..., None], axis=2)[..., 0])
    interior = (nearest > 0) & (nearest < n_gt - 1)
    fast = np.any(interior & (near_d < width - _BUFFER_MARGIN), axis=1)
    long_enough = (_lengths(pred_lines[pred_idx]) > _MIN_FAST_LENGTH) & (
        _lengths(gts) > _MIN_FAST_LENGTH
    )
    fast &= long_enough
    result[fast] = True
    slow = np.flatnonzero(~fast)
    if len(slow):
        result[slow] = shapely_buffers_intersect(
            pred_lines[pred_idx[slow]], gt_lines[gt_idx[slow]], width
        )
    return result


def shapely_buffers_intersect(
    a: np.ndarray, b: np.ndarray, width: float = BUFFER_WIDTH
) -> np.ndarray:
    """Pairwise buffer test with shapely 2: lines ``a (k, n, 2)`` and ``b (k, m, 2)``."""
    buf_a = shapely.buffer(shapely.linestrings(a), width, cap_style="flat", join_style="mitre")
    buf_b = shapely.buffer(shapely.linestrings(b), width, cap_style="flat", join_style="mitre")
    return np.asarray(shapely.intersects(buf_a, buf_b), dtype=bool)
