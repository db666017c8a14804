"""Element ids for the node's output maps: ``maptr_ros.tracking`` fed with the ego pose from TF.

For each camera set's ``OutputMap`` (points in the output frame at the set's stamp),
``MapTracking`` looks up ``T_tracking_from_output`` (``tracking_frame <- output frame``, ``odom``
by default) at that stamp, so that the tracker compares the elements in a fixed frame, and
returns the map the tracker publishes (``published_map``: the elements with their ids,
smoothed, less tentative ones, plus held tracks). Without that transform the tracker runs
without ego-motion compensation: said once, counted (``tracking_no_tf``) and shown in the
status until TF has it again. With a ``LocalMapParams`` it also keeps the local map
(``maptr_ros.local_map``, ``local_map_msg``: in the tracking frame; not advanced by a set
without its pose). Free of rclpy: the lookup is the node's TF listener, or a
``TransformBuffer`` fed from a bag (``maptr-bag offline``), so both give the same ids.
"""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import replace
from itertools import pairwise
from typing import Any

import numpy as np

from maptr_ros.local_map import LocalMap, LocalMapParams
from maptr_ros.ros.extrinsics import Reporter, no_report
from maptr_ros.ros.messages import OutputMap
from maptr_ros.ros.node_params import NodeParameterError
from maptr_ros.ros.stamped_tf import TF_TIMEOUT_S
from maptr_ros.ros.tf_buffer import TransformError
from maptr_ros.tracking import ElementTracker, TrackedSet, TrackerParams

#: The default fixed frame of the tracks (REP-105: continuous, no jumps).
TRACKING_FRAME = "odom"


def tracking_from_params(
    param: Callable[[str], Any],
    lookup: Any,
    report: Reporter = no_report,
    T_out_from_bev: np.ndarray | None = None,
) -> MapTracking | None:
    """The node's ``MapTracking`` from its parameters (``param(name)``: ``tracking*``,
    ``local_map*``, ``tf_timeout``); None with ``tracking`` false.

    Raises:
        NodeParameterError: rules that contradict each other (``tracking_hold_misses`` not
            below ``tracking_death_misses``), or ``local_map`` without ``tracking``.
    """
    if not param("tracking"):
        if param("local_map"):
            raise NodeParameterError("parameter local_map needs tracking (ids) to be true")
        return None
    try:
        params = TrackerParams(
            max_chamfer_m=param("tracking_max_chamfer"),
            birth_hits=param("tracking_birth_hits"),
            death_misses=param("tracking_death_misses"),
            smoothing=param("tracking_smoothing"),
            hold_misses=param("tracking_hold_misses"),
            publish_tentative=param("tracking_publish_tentative"),
        )
    except ValueError as exc:
        raise NodeParameterError(f"tracking parameters: {exc}") from None
    local_map = None
    if param("local_map"):
        local_map = LocalMapParams(param("local_map_radius"), param("local_map_max_elements"))
    return MapTracking(
        lookup, param("tracking_frame"), params, report, param("tf_timeout"), local_map,
        T_out_from_bev,
    )  # fmt: skip


class MapTracking:
    """Gives the elements of successive output maps their track ids.

    Args:
        lookup: a TF lookup (``lookup(target, source, stamp_ns, timeout_s) -> Transform``).
        tracking_frame: the fixed frame the tracks live in.
        params: the tracker's rules.
        report: told once when the ego pose is missing (kind ``tracking_no_tf``) and when it
            is found (``tracking_from_tf``).
        wait_s: how long to wait for a pose at a stamp newer than TF has yet.
        local_map: the local map's bounds; None: no local map.
        T_out_from_bev: ``(4, 4)`` the network's BEV frame in the output frame (which
            points the window covers, for the local map).
    """

    def __init__(
        self,
        lookup: Any,
        tracking_frame: str = TRACKING_FRAME,
        params: TrackerParams | None = None,
        report: Reporter = no_report,
        wait_s: float = TF_TIMEOUT_S,
        local_map: LocalMapParams | None = None,
        T_out_from_bev: np.ndarray | None = None,
    ) -> None:
        self.lookup = lookup
        self.tracking_frame = tracking_frame
        self.tracker = ElementTracker(params or TrackerParams())
        self.local_map = None
        if local_map is not None:
            T = np.eye(4) if T_out_from_bev is None else T_out_from_bev
            self.local_map = LocalMap(local_map, T)
        self._local_stamp_ns: int | None = None
        self.wait_s = wait_s
        self._report = report
        self._lock = threading.Lock()
        self._counts: Counter[str] = Counter()
        self._status = "no camera set yet"

    def track(self, out: OutputMap) -> OutputMap:
        """What the tracker publishes for ``out`` (``published_map``), ids included."""
        T_track_from_out = self._pose(out)
        starts = out.starts.tolist()
        pts_out = [out.pts_out[a:b] for a, b in pairwise(starts)]
        result = self.tracker.update(
            out.class_ids, pts_out, out.closed, T_track_from_out, out.scores
        )
        with self._lock:
            self._counts["tracking_ids_issued"] += result.born
            self._counts["tracking_tracks_ended"] += result.died
            if self.local_map is not None and T_track_from_out is not None:
                self.local_map.update(self.tracker, T_track_from_out)
                self._local_stamp_ns = out.stamp_ns
        return published_map(out, result)

    def reset(self) -> None:
        """Forget the tracks and the local map (ids still count on: none is given twice)."""
        with self._lock:
            self.tracker.reset()
            if self.local_map is not None:
                self.local_map.reset()
            self._local_stamp_ns = None

    def local_map_output(self, like: OutputMap) -> OutputMap | None:
        """The local map as an ``OutputMap`` in the tracking frame at the stamp of the last
        set that advanced it (``like``'s model and cameras); None without a local map or
        before a set with its pose."""
        with self._lock:
            if self.local_map is None or self._local_stamp_ns is None:
                return None
            entries = self.local_map.elements()
            stamp_ns = self._local_stamp_ns
        lengths = [len(e.pts_track) for e in entries]
        pts = [_xyz(e.pts_track) for e in entries]
        return replace(
            like,
            stamp_ns=stamp_ns,
            frame_id=self.tracking_frame,
            class_ids=np.array([e.class_id for e in entries], dtype=np.int64),
            scores=np.array([e.score for e in entries], dtype=np.float32),
            closed=np.array([e.closed for e in entries], dtype=bool),
            pts_out=np.concatenate(pts) if pts else np.zeros((0, 3)),
            starts=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
            ids=np.array([e.id for e in entries], dtype=np.uint32),
        )

    def _pose(self, out: OutputMap) -> np.ndarray | None:
        """``(4, 4)`` ``T_tracking_from_output`` at the map's stamp, or None (said, counted)."""
        try:
            pose = self.lookup.lookup(self.tracking_frame, out.frame_id, out.stamp_ns, self.wait_s)
        except TransformError as exc:
            with self._lock:
                self._counts["tracking_no_tf"] += 1
            self._set_status(
                "no ego-motion compensation (no TF)",
                "tracking_no_tf",
                f"element tracking without ego-motion compensation: no {self.tracking_frame} "
                f"-> {out.frame_id} in TF ({exc}). Ids hold while the vehicle is slow; publish "
                f"{self.tracking_frame} -> {out.frame_id} on /tf (or set tracking_frame)",
            )
            return None
        self._set_status(
            f"tf {self.tracking_frame} -> {out.frame_id}",
            "tracking_from_tf",
            f"element tracking in {self.tracking_frame} (ego motion from TF)",
        )
        return pose.matrix

    def counters(self) -> dict[str, int]:
        """``tracking_no_tf``: sets tracked without ego-motion compensation;
        ``tracking_ids_issued``, ``tracking_tracks_ended``; ``tracking_tracks``: alive now
        (with an id); with a local map ``local_map_elements``."""
        with self._lock:
            values = {
                k: self._counts[k]
                for k in ("tracking_no_tf", "tracking_ids_issued", "tracking_tracks_ended")
            }
            values["tracking_tracks"] = sum(1 for t in self.tracker.tracks if t.id)
            if self.local_map is not None:
                values["local_map_elements"] = len(self.local_map.entries)
        return values

    def status(self) -> str:
        """Where the last set's ego motion came from."""
        with self._lock:
            return self._status

    def _set_status(self, status: str, kind: str, message: str) -> None:
        with self._lock:
            if status == self._status:
                return
            self._status = status
        self._report(kind, message)


def published_map(out: OutputMap, result: TrackedSet) -> OutputMap:
    """``out`` as the tracker publishes it: its elements that ``result`` keeps, with their
    ids and (smoothed) points, and the held tracks, in descending score order."""
    n = len(out.class_ids)
    keep = np.ones(n, bool) if result.keep is None else result.keep
    held = result.held
    class_ids = np.concatenate([out.class_ids[keep], [t.class_id for t in held]])
    scores = np.concatenate([out.scores[keep], [t.score for t in held]]).astype(np.float32)
    closed = np.concatenate([out.closed[keep], [t.closed for t in held]]).astype(bool)
    ids = np.concatenate([result.ids[keep], [t.id for t in held]]).astype(np.uint32)
    pts = [_xyz(p) for p, k in zip(result.pts_ego, keep.tolist(), strict=True) if k]
    pts += [_xyz(p) for p in result.held_pts_ego]
    order = np.argsort(-scores, kind="stable")
    pts = [pts[i] for i in order.tolist()]
    lengths = [len(p) for p in pts]
    return replace(
        out,
        class_ids=class_ids[order].astype(np.int64),
        scores=scores[order],
        closed=closed[order],
        pts_out=np.concatenate(pts) if pts else np.zeros((0, 3)),
        starts=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        ids=ids[order],
    )


def _xyz(pts: np.ndarray) -> np.ndarray:
    """``(K, 3)`` points (z = 0 added to ``(K, 2)``)."""
    if pts.shape[1] == 3:
        return pts
    return np.concatenate([pts, np.zeros((len(pts), 1))], axis=1)
