"""Where the cameras and the BEV frame are, for each camera set: from TF or from a calibration.

``TfExtrinsics`` (the node's default) looks up every image's ``header.frame_id`` and the
BEV frame relative to the output frame in TF, at the newest transforms (camera mounts are
taken as rigid; a shifted ``/tf_static`` takes effect with the next set). A camera or BEV
frame that TF does not have falls back to the nuScenes rig
(``maptr_ros.camera.rig_calibration.nuscenes_rig``, relative to ``base_link``), said once
through ``report`` and kept in ``status`` for ``/diagnostics``; it switches to TF as soon
as TF has it. ``RigExtrinsics`` uses a calibration file (or the rig) alone; an image whose
``frame_id`` is not the file's is a warning (once per camera and frame id), not a reason to
drop it: which camera a topic carries is set by the topic.

Both are free of rclpy; ``TfExtrinsics`` takes any object with the ``lookup`` of
``maptr_ros.ros.tf_buffer.TransformBuffer``.
"""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from maptr_ros.camera.rig_calibration import RigCalibration
from maptr_ros.frames import invert_transform
from maptr_ros.ros.camera_sync import CameraFrame
from maptr_ros.ros.tf_buffer import TransformError

#: ``report(kind, message)``: called once when a camera's extrinsics change source.
Reporter = Callable[[str, str], None]


def no_report(kind: str, message: str) -> None:
    """The default reporter: tells nobody."""


@dataclass(frozen=True)
class SetExtrinsics:
    """The geometry of one camera set.

    Attributes:
        T_camera_from_bev: per camera, ``(4, 4)`` BEV frame to its optical frame.
        T_output_from_bev: ``(4, 4)`` BEV frame to the output frame.
    """

    T_camera_from_bev: Mapping[str, np.ndarray]
    T_output_from_bev: np.ndarray


class RigExtrinsics:
    """Extrinsics from a calibration alone (a file, or the nuScenes rig).

    Args:
        rig: the calibration; the output frame is its ``frame_id``.
        report: told once per camera and unexpected ``frame_id`` (kind ``frame_id_mismatch``).
        source: how ``status`` names the calibration, e.g. ``calibration file rig.yaml``.
    """

    def __init__(
        self, rig: RigCalibration, report: Reporter = no_report, source: str = "calibration"
    ) -> None:
        self.rig = rig
        self.source = source
        self._report = report
        self._lock = threading.Lock()
        self._mismatches: set[tuple[str, str]] = set()
        self._counts: Counter[str] = Counter()
        self._fixed = SetExtrinsics(
            {c: rig.T_camera_from_bev(c) for c in rig.cameras}, rig.T_base_from_bev
        )

    def resolve(self, frames: Sequence[CameraFrame]) -> SetExtrinsics:
        """The calibration's geometry; a ``frame_id`` that is not the file's is reported."""
        for frame in frames:
            expected = self.rig.camera_frame_id(frame.camera)
            if not frame.frame_id or frame.frame_id == expected:
                continue
            with self._lock:
                self._counts["frame_id_mismatch"] += 1
                key = (frame.camera, frame.frame_id)
                if key in self._mismatches:
                    continue
                self._mismatches.add(key)
            self._report(
                "frame_id_mismatch",
                f"{frame.camera}: images carry frame_id {frame.frame_id!r}, the {self.source} "
                f"calls it {expected!r}; using the {self.source}'s extrinsics of {frame.camera} "
                "(the topic says which camera it is)",
            )
        return self._fixed

    def status(self) -> dict[str, str]:
        """``extrinsics_<camera>``: where each camera's extrinsics come from."""
        return {f"extrinsics_{c}": self.source for c in self.rig.cameras}

    def counters(self) -> dict[str, int]:
        """``frame_id_mismatch``: images whose frame_id is not the calibration's."""
        with self._lock:
            return {"frame_id_mismatch": self._counts["frame_id_mismatch"]}


class TfExtrinsics:
    """Extrinsics from TF, keyed by the images' ``frame_id``, with the rig as the fallback.

    Args:
        lookup: a TF lookup (``TransformBuffer`` or the node's listener).
        fallback: used for any frame TF does not have; relative to ``base_link``.
        output_frame: the frame the map is published in.
        bev_frame: the TF frame of the network's BEV frame (the nuScenes ``LIDAR_TOP``).
        report: told when a camera (or the BEV frame) falls back or returns to TF (kinds
            ``extrinsics_fallback`` and ``extrinsics_from_tf``).
    """

    def __init__(
        self,
        lookup: Any,
        fallback: RigCalibration,
        output_frame: str,
        bev_frame: str,
        report: Reporter = no_report,
    ) -> None:
        self.lookup = lookup
        self.fallback = fallback
        self.output_frame = output_frame
        self.bev_frame = bev_frame
        self._report = report
        self._lock = threading.Lock()
        self._status: dict[str, str] = {}
        self._counts: Counter[str] = Counter()

    def resolve(self, frames: Sequence[CameraFrame]) -> SetExtrinsics:
        """Look the set's frames up in TF now (the newest transforms)."""
        T_output_from_bev = self._pose("BEV", self.bev_frame, self.fallback.T_base_from_bev)
        T_camera_from_bev = {}
        for frame in frames:
            rig_pose = self.fallback.cameras[frame.camera].T_base_from_sensor
            T_output_from_camera = self._pose(frame.camera, frame.frame_id, rig_pose)
            T_camera_from_bev[frame.camera] = invert_transform(T_output_from_camera) @ (
                T_output_from_bev
            )
        return SetExtrinsics(T_camera_from_bev, T_output_from_bev)

    def status(self) -> dict[str, str]:
        """``extrinsics_<camera>`` (and ``extrinsics_BEV``): TF and the frame, or the fallback."""
        with self._lock:
            return {f"extrinsics_{k}": v for k, v in self._status.items()}

    def counters(self) -> dict[str, int]:
        """``extrinsics_fallback``: lookups that fell back to the rig (BEV frame included)."""
        with self._lock:
            return {"extrinsics_fallback": self._counts["extrinsics_fallback"]}

    def _pose(self, name: str, frame_id: str, fallback: np.ndarray) -> np.ndarray:
        """``T_output_from_frame`` from TF, else ``fallback`` (a change of source is reported)."""
        if not frame_id:
            problem = "its images carry no frame_id"
        else:
            try:
                matrix = self.lookup.lookup(self.output_frame, frame_id).matrix
            except TransformError as exc:
                problem = f"no TF from {frame_id!r} to {self.output_frame!r} ({exc})"
            else:
                found = f"{name}: extrinsics from TF ({frame_id} in {self.output_frame})"
                self._set_status(name, f"tf {frame_id}", "extrinsics_from_tf", found)
                return matrix
        with self._lock:
            self._counts["extrinsics_fallback"] += 1
        self._set_status(
            name,
            "nuScenes rig (fallback)",
            "extrinsics_fallback",
            f"{name}: {problem}; using the nuScenes rig's {name} mounting instead. Publish the "
            "transform on /tf_static (or give calibration_file) for this vehicle's geometry",
        )
        return fallback

    def _set_status(self, name: str, status: str, kind: str, message: str) -> None:
        with self._lock:
            if self._status.get(name) == status:
                return
            self._status[name] = status
        self._report(kind, message)
