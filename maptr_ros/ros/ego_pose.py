"""The network's ``can_bus`` input from the ego pose in TF (models that take it).

For every camera set, ``CanBusInput`` looks up the ego pose (``base_link`` in a fixed frame,
``map`` or ``odom``) at the set's stamp, feeds ``maptr_ros.can_bus.EgoMotion`` (velocity,
acceleration and rotation rate from successive poses) and returns the reference's 18-vector
(first-frame zeroing of position and yaw in degrees, as the single-frame models are run).
Without a pose it returns the documented fallback, ``can_bus_vector(np.eye(4))``: at rest,
heading 0 (east), gravity only; that is reported once and counted. Free of rclpy: the
lookup is the node's TF listener or a ``TransformBuffer`` fed from a bag.
"""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

from maptr_ros.can_bus import EgoMotion, can_bus_vector
from maptr_ros.ros.extrinsics import Reporter, no_report
from maptr_ros.ros.stamped_tf import TF_TIMEOUT_S
from maptr_ros.ros.tf_buffer import TransformError

#: The fixed frames tried, in order, when none is configured (REP-105).
DEFAULT_ODOM_FRAMES: tuple[str, ...] = ("map", "odom")


def fallback_can_bus() -> np.ndarray:
    """The ``can_bus`` without a pose: at rest, heading 0 (``(18,)``)."""
    return can_bus_vector(np.eye(4))


class CanBusInput:
    """``can_bus`` vectors of successive camera sets, from TF.

    Args:
        lookup: a TF lookup (``lookup(target, source, stamp_ns, timeout_s) -> Transform``).
        base_frame: the ego frame (the calibration's ``frame_id``, ``base_link``), whatever
            the node's output frame.
        odom_frames: the fixed frames to try, in order; the first that has the pose is kept.
        report: told once when the pose is missing (kind ``can_bus_fallback``) and when it
            is found (``can_bus_from_tf``).
        wait_s: how long to wait for a pose at a stamp newer than TF has yet.
    """

    def __init__(
        self,
        lookup: Any,
        base_frame: str = "base_link",
        odom_frames: Sequence[str] = DEFAULT_ODOM_FRAMES,
        report: Reporter = no_report,
        wait_s: float = TF_TIMEOUT_S,  # the node passes its tf_timeout
    ) -> None:
        self.lookup = lookup
        self.base_frame = base_frame
        self.odom_frames = tuple(odom_frames)
        self.wait_s = wait_s
        self.motion = EgoMotion()
        self._counts: Counter[str] = Counter()
        self._report = report
        self._lock = threading.Lock()
        self._status = "no camera set yet"
        self._frame: str | None = None

    def vector(self, stamp_ns: int) -> np.ndarray:
        """The ``(18,)`` ``can_bus`` of the camera set stamped ``stamp_ns``."""
        problems = []
        frames = [f for f in self.odom_frames if f != self._frame]
        if self._frame is not None:
            frames.insert(0, self._frame)
        for frame in frames:
            try:
                pose = self.lookup.lookup(frame, self.base_frame, stamp_ns, self.wait_s)
            except TransformError as exc:
                problems.append(str(exc))
                continue
            if frame != self._frame:  # poses in another fixed frame: a new motion
                self.motion.reset()
                self._frame = frame
            self.motion.update(stamp_ns * 1e-9, pose.matrix, pose.rotation_wxyz)
            self._set_status(
                f"tf {frame} -> {self.base_frame}",
                "can_bus_from_tf",
                f"can_bus from the ego pose in TF ({self.base_frame} in {frame})",
            )
            return self.motion.can_bus(first_frame=True)
        with self._lock:
            self._counts["can_bus_fallback"] += 1
        self._set_status(
            "fallback (at rest, heading 0)",
            "can_bus_fallback",
            f"no ego pose for can_bus ({'; '.join(problems)}): the network gets the fallback, "
            "at rest with heading 0. Publish map -> base_link or odom -> base_link on /tf "
            "(or set odom_frame)",
        )
        return fallback_can_bus()

    def counters(self) -> dict[str, int]:
        """``can_bus_fallback``: camera sets that got the fallback."""
        with self._lock:
            return {"can_bus_fallback": self._counts["can_bus_fallback"]}

    def status(self) -> str:
        """Where the last ``can_bus`` came from."""
        with self._lock:
            return self._status

    def _set_status(self, status: str, kind: str, message: str) -> None:
        with self._lock:
            if status == self._status:
                return
            self._status = status
        self._report(kind, message)
