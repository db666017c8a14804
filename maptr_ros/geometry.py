"""Polyline geometry shared by the data, the losses and the evaluation.

The one place for arc-length resampling and for the permutation groups of
permutation-equivalent modeling (MapTR section 3.1).

Conventions: a polyline is ``(K, 2)`` metres; a *closed* element (polygon ring) is stored
with its first vertex repeated as its last, so a resampled ring of ``n`` points has
``n - 1`` distinct points and ``pts[0] == pts[-1]``.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import Enum

import numpy as np

#: Points per map element in the network (Nv).
NUM_POINTS: int = 20
#: Fill value of padded permutations: far from any normalised point, so it never wins a match.
PERMUTATION_FILL: float = -10000.0


class PermutationGroup(str, Enum):
    """Which equivalent orders a closed element (polygon) is given in training.

    ``FULL`` is the paper's group: every start point in both directions,
    ``2 * (n - 1)`` orders for a ring of ``n`` resampled points. ``V2`` is the reference
    implementation's pattern: one direction only (rings normalised clockwise), every start
    point, ``n - 1`` orders. ``FIXED`` gives every element its stored order only (the
    paper's fixed-order ablation). Open polylines have 2 orders (forward, reversed) except
    under ``FIXED``.
    """

    FULL = "full"
    V2 = "v2"
    FIXED = "fixed"


def polyline_length(pts: np.ndarray) -> float:
    """Total arc length of a polyline ``(K, 2)``."""
    pts = np.asarray(pts, dtype=np.float64)
    if len(pts) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def resample_polyline(pts: np.ndarray, num_points: int = NUM_POINTS) -> np.ndarray:
    """Resample a polyline ``(K, D)`` to ``num_points`` points evenly spaced by arc length.

    The first and last points are kept, so a closed ring (first == last) stays closed.
    Zero-length input (one point, or repeated points) gives ``num_points`` copies of the
    first point.
    """
    pts = np.asarray(pts, dtype=np.float64)
    if pts.ndim != 2 or len(pts) == 0:
        msg = f"expected a polyline of shape (K, D) with K >= 1, got {pts.shape}"
        raise ValueError(msg)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = cum[-1]
    if total <= 0.0:
        return np.repeat(pts[:1], num_points, axis=0)
    targets = np.linspace(0.0, total, num_points)
    return np.stack([np.interp(targets, cum, pts[:, d]) for d in range(pts.shape[1])], axis=1)


def is_closed(pts: np.ndarray, tol: float = 1e-6) -> bool:
    """Whether a polyline ``(K, 2)`` is a closed ring (first vertex equals last, K >= 4)."""
    pts = np.asarray(pts)
    return len(pts) >= 4 and bool(np.all(np.abs(pts[0] - pts[-1]) <= tol))


def signed_area(ring: np.ndarray) -> float:
    """Shoelace area of a ring ``(K, 2)``: positive for counter-clockwise rings."""
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def permutation_group(
    pts: np.ndarray, closed: bool, group: PermutationGroup | str = PermutationGroup.FULL
) -> np.ndarray:
    """All equivalent orders of one resampled element.

    Args:
        pts: ``(n, 2)`` resampled points; for a closed element ``pts[0] == pts[-1]``.
        closed: whether the element is a polygon ring.
        group: which orders to generate (see ``PermutationGroup``).

    Returns:
        ``(P, n, 2)``: the element's orders (the stored order first, except that V2 may
        reverse a ring to make it clockwise). ``P`` is 1 (fixed),
        2 (open polyline), ``n - 1`` (closed, v2) or ``2 * (n - 1)`` (closed, full).
    """
    group = PermutationGroup(group)
    pts = np.asarray(pts, dtype=np.float64)
    if group is PermutationGroup.FIXED:
        return pts[None]
    if not closed:
        return np.stack([pts, pts[::-1]])
    ring = pts[:-1]  # (n - 1, 2) distinct points
    m = len(ring)
    if group is PermutationGroup.V2 and signed_area(ring) > 0:
        ring = ring[::-1]  # the reference normalises rings clockwise
    shifts = (np.arange(m)[:, None] + np.arange(m)[None, :]) % m  # (m, m)
    orders = [ring[shifts]]
    if group is PermutationGroup.FULL:
        orders.append(ring[::-1][shifts])
    rolled = np.concatenate(orders)  # (P, m, 2)
    return np.concatenate([rolled, rolled[:, :1]], axis=1)  # re-close every ring


def max_permutations(num_points: int = NUM_POINTS, group: PermutationGroup | str = "full") -> int:
    """The largest group size for elements of ``num_points`` points (the padding size)."""
    group = PermutationGroup(group)
    if group is PermutationGroup.FIXED:
        return 1
    if group is PermutationGroup.V2:
        return max(2, num_points - 1)
    return 2 * (num_points - 1)


def padded_permutation_group(
    pts: np.ndarray, closed: bool, group: PermutationGroup | str = PermutationGroup.FULL
) -> tuple[np.ndarray, np.ndarray]:
    """``permutation_group`` padded to ``max_permutations``: ``(P_max, n, 2)`` and a mask.

    Padded orders hold ``PERMUTATION_FILL``; the mask ``(P_max,)`` is True for real orders.
    """
    orders = permutation_group(pts, closed, group)
    p_max = max_permutations(len(pts), group)
    out = np.full((p_max, *orders.shape[1:]), PERMUTATION_FILL)
    out[: len(orders)] = orders
    mask = np.zeros(p_max, dtype=bool)
    mask[: len(orders)] = True
    return out, mask


def resample_polylines_batch(polylines: Sequence[np.ndarray], num_points: int) -> np.ndarray:
    """``resample_polyline`` for many polylines at once: ``(N, num_points, 2)``.

    Gives bit-for-bit the values of calling ``resample_polyline`` on each ``(K_i, 2)``
    polyline (the same ``linspace`` targets and ``np.interp`` arithmetic), vectorised over
    the polylines that share a vertex count.
    """
    x, y = resample_polylines_xy(polylines, num_points)
    return np.stack([x, y], axis=-1)


def resample_polylines_xy(
    polylines: Sequence[np.ndarray], num_points: int
) -> tuple[np.ndarray, np.ndarray]:
    """``resample_polylines_batch`` with the coordinates apart: x and y, ``(N, num_points)``."""
    x_out = np.empty((len(polylines), num_points), dtype=np.float64)
    y_out = np.empty((len(polylines), num_points), dtype=np.float64)
    if len(polylines) == 0:
        return x_out, y_out
    counts = np.fromiter(map(len, polylines), dtype=np.int64, count=len(polylines))
    try:
        flat = np.concatenate([np.asarray(p, dtype=np.float64) for p in polylines])
    except ValueError:
        flat = np.zeros((0, 0))
    if flat.ndim != 2 or flat.shape[1] != 2 or np.any(counts < 1):
        for i, p in enumerate(polylines):
            a = np.asarray(p, dtype=np.float64)
            if a.ndim != 2 or a.shape[1] != 2 or len(a) < 1:
                msg = f"polyline {i}: expected shape (K, 2) with K >= 1, got {a.shape}"
                raise ValueError(msg)
    starts = np.cumsum(counts) - counts
    for k in np.unique(counts):
        idx = np.flatnonzero(counts == k)
        for s in range(0, len(idx), 8192):  # row blocks keep the temporaries in cache
            rows = idx[s : s + 8192]
            pts = flat[starts[rows][:, None] + np.arange(k)]  # (B, k, 2)
            x_out[rows], y_out[rows] = _resample_same_count(pts, num_points)
    return x_out, y_out


def _resample_same_count(pts: np.ndarray, num_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Resample ``(B, K, 2)`` polylines of one vertex count K: x and y ``(B, num_points)``."""
    b, k = pts.shape[:2]
    n = num_points
    px = np.ascontiguousarray(pts[:, :, 0])
    py = np.ascontiguousarray(pts[:, :, 1])
    if k == 1:
        return np.repeat(px, n, axis=1), np.repeat(py, n, axis=1)
    dx, dy = np.diff(px, axis=1), np.diff(py, axis=1)
    seg = np.sqrt(dx * dx + dy * dy)  # (B, K - 1), as np.linalg.norm computes it
    cum = np.concatenate([np.zeros((b, 1)), np.cumsum(seg, axis=1)], axis=1)  # (B, K)
    total = cum[:, -1]
    # np.linspace(0, total, n) row by row (its scalar path: i * step, exact end point).
    step = total / max(n - 1, 1)
    targets = np.arange(n, dtype=np.float64)[None, :] * step[:, None]  # (B, n)
    targets[:, -1] = total
    # np.interp takes segment j = the last vertex with cum[j] <= target. Count, for every
    # vertex v, the targets below it (first[v]): guessed from cum / step, then corrected with
    # exact comparisons against the targets themselves.
    with np.errstate(divide="ignore", invalid="ignore"):
        guess = np.ceil(cum / step[:, None])
    first = np.clip(np.nan_to_num(guess, nan=0.0, posinf=n), 0, n).astype(np.int64)  # (B, K)
    first[:, 0] = 0
    t_flat = targets.ravel()
    row_t = (np.arange(b) * n)[:, None]
    for _ in range(n + 1):
        down = (first > 0) & (t_flat[row_t + np.maximum(first - 1, 0)] >= cum)
        up = (first < n) & (t_flat[row_t + np.minimum(first, n - 1)] < cum)
        if not (down.any() or up.any()):
            break
        first += up.astype(np.int64) - down.astype(np.int64)
    # Targets per vertex: first[v + 1] - first[v], the last vertex takes the rest.
    per_vertex = np.diff(np.concatenate([first, np.full((b, 1), n)], axis=1), axis=1)
    seg_flat = np.repeat(np.arange(b * k), per_vertex.ravel())  # (B * n,) flat vertex index
    # np.interp's arithmetic with its per-segment slopes, slope * (x - x0) + y0; a zero slope
    # past the last vertex, where np.interp returns the last y.
    dcum = np.diff(cum, axis=1)
    offset = t_flat - np.take(cum.ravel(), seg_flat)  # (B * n,)
    out = []
    for coord, delta in ((px, dx), (py, dy)):
        with np.errstate(divide="ignore", invalid="ignore"):
            slope = np.concatenate([delta / dcum, np.zeros((b, 1))], axis=1)
        slope[~np.isfinite(slope)] = 0.0  # zero-length segments are never selected
        val = np.take(slope.ravel(), seg_flat) * offset + np.take(coord.ravel(), seg_flat)
        val = val.reshape(b, n)
        zero = total <= 0.0
        if np.any(zero):
            val[zero] = coord[zero, :1]
        out.append(val)
    tiny = (step == 0.0) & ~(total <= 0.0)  # denormal lengths: linspace takes another path
    for i in np.flatnonzero(tiny):
        res = resample_polyline(pts[i], n)
        out[0][i], out[1][i] = res[:, 0], res[:, 1]
    return out[0], out[1]
