"""Chamfer distances between resampled map elements, for the pairs that can matter.

All lines here are resampled to the same number of points, metres (BEV frame), held as
``Lines`` (x and y arrays apart). The evaluator needs, for every prediction, the Chamfer
distance to the ground-truth elements of the same sample and class that lie within the
largest threshold; farther pairs can only be false positives, whatever their exact
distance. So the work is:

1. ``all_pairs`` then ``candidate_pairs``: every (prediction, GT) pair of a sample, pruned by
   exact lower bounds of the Chamfer distance (bounding boxes, then boxes of runs of points);
2. ``decisive_chamfer``: a float32 distance with an error bound for the pairs left,
   recomputed exactly (``chamfer_pairs``: ``cdist`` of the point sets, mean of row minima
   and of column minima, halved, bit for bit the reference's value) wherever the bound
   touches a threshold or a competing pair;
3. ``buffers_intersect``: the reference's 2 m buffer test (flat caps, mitre joins) for the
   pairs within the threshold; see ``maptr_ros.evaluation`` for why it is kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

#: Half-width of the reference's buffers (``linewidth=2.`` in its scorer), metres.
BUFFER_WIDTH: float = 2.0
#: Margin of the fast buffer test against GEOS's input simplification (1 % of the width).
_BUFFER_MARGIN: float = 0.1
#: Lines whose bounding box is smaller than this go to shapely for the buffer test.
_MIN_FAST_LENGTH: float = 1e-3
#: Slack on the lower bounds against rounding (they must never exceed the true distance).
_SLACK: float = 1e-9


def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Reference Chamfer distance of two point sets ``(n, 2)`` and ``(m, 2)``, metres."""
    d2 = np.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=-1)
    return float((np.sqrt(d2.min(axis=1)).mean() + np.sqrt(d2.min(axis=0)).mean()) / 2)


@dataclass(frozen=True)
class Lines:
    """Resampled lines as separate, contiguous x and y arrays ``(N, n)``, metres.

    This layout keeps every reduction over a line's points contiguous (several times faster
    than reducing the middle axis of ``(N, n, 2)``). Built once per class.
    """

    x: np.ndarray
    y: np.ndarray
    lo: np.ndarray  # (N, 2) bounding-box corners
    hi: np.ndarray
    chunk_lo: np.ndarray  # (N, C, 2) boxes of C runs of consecutive points
    chunk_hi: np.ndarray

    @property
    def extent(self) -> np.ndarray:
        """``(N,)`` the larger side of each bounding box (0 for a zero-length line)."""
        return (self.hi - self.lo).max(axis=1)

    @classmethod
    def from_points(cls, pts: np.ndarray, num_chunks: int = 10) -> Lines:
        """From ``(N, n, 2)`` points."""
        pts = np.asarray(pts, dtype=np.float64)
        return cls.from_xy(pts[:, :, 0], pts[:, :, 1], num_chunks)

    @classmethod
    def from_xy(cls, x: np.ndarray, y: np.ndarray, num_chunks: int = 10) -> Lines:
        """From x and y ``(N, n)``; chunk boxes cover every point (the last runs longer)."""
        x = np.ascontiguousarray(x, dtype=np.float64)
        y = np.ascontiguousarray(y, dtype=np.float64)
        n = x.shape[1]
        num_chunks = max(1, min(num_chunks, n))
        edges = np.linspace(0, n, num_chunks + 1).astype(np.int64)[:-1]
        chunks = []
        for reduce in (np.minimum, np.maximum):
            chunks.append(
                np.stack(
                    [reduce.reduceat(x, edges, axis=1), reduce.reduceat(y, edges, axis=1)], -1
                )
                if len(x)
                else np.zeros((0, num_chunks, 2))
            )
        lo = np.stack([x.min(axis=1, initial=np.inf), y.min(axis=1, initial=np.inf)], axis=1)
        hi = np.stack([x.max(axis=1, initial=-np.inf), y.max(axis=1, initial=-np.inf)], axis=1)
        return cls(x, y, lo, hi, chunks[0], chunks[1])

    def __len__(self) -> int:
        return len(self.x)

    def points(self, idx: np.ndarray) -> np.ndarray:
        """``(k, n, 2)`` points of the lines ``idx``."""
        return np.stack([self.x[idx], self.y[idx]], axis=-1)


def box_distance(
    a_lo: np.ndarray, a_hi: np.ndarray, b_lo: np.ndarray, b_hi: np.ndarray
) -> np.ndarray:
    """Distance between axis-aligned boxes (0 when they overlap), broadcast over leading axes.

    Corners ``(..., 2)``; x and y are taken apart (a sum over a last axis of 2 is slow).
    """
    gx = _gap(a_lo[..., 0], a_hi[..., 0], b_lo[..., 0], b_hi[..., 0])
    gy = _gap(a_lo[..., 1], a_hi[..., 1], b_lo[..., 1], b_hi[..., 1])
    return np.sqrt(gx * gx + gy * gy)


def _gap(a_lo: np.ndarray, a_hi: np.ndarray, b_lo: np.ndarray, b_hi: np.ndarray) -> np.ndarray:
    """Gap between intervals ``[a_lo, a_hi]`` and ``[b_lo, b_hi]`` (0 when they overlap)."""
    return np.maximum(a_lo - b_hi, 0.0) + np.maximum(b_lo - a_hi, 0.0)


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
    pred: Lines, gt: Lines, pred_idx: np.ndarray, gt_idx: np.ndarray, max_dist: float
) -> np.ndarray:
    """Mask ``(num_pairs,)`` of the pairs whose Chamfer distance may be ``<= max_dist``.

    Three exact lower bounds, each on the pairs the previous one kept: the gap between the
    lines' bounding boxes (every point distance is at least that); the mean gap between each
    line's chunk boxes and the other line's box; the Chamfer distance of the chunk boxes
    (each point is at least as far from the other line as its chunk's box is from the
    nearest chunk box of the other line). No pair with a distance ``<= max_dist`` is dropped.
    """
    keep = box_distance(pred.lo[pred_idx], pred.hi[pred_idx], gt.lo[gt_idx], gt.hi[gt_idx])
    keep = keep <= max_dist + _SLACK
    wp = _chunk_weights(pred.x.shape[1], pred.chunk_lo.shape[1])
    wg = _chunk_weights(gt.x.shape[1], gt.chunk_lo.shape[1])
    sel = np.flatnonzero(keep)
    for s in range(0, len(sel), 8192):  # blocks keep the temporaries small
        block = sel[s : s + 8192]
        pi, gi = pred_idx[block], gt_idx[block]
        ab = box_distance(pred.chunk_lo[pi], pred.chunk_hi[pi], gt.lo[gi, None], gt.hi[gi, None])
        ba = box_distance(gt.chunk_lo[gi], gt.chunk_hi[gi], pred.lo[pi, None], pred.hi[pi, None])
        keep[block] = (ab @ wp + ba @ wg) / 2 <= max_dist + _SLACK
    sel = np.flatnonzero(keep)
    for s in range(0, len(sel), 2048):
        block = sel[s : s + 2048]
        pi, gi = pred_idx[block], gt_idx[block]
        d = box_distance(  # (b, C_pred, C_gt)
            pred.chunk_lo[pi][:, :, None],
            pred.chunk_hi[pi][:, :, None],
            gt.chunk_lo[gi][:, None],
            gt.chunk_hi[gi][:, None],
        )
        lower = (d.min(axis=2) @ wp + d.min(axis=1) @ wg) / 2
        keep[block] = lower <= max_dist + _SLACK
    return keep


def _chunk_weights(n: int, num_chunks: int) -> np.ndarray:
    edges = np.linspace(0, n, num_chunks + 1).astype(np.int64)
    edges[-1] = n
    return np.diff(edges) / n


def chamfer_pairs(
    pred: Lines, gt: Lines, pred_idx: np.ndarray, gt_idx: np.ndarray, block: int = 16
) -> np.ndarray:
    """Exact Chamfer distance ``(num_pairs,)`` of the pairs ``(pred_idx[k], gt_idx[k])``.

    Equal bit for bit to the reference's ``cdist``-based value (the square root is taken of
    the minima, which is exact because it is monotonic and correctly rounded).
    """
    out = np.empty(len(pred_idx))
    for s in range(0, len(pred_idx), block):
        pi, gi = pred_idx[s : s + block], gt_idx[s : s + block]
        dx = pred.x[pi][:, :, None] - gt.x[gi][:, None, :]  # (b, n, m)
        dy = pred.y[pi][:, :, None] - gt.y[gi][:, None, :]
        dx *= dx
        dy *= dy
        dx += dy
        ab = np.sqrt(dx.min(axis=2)).mean(axis=1)
        ba = np.sqrt(dx.min(axis=1)).mean(axis=1)
        out[s : s + block] = (ba + ab) / 2
    return out


def chamfer_pairs_f32(
    pred: Lines, gt: Lines, pred_idx: np.ndarray, gt_idx: np.ndarray, block: int = 32
) -> tuple[np.ndarray, np.ndarray]:
    """Chamfer distances computed in float32 (about twice as fast), with an error bound.

    Coordinates are taken relative to the GT's first point before the cast. Returns
    ``(dist, bound)``, each ``(num_pairs,)``: ``|dist - exact| <= bound``, where the bound
    (``1e-6 * (M + 1)`` for coordinates of magnitude up to ``M`` after centring) is a few
    times the worst case of float32 rounding in the differences, squares, square roots and
    minima (about ``3.5e-7 * M + 4e-7 * dist``).
    """
    dist = np.empty(len(pred_idx))
    bound = np.empty(len(pred_idx))
    for s in range(0, len(pred_idx), block):
        pi, gi = pred_idx[s : s + block], gt_idx[s : s + block]
        ox, oy = gt.x[gi, :1], gt.y[gi, :1]  # (b, 1) origin per pair
        px = (pred.x[pi] - ox).astype(np.float32)
        py = (pred.y[pi] - oy).astype(np.float32)
        gx = (gt.x[gi] - ox).astype(np.float32)
        gy = (gt.y[gi] - oy).astype(np.float32)
        dx = px[:, :, None] - gx[:, None, :]  # (b, n, m) float32
        dy = py[:, :, None] - gy[:, None, :]
        dx *= dx
        dy *= dy
        dx += dy
        ab = np.sqrt(dx.min(axis=2)).mean(axis=1, dtype=np.float64)
        ba = np.sqrt(dx.min(axis=1)).mean(axis=1, dtype=np.float64)
        dist[s : s + block] = (ba + ab) / 2
        mag = np.maximum(np.abs(px).max(axis=1), np.abs(py).max(axis=1))
        mag = np.maximum(mag, np.maximum(np.abs(gx).max(axis=1), np.abs(gy).max(axis=1)))
        bound[s : s + block] = 1e-6 * (mag.astype(np.float64) + 1.0)
    return dist, bound


def decisive_chamfer(
    pred: Lines,
    gt: Lines,
    pred_idx: np.ndarray,
    gt_idx: np.ndarray,
    thresholds: tuple[float, ...],
) -> np.ndarray:
    """Chamfer distances that decide every comparison exactly as the exact values would.

    The float32 estimate is kept where it is farther than its error bound from every
    threshold and from the nearest competing pair of the same prediction; those pairs are
    recomputed exactly (``chamfer_pairs``). So every ``dist <= threshold`` test and every
    nearest-GT choice (ties included) comes out as with exact distances; the values kept
    from the estimate are within ``1e-6 * (M + 1)`` metres of the exact ones.
    """
    dist, bound = chamfer_pairs_f32(pred, gt, pred_idx, gt_idx)
    unsure = np.zeros(len(dist), dtype=bool)
    for thr in thresholds:
        unsure |= np.abs(dist - thr) <= bound
    if len(dist) > 1:
        # Pairs of one prediction whose distances may be within the bounds of each other.
        order = np.lexsort((dist, pred_idx))
        d, b, p = dist[order], bound[order], pred_idx[order]
        close = (p[1:] == p[:-1]) & (d[1:] - d[:-1] <= b[1:] + b[:-1])
        unsure[order[1:][close]] = True
        unsure[order[:-1][close]] = True
    redo = np.flatnonzero(unsure)
    if len(redo):
        dist[redo] = chamfer_pairs(pred, gt, pred_idx[redo], gt_idx[redo])
    return dist


def buffers_intersect(
    pred: Lines,
    gt: Lines,
    pred_idx: np.ndarray,
    gt_idx: np.ndarray,
    width: float = BUFFER_WIDTH,
) -> np.ndarray:
    """The reference's buffer test for pairs: ``(num_pairs,)`` bool.

    True when the flat-capped, mitre-joined buffers of half-width ``width`` of the two lines
    intersect (shapely/GEOS, as the reference). A fast sufficient test settles most pairs:
    an interior point of the prediction (inside its own buffer) whose nearest GT point is an
    interior GT point closer than ``width`` (less a margin for GEOS's simplification) lies
    inside the GT's buffer too: the nearest point of the GT's polyline to it is then not an
    end point, so it lies in a segment's rectangle or a join's wedge. The remaining pairs
    are buffered with shapely.
    """
    result = np.zeros(len(pred_idx), dtype=bool)
    if len(pred_idx) == 0:
        return result
    fast = np.zeros(len(pred_idx), dtype=bool)
    for s in range(0, len(pred_idx), 2048):  # blocks keep the temporaries small
        fast[s : s + 2048] = _probes_inside(
            pred, gt, pred_idx[s : s + 2048], gt_idx[s : s + 2048], width
        )
    # Degenerate (near zero-length) lines have odd or empty buffers: leave them to shapely.
    fast &= (pred.extent[pred_idx] > _MIN_FAST_LENGTH) & (gt.extent[gt_idx] > _MIN_FAST_LENGTH)
    result[fast] = True
    slow = np.flatnonzero(~fast)
    if len(slow):
        result[slow] = shapely_buffers_intersect(
            pred.points(pred_idx[slow]), gt.points(gt_idx[slow]), width
        )
    return result


def _probes_inside(
    pred: Lines, gt: Lines, pred_idx: np.ndarray, gt_idx: np.ndarray, width: float
) -> np.ndarray:
    """``(k,)`` whether a probe point of the prediction is surely inside the GT's buffer.

    The probes are the points at a quarter, half and three quarters of the prediction; one
    is surely inside when its nearest GT point is an interior one closer than ``width``
    (less the margin).
    """
    n_pred, n_gt = pred.x.shape[1], gt.x.shape[1]
    probes = np.array([n_pred // 4, n_pred // 2, (3 * n_pred) // 4])
    px = pred.x[pred_idx[:, None], probes][:, :, None]  # (k, 3, 1)
    py = pred.y[pred_idx[:, None], probes][:, :, None]
    d2 = (px - gt.x[gt_idx][:, None, :]) ** 2 + (py - gt.y[gt_idx][:, None, :]) ** 2  # (k, 3, m)
    nearest = d2.argmin(axis=2)
    near_d = np.sqrt(np.take_along_axis(d2, nearest[..., None], axis=2)[..., 0])
    interior = (nearest > 0) & (nearest < n_gt - 1)
    return np.any(interior & (near_d < width - _BUFFER_MARGIN), axis=1)


def shapely_buffers_intersect(
    a: np.ndarray, b: np.ndarray, width: float = BUFFER_WIDTH
) -> np.ndarray:
    """Pairwise buffer test with shapely 2: lines ``a (k, n, 2)`` and ``b (k, m, 2)``."""
    buf_a = shapely.buffer(shapely.linestrings(a), width, cap_style="flat", join_style="mitre")
    buf_b = shapely.buffer(shapely.linestrings(b), width, cap_style="flat", join_style="mitre")
    return np.asarray(shapely.intersects(buf_a, buf_b), dtype=bool)
