"""Element ids across frames: a tracker of map elements, free of ROS (numpy and scipy only).

Each camera set's elements are matched to the tracks of the sets before them, so that one
physical element keeps one id (``MapElement.id``, the message's ``id``). The tracks live in a
fixed *tracking frame* (``odom`` in the node): a set's points, in the ego frame at its stamp,
are moved there by ``T_track_from_ego`` (TF between the two stamps, in effect), so the
vehicle's own motion does not look like the elements moving. Without that transform the
ego frame stands in for the tracking frame (no ego-motion compensation).

Per set and per class (classes never mix), one assignment (Hungarian,
``scipy.optimize.linear_sum_assignment``) on the Chamfer distance between each element and
each track, gated by ``max_chamfer_m``. The rules (``TrackerParams``):

* birth: an unmatched element starts a *tentative* track; a track gets its id once it has
  been matched in ``birth_hits`` successive sets (1: at once). Elements of tentative tracks
  carry id 0; a tentative track missed once is dropped.
* death: a track with an id that goes ``death_misses`` successive sets without a match is
  dropped; its id is never given again (ids count up from 1).
* smoothing (optional): a matched track's geometry is ``smoothing * track + (1 - smoothing)
  * element`` (point to point, after aligning the order of the track's points to the
  element's); with ``smoothing = 0`` every set's own geometry is kept (and published).
* what a set publishes (``TrackedSet.published``): its elements, less those of tentative
  tracks unless ``publish_tentative``, plus the tracks with an id missed in this set for at
  most ``hold_misses`` sets in a row, at their last geometry (seen from this set's ego pose):
  a detection the network drops for a set or two does not blink out of the map.

The node (``maptr_ros.ros.element_tracking``) and ``maptr-bag offline`` run this same class,
so online and offline ids are the same.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from maptr_ros.frames import invert_transform

#: Cost given to pairs beyond the gate: never chosen over a pair within it.
_GATED = 1e6


@dataclass(frozen=True)
class TrackerParams:
    """The tracker's rules (node parameters ``tracking_*``).

    Attributes:
        max_chamfer_m: the largest Chamfer distance (metres, in the tracking frame) at which
            an element continues a track.
        birth_hits: successive matched sets before a track gets its id (1: the first).
        death_misses: successive sets without a match after which a track is dropped.
        smoothing: weight in [0, 1) of a track's previous geometry in its new one.
        hold_misses: sets in a row a missed track with an id is still published (< death).
        publish_tentative: whether elements of tentative tracks (id 0) are published.
    """

    max_chamfer_m: float = 1.5
    birth_hits: int = 1
    death_misses: int = 3
    smoothing: float = 0.0
    hold_misses: int = 0
    publish_tentative: bool = True

    def __post_init__(self) -> None:
        if not self.max_chamfer_m > 0:
            raise ValueError(f"max_chamfer_m must be > 0, got {self.max_chamfer_m}")
        if self.birth_hits < 1 or self.death_misses < 1:
            msg = f"birth_hits and death_misses must be >= 1, got {self.birth_hits}, "
            raise ValueError(msg + f"{self.death_misses}")
        if not 0.0 <= self.smoothing < 1.0:
            raise ValueError(f"smoothing must be in [0, 1), got {self.smoothing}")
        if not 0 <= self.hold_misses < self.death_misses:
            msg = f"hold_misses must be in [0, death_misses), got {self.hold_misses}"
            raise ValueError(msg)


def rules_from_text(rules: Sequence[str], base: TrackerParams | None = None) -> TrackerParams:
    """``base`` (default: the defaults) with rules given as ``NAME=VALUE`` texts, names as
    the node's ``tracking_<NAME>`` parameters (``max_chamfer``, ``birth_hits``,
    ``death_misses``, ``hold_misses``, ``smoothing``, ``publish_tentative``).

    Raises:
        ValueError: an unknown name, a value of the wrong type, or rules out of range.
    """
    fields = {"max_chamfer": "max_chamfer_m", "birth_hits": "birth_hits",
              "death_misses": "death_misses", "hold_misses": "hold_misses",
              "smoothing": "smoothing", "publish_tentative": "publish_tentative"}  # fmt: skip
    values = dict(vars(base or TrackerParams()))
    for rule in rules:
        name, _, text = rule.partition("=")
        if name.strip() not in fields or not text.strip():
            msg = f"tracking rule {rule!r}: expected NAME=VALUE, NAME one of {', '.join(fields)}"
            raise ValueError(msg)
        key = fields[name.strip()]
        kind = type(values[key])
        text = text.strip().lower()
        try:
            if kind is bool:
                if text not in ("true", "false"):
                    raise ValueError(text)
                values[key] = text == "true"
            else:
                values[key] = kind(text)
        except ValueError:
            raise ValueError(f"tracking rule {rule!r}: not a {kind.__name__}") from None
    return TrackerParams(**values)


@dataclass
class Track:
    """One followed element.

    Attributes:
        class_id: its class (a ``maptr_ros.classes.MapClass`` value).
        closed: whether its last element was a ring.
        pts_track: ``(K, D)`` its geometry, metres in the tracking frame.
        id: its id, 0 while tentative.
        hits: successive sets it was matched in (counting the one that started it).
        misses: successive sets it went unmatched in.
        score: its last element's score.
    """

    class_id: int
    closed: bool
    pts_track: np.ndarray
    id: int = 0
    hits: int = 1
    misses: int = 0
    score: float = 1.0


@dataclass(frozen=True)
class TrackedSet:
    """What ``ElementTracker.update`` gives for one set, in the order of its elements.

    Attributes:
        ids: ``(N,)`` uint32 element ids (0: a tentative track's element).
        pts_ego: ``N`` arrays ``(K_i, D)``, metres in the ego frame: the elements' geometry,
            smoothed where ``smoothing > 0`` (else the input arrays themselves).
        matched: elements that continued a track.
        born: ids given in this set.
        died: tracks with an id dropped in this set.
        keep: ``(N,)`` bool, the elements to publish (all but tentative ones' without
            ``publish_tentative``); None: all.
        held: tracks with an id missed in this set and still published (``hold_misses``).
        held_pts_ego: their geometry ``(K, D)``, metres in this set's ego frame.
    """

    ids: np.ndarray
    pts_ego: list[np.ndarray]
    matched: int = 0
    born: int = 0
    died: int = 0
    keep: np.ndarray | None = None
    held: list[Track] = field(default_factory=list)
    held_pts_ego: list[np.ndarray] = field(default_factory=list)


@dataclass
class ElementTracker:
    """Gives map elements ids that persist across camera sets (see the module docstring)."""

    params: TrackerParams = field(default_factory=TrackerParams)
    tracks: list[Track] = field(default_factory=list)
    next_id: int = 1
    _T_track_from_ego: np.ndarray = field(default_factory=lambda: np.eye(4))

    def reset(self) -> None:
        """Forget every track (ids still count on: none is given twice)."""
        self.tracks = []
        self._T_track_from_ego = np.eye(4)

    def update(
        self,
        class_ids: Sequence[int] | np.ndarray,
        pts_ego: Sequence[np.ndarray],
        closed: Sequence[bool] | np.ndarray | None = None,
        T_track_from_ego: np.ndarray | None = None,
        scores: Sequence[float] | np.ndarray | None = None,
    ) -> TrackedSet:
        """Match one set's elements to the tracks and advance them.

        Args:
            class_ids: ``(N,)`` the elements' classes.
            pts_ego: ``N`` arrays ``(K_i, D)``, D = 2 or 3: their points, metres in the ego
                frame of the set (rings without their repeated last vertex or with it).
            closed: ``(N,)`` which are rings (default: none).
            T_track_from_ego: ``(4, 4)`` the ego frame at the set's stamp in the tracking
                frame; None: unknown, the last one is kept (no ego-motion compensation).
            scores: ``(N,)`` their scores (default 1), kept with the tracks for held ones.
        """
        n = len(pts_ego)
        class_ids = np.asarray(class_ids, dtype=np.int64).reshape(n)
        closed = np.zeros(n, bool) if closed is None else np.asarray(closed, bool).reshape(n)
        scores = np.ones(n) if scores is None else np.asarray(scores, np.float64).reshape(n)
        if T_track_from_ego is not None:
            self._T_track_from_ego = np.asarray(T_track_from_ego, dtype=np.float64)
        T = self._T_track_from_ego
        pts_track = [_transform(T, np.asarray(p, dtype=np.float64)) for p in pts_ego]

        track_of = self._assign(class_ids, pts_track)
        ids = np.zeros(n, dtype=np.uint32)
        out_pts = list(pts_ego)
        matched_tracks = set(track_of[track_of >= 0].tolist())
        born = 0
        T_ego_from_track = invert_transform(T)  # rigid: no LAPACK call
        for j in range(n):
            if track_of[j] < 0:
                continue
            track = self.tracks[track_of[j]]
            track.hits += 1
            track.misses = 0
            track.closed = bool(closed[j])
            track.score = float(scores[j])
            track.pts_track = self._blend(track.pts_track, pts_track[j], track.closed)
            if self.params.smoothing > 0:
                out_pts[j] = _transform(T_ego_from_track, track.pts_track)
            born += self._confirm(track)
            ids[j] = track.id

        kept: list[Track] = []
        held: list[Track] = []
        died = 0
        for i, track in enumerate(self.tracks):
            if i not in matched_tracks:
                track.misses += 1
                if track.id == 0 or track.misses >= self.params.death_misses:
                    died += track.id != 0
                    continue
                if track.misses <= self.params.hold_misses:
                    held.append(track)
            kept.append(track)
        for j in np.flatnonzero(track_of < 0).tolist():
            track = Track(int(class_ids[j]), bool(closed[j]), pts_track[j])
            track.score = float(scores[j])
            born += self._confirm(track)
            ids[j] = track.id
            kept.append(track)
        self.tracks = kept
        keep = None if self.params.publish_tentative else ids != 0
        held_pts = [_transform(T_ego_from_track, t.pts_track) for t in held]
        matched = int((track_of >= 0).sum())
        return TrackedSet(ids, out_pts, matched, born, died, keep, held, held_pts)

    def _assign(self, class_ids: np.ndarray, pts_track: list[np.ndarray]) -> np.ndarray:
        """``(N,)`` each element's track (index into ``self.tracks``; -1: none), one
        assignment per class on the gated Chamfer distance (one cost matrix for all)."""
        track_of = np.full(len(pts_track), -1, dtype=np.int64)
        if not self.tracks or not pts_track:
            return track_of
        track_classes = np.array([t.class_id for t in self.tracks], dtype=np.int64)
        cost = gated_chamfer_matrix(
            [t.pts_track for t in self.tracks],
            pts_track,
            self.params.max_chamfer_m,
            (track_classes, class_ids),
        )
        for class_id in np.unique(class_ids).tolist():
            elements = np.flatnonzero(class_ids == class_id)
            candidates = np.flatnonzero(track_classes == class_id)
            if not len(candidates):
                continue
            sub = cost[np.ix_(candidates, elements)]
            rows, cols = linear_sum_assignment(sub)
            for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
                if sub[r, c] < _GATED:
                    track_of[elements[c]] = candidates[r]
        return track_of

    def _confirm(self, track: Track) -> int:
        """Give ``track`` its id once it has its ``birth_hits``; 1 if it got one now."""
        if track.id or track.hits < self.params.birth_hits:
            return 0
        track.id = self.next_id
        self.next_id = self.next_id % 0xFFFFFFFF + 1  # uint32, never 0
        return 1

    def _blend(self, old: np.ndarray, new: np.ndarray, closed: bool) -> np.ndarray:
        """The track's new geometry: ``new``, or with smoothing the weighted mean of ``new``
        and ``old`` (``old``'s points in ``new``'s order; kept apart if their counts differ)."""
        a = self.params.smoothing
        if a <= 0 or old.shape != new.shape:
            return new
        return a * align_order(old, new, closed) + (1 - a) * new


def chamfer_matrix(a: Sequence[np.ndarray], b: Sequence[np.ndarray]) -> np.ndarray:
    """``(len(a), len(b))`` Chamfer distances (mean of both directions' nearest-point
    distances, halved: the evaluation's) between point sets ``(K, D)``, on x and y."""
    if not len(a) or not len(b):
        return np.zeros((len(a), len(b)))
    A, B = _stack(a), _stack(b)  # (Na, Ka, 2), (Nb, Kb, 2) float32
    na, ka, _ = A.shape
    nb, kb, _ = B.shape
    # Differences per coordinate, in place, float32 (micrometres at 100 m): no BLAS call
    # (whose threads wait for cores on a busy machine) and a third of float64's time.
    dx = np.subtract.outer(A[:, :, 0].ravel(), B[:, :, 0].ravel())
    dy = np.subtract.outer(A[:, :, 1].ravel(), B[:, :, 1].ravel())
    np.multiply(dx, dx, out=dx)
    np.multiply(dy, dy, out=dy)
    dx += dy
    d2 = dx.reshape(na, ka, nb, kb)
    a_to_b = np.sqrt(d2.min(axis=3)).mean(axis=1, dtype=np.float64)  # (Na, Nb)
    b_to_a = np.sqrt(d2.min(axis=1)).mean(axis=2, dtype=np.float64)
    return (a_to_b + b_to_a) / 2


def gated_chamfer_matrix(
    a: Sequence[np.ndarray],
    b: Sequence[np.ndarray],
    gate_m: float,
    classes: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """``chamfer_matrix(a, b)`` where it is at most ``gate_m``, a large cost elsewhere
    (and, given ``classes`` ``((len(a),), (len(b),))``, between sets of another class).

    Only the pairs whose bounding boxes lie within ``gate_m`` are computed: the Chamfer
    distance is at least the distance between the boxes (every point is at least that far
    from every point of the other set).
    """
    cost = np.full((len(a), len(b)), _GATED)
    if not len(a) or not len(b):
        return cost
    A, B = _stack(a), _stack(b)  # (Na, Ka, 2), (Nb, Kb, 2) float32
    lo_a, hi_a, lo_b, hi_b = A.min(1), A.max(1), B.min(1), B.max(1)
    gap = np.maximum(0.0, np.maximum(lo_a[:, None] - hi_b[None], lo_b[None] - hi_a[:, None]))
    near = (gap * gap).sum(-1) <= gate_m * gate_m
    if classes is not None:
        near &= classes[0][:, None] == classes[1][None, :]
    rows, cols = np.nonzero(near)
    if len(rows):
        # per coordinate, in place: a third of an einsum over (P, Ka, Kb, 2)'s time
        a, b = A[rows], B[cols]
        d2 = a[:, :, None, 0] - b[:, None, :, 0]  # (P, Ka, Kb)
        dy = a[:, :, None, 1] - b[:, None, :, 1]
        np.multiply(d2, d2, out=d2)
        np.multiply(dy, dy, out=dy)
        d2 += dy
        pair = (np.sqrt(d2.min(2)).mean(1, dtype=np.float64)
                + np.sqrt(d2.min(1)).mean(1, dtype=np.float64)) / 2  # fmt: skip
        cost[rows, cols] = np.where(pair <= gate_m, pair, _GATED)
    return cost


def align_order(pts: np.ndarray, ref: np.ndarray, closed: bool) -> np.ndarray:
    """``pts (K, D)`` reordered to lie point by point nearest ``ref (K, D)``: reversed or
    not for a polyline, also every start point for a ring."""
    k = len(pts)
    both = np.stack([pts, pts[::-1]])  # (2, K, D)
    if closed:  # candidate s of each direction is np.roll(p, s): point i is p[(i - s) % K]
        shift = (np.arange(k)[None, :] - np.arange(k)[:, None]) % k  # (K shifts, K)
        candidates = both[:, shift].reshape(2 * k, k, -1)
    else:
        candidates = both
    errors = ((candidates[:, :, :2] - ref[None, :, :2]) ** 2).sum(axis=(1, 2))
    return candidates[int(np.argmin(errors))]


def _stack(pts: Sequence[np.ndarray]) -> np.ndarray:
    """``(N, K, 2)`` float32 x and y of point sets, the shorter ones padded to the longest by
    repeating their last point (which changes no distance to it, and weighs that point a
    little more in the mean of its own set's distances)."""
    k = max(len(p) for p in pts)
    out = np.empty((len(pts), k, 2), dtype=np.float32)
    for i, p in enumerate(pts):
        n = len(p)
        out[i, :n] = p[:, :2]
        out[i, n:] = p[n - 1, :2]
    return out


def _transform(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``pts (K, D)`` (D = 2: on the ground, z = 0) moved by ``T (4, 4)``."""
    d = pts.shape[1]
    return pts @ T[:d, :d].T + T[:d, 3]
