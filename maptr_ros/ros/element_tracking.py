"""Element ids for the node's output maps: ``maptr_ros.tracking`` fed with the ego pose from TF.

For each camera set's ``OutputMap`` (points in the output frame at the set's stamp),
``MapTracking`` looks up ``T_tracking_from_output`` (``tracking_frame <- output frame``, ``odom``
by default) at that stamp, so that the tracker compares the elements in a fixed frame, and
returns the map with the elements' ids (and, with smoothing, their smoothed points). Without
that transform the tracker runs without ego-motion compensation: said once, counted
(``tracking_no_tf``) and shown in the status until TF has it again. Free of rclpy: the
lookup is the node's TF listener, or a ``TransformBuffer`` fed from a bag
(``maptr-bag offline``), so both give the same ids.
"""

from __future__ import annotations

import threading
from collections import Counter
from itertools import pairwise
from typing import Any

import numpy as np

from maptr_ros.ros.extrinsics import Reporter, no_report
from maptr_ros.ros.messages import OutputMap
from maptr_ros.ros.tf_buffer import TransformError
from maptr_ros.tracking import ElementTracker, TrackerParams

#: The default fixed frame of the tracks (REP-105: continuous, no jumps).
TRACKING_FRAME = "odom"
#: How long a set waits for an ego pose at its stamp that has not arrived yet, seconds.
POSE_WAIT_S = 0.1


class MapTracking:
    """Gives the elements of successive output maps their track ids.

    Args:
        lookup: a TF lookup (``lookup(target, source, stamp_ns, timeout_s) -> Transform``).
        tracking_frame: the fixed frame the tracks live in.
        params: the tracker's rules.
        report: told once when the ego pose is missing (kind ``tracking_no_tf``) and when it
            is found (``tracking_from_tf``).
        wait_s: how long to wait for a pose at a stamp newer than TF has yet.
    """

    def __init__(
        self,
        lookup: Any,
        tracking_frame: str = TRACKING_FRAME,
        params: TrackerParams | None = None,
        report: Reporter = no_report,
        wait_s: float = POSE_WAIT_S,
    ) -> None:
        self.lookup = lookup
        self.tracking_frame = tracking_frame
        self.tracker = ElementTracker(params or TrackerParams())
        self.wait_s = wait_s
        self._report = report
        self._lock = threading.Lock()
        self._counts: Counter[str] = Counter()
        self._status = "no camera set yet"

    def track(self, out: OutputMap) -> OutputMap:
        """``out`` with its elements' ids (``OutputMap.ids``)."""
        T_track_from_out = self._pose(out)
        starts = out.starts.tolist()
        pts_out = [out.pts_out[a:b] for a, b in pairwise(starts)]
        result = self.tracker.update(out.class_ids, pts_out, out.closed, T_track_from_out)
        with self._lock:
            self._counts["tracking_ids_issued"] += result.born
            self._counts["tracking_tracks_ended"] += result.died
        smoothed = self.tracker.params.smoothing > 0 and len(pts_out) > 0
        return out.with_tracks(result.ids, np.concatenate(result.pts_ego) if smoothed else None)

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
        ``tracking_ids_issued``, ``tracking_tracks_ended``; ``tracking_tracks``: alive now."""
        with self._lock:
            values = {
                k: self._counts[k]
                for k in ("tracking_no_tf", "tracking_ids_issued", "tracking_tracks_ended")
            }
        values["tracking_tracks"] = sum(1 for t in list(self.tracker.tracks) if t.id)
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
