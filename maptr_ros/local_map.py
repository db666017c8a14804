"""The local map: tracked elements accumulated in the tracking frame (numpy only, no ROS).

The network sees a 60 x 30 m window; ``LocalMap`` keeps what the element tracker
(``maptr_ros.tracking``) has confirmed and matched in ``min_hits`` sets, in its fixed
tracking frame, after it has left the
window: one entry per track id, with the track's geometry, updated while the track lives
and kept after it ends. An open polyline that the window shows piece by piece grows: the
points of its entry that are behind the window are kept at the end they join, the
window's part is the track's latest geometry. Bounded: entries farther than
``radius_m`` from the vehicle are dropped, and beyond ``max_elements`` the farthest; an
entry of an ended track that a live track of the same class overlaps (within the
tracker's gate) gives way to it, so a track lost and found again is one entry.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from maptr_ros.frames import PC_RANGE
from maptr_ros.geometry import resample_polyline
from maptr_ros.tracking import ElementTracker, chamfer_matrix

#: The most points an entry keeps (a grown polyline is resampled to it).
MAX_POINTS = 100


@dataclass(frozen=True)
class LocalMapParams:
    """The local map's bounds (node parameters ``local_map_*``).

    Attributes:
        radius_m: entries with no point within this distance of the vehicle are dropped.
        max_elements: the most entries kept (the farthest go first).
        min_hits: sets a track must have been matched in before it enters (a detection
            of one set is not mapped).
    """

    radius_m: float = 100.0
    max_elements: int = 500
    min_hits: int = 2

    def __post_init__(self) -> None:
        if not self.radius_m > 0 or self.max_elements < 1 or self.min_hits < 1:
            msg = f"radius_m must be > 0, max_elements and min_hits >= 1, got {self.radius_m}, "
            raise ValueError(msg + f"{self.max_elements}, {self.min_hits}")


@dataclass
class LocalMapEntry:
    """One element of the local map: ``pts_track (K, D)`` metres in the tracking frame."""

    id: int
    class_id: int
    closed: bool
    score: float
    pts_track: np.ndarray
    alive: bool = True


@dataclass
class LocalMap:
    """Accumulates an ``ElementTracker``'s confirmed tracks (see the module docstring).

    ``T_ego_from_bev (4, 4)``: the network's BEV frame in the ego frame the tracker is fed
    in (``T_base_from_bev``), to tell which points the window covers.
    """

    params: LocalMapParams = field(default_factory=LocalMapParams)
    T_ego_from_bev: np.ndarray = field(default_factory=lambda: np.eye(4))
    entries: dict[int, LocalMapEntry] = field(default_factory=dict)

    def update(self, tracker: ElementTracker, T_track_from_ego: np.ndarray) -> None:
        """Take in the tracker's confirmed tracks after a set whose ego pose in the
        tracking frame is ``T_track_from_ego (4, 4)``, then apply the bounds."""
        T_bev_from_track = np.linalg.inv(T_track_from_ego @ self.T_ego_from_bev)
        for entry in self.entries.values():
            entry.alive = False
        for track in tracker.tracks:
            if track.id == 0 or track.hits < self.params.min_hits:
                continue
            entry = self.entries.get(track.id)
            pts = track.pts_track
            if entry is not None and not track.closed and not entry.closed:
                pts = _grown(entry.pts_track, pts, T_bev_from_track)
            self.entries[track.id] = LocalMapEntry(
                track.id, track.class_id, track.closed, track.score, pts
            )
        self._merge_found_again(tracker.params.max_chamfer_m)
        self._bound(T_track_from_ego[:2, 3])

    def elements(self) -> list[LocalMapEntry]:
        """The entries, by id."""
        return [self.entries[i] for i in sorted(self.entries)]

    def reset(self) -> None:
        """Forget every entry."""
        self.entries = {}

    def _merge_found_again(self, gate_m: float) -> None:
        """Drop ended tracks' entries that a live track of the same class overlaps."""
        ended = [e for e in self.entries.values() if not e.alive]
        alive = [e for e in self.entries.values() if e.alive]
        for class_id in {e.class_id for e in ended}:
            old = [e for e in ended if e.class_id == class_id]
            new = [e for e in alive if e.class_id == class_id]
            if not new:
                continue
            cost = chamfer_matrix([e.pts_track for e in old], [e.pts_track for e in new])
            for entry, near in zip(old, (cost <= gate_m).any(axis=1).tolist(), strict=True):
                if near:
                    del self.entries[entry.id]

    def _bound(self, ego_xy: np.ndarray) -> None:
        """Drop entries beyond ``radius_m`` of ``ego_xy (2,)``, then the farthest beyond
        ``max_elements``."""
        distance = {
            i: float(np.linalg.norm(e.pts_track[:, :2] - ego_xy, axis=1).min())
            for i, e in self.entries.items()
        }
        keep = sorted((d, i) for i, d in distance.items() if d <= self.params.radius_m)
        kept = {i for _, i in keep[: self.params.max_elements]}
        self.entries = {i: e for i, e in self.entries.items() if i in kept}


def _grown(old: np.ndarray, new: np.ndarray, T_bev_from_track: np.ndarray) -> np.ndarray:
    """An open polyline's entry ``old (K, D)`` grown by the window's latest piece
    ``new (L, D)`` (tracking frame): ``old``'s points outside the window, at the end of
    ``new`` they are nearest, then ``new``; at most ``MAX_POINTS`` points."""
    d = old.shape[1]
    xy = old[:, :2] @ T_bev_from_track[:2, :2].T + T_bev_from_track[:2, 3]
    x0, y0, _, x1, y1, _ = PC_RANGE
    outside = ~((xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1))
    if not outside.any() or old.shape[1] != new.shape[1]:
        return new
    rest = old[outside]
    to_start = np.linalg.norm(rest[:, :2] - new[0, :2], axis=1)
    to_end = np.linalg.norm(rest[:, :2] - new[-1, :2], axis=1)
    before, after = rest[to_start < to_end], rest[to_start >= to_end]
    # each part in the order that walks towards, or away from, new's end it joins
    if len(before) > 1 and np.linalg.norm(before[0, :2] - new[0, :2]) < np.linalg.norm(
        before[-1, :2] - new[0, :2]
    ):
        before = before[::-1]
    if len(after) > 1 and np.linalg.norm(after[-1, :2] - new[-1, :2]) < np.linalg.norm(
        after[0, :2] - new[-1, :2]
    ):
        after = after[::-1]
    grown = np.concatenate([before, new, after]).reshape(-1, d)
    if len(grown) > MAX_POINTS:
        grown = resample_polyline(grown, MAX_POINTS)
    return grown
