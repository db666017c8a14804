"""Where the cameras and the BEV frame are, for each camera set: from TF or from a calibration.

The BEV frame is the model's (``maptr_ros.camera.bev_frame``, recorded in its checkpoint):
fixed to the rig's ``frame_id`` (``base_link``) by the rig's ``bev`` pose, never looked up
in TF, so the map does not depend on what a driver calls its LiDAR. ``TfExtrinsics`` (the
node's default) looks up every image's ``header.frame_id`` relative to the output frame in
TF at the camera set's stamp (``maptr_ros.ros.stamped_tf``: a bounded wait for TF that
covers the stamp, interpolation, the newest transform as a counted fallback), so that with a
fixed output frame (``odom``, ``map``) on a moving vehicle the map is placed where the
vehicle was when the images were taken; a shifted ``/tf_static`` takes effect with the next
set. A camera that TF does not have falls back to the rig's mounting (the rig file's, the
checkpoint's rig, or the nuScenes rig; relative to its ``frame_id``, ``base_link``), said
once through ``report`` and kept in ``status`` for ``/diagnostics``; it switches to TF as
soon as TF has it. ``RigExtrinsics`` uses a calibration file (or the rig) for the cameras;
an image whose ``frame_id`` is not the file's is a warning (once per camera and frame id),
not a reason to drop it: which camera a topic carries is set by the topic.

Rig poses are relative to the rig's ``frame_id``; with another output frame both classes
reach it through TF from that frame at the set's stamp. Where TF cannot (no transform
between the two frames) the set raises ``OutputFrameError`` and is not published:
the map is never published in the rig's frame under the output frame's name.

Both are free of rclpy; the TF lookups go through a ``StampedTf``.
"""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from maptr_ros.camera.bev_frame import describe_bev_frame
from maptr_ros.camera.rig_calibration import RigCalibration
from maptr_ros.errors import MaptrError
from maptr_ros.frames import invert_transform
from maptr_ros.ros.camera_sync import CameraFrame
from maptr_ros.ros.stamped_tf import Reporter, StampedTf, no_report
from maptr_ros.ros.tf_buffer import TransformError


class OutputFrameError(MaptrError, LookupError):
    """A camera set whose map cannot be put in the output frame: TF has no transform from
    the rig's frame to it (the set is not published)."""


def output_from_base(
    tf: StampedTf | None, output_frame: str, base_frame: str, stamp_ns: int, deadline: float
) -> np.ndarray:
    """``T_output_from_base`` at ``stamp_ns``: the identity when the two are one frame, else
    from TF. Raises OutputFrameError where TF does not connect them."""
    if output_frame == base_frame:
        return np.eye(4)
    problem = "no TF"
    if tf is not None:
        try:
            return tf.at(output_frame, base_frame, stamp_ns, deadline).matrix
        except TransformError as exc:
            problem = str(exc)
    msg = (
        f"no transform from {base_frame!r} (the calibration's frame) to the output frame "
        f"{output_frame!r} at {stamp_ns * 1e-9:.3f} s ({problem}); the camera set is not "
        "published rather than published in the wrong frame"
    )
    raise OutputFrameError(msg)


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
    """Extrinsics from a calibration (a file, or the nuScenes rig).

    Args:
        rig: the calibration.
        report: told once per camera and unexpected ``frame_id`` (kind ``frame_id_mismatch``).
        source: how ``status`` names the calibration, e.g. ``calibration file rig.yaml``.
        output_frame: the frame the map is published in; None: the rig's ``frame_id``.
            Another frame is reached through ``tf`` from the rig's frame at each set's stamp.
        tf: TF at a stamp, for an output frame other than the rig's.
    """

    def __init__(
        self,
        rig: RigCalibration,
        report: Reporter = no_report,
        source: str = "calibration",
        output_frame: str | None = None,
        tf: StampedTf | None = None,
    ) -> None:
        self.rig = rig
        self.source = source
        self.output_frame = rig.frame_id if output_frame is None else output_frame
        self.tf = tf
        self._report = report
        self._lock = threading.Lock()
        self._mismatches: set[tuple[str, str]] = set()
        self._counts: Counter[str] = Counter()
        self._fixed = SetExtrinsics(
            {c: rig.T_camera_from_bev(c) for c in rig.cameras}, rig.T_base_from_bev
        )

    def resolve(self, frames: Sequence[CameraFrame], stamp_ns: int) -> SetExtrinsics:
        """The calibration's geometry, in the output frame at ``stamp_ns``; a ``frame_id``
        that is not the file's is reported. Raises OutputFrameError."""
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
        if self.output_frame == self.rig.frame_id:
            return self._fixed
        deadline = 0.0 if self.tf is None else self.tf.deadline()
        try:
            T_output_from_base = output_from_base(
                self.tf, self.output_frame, self.rig.frame_id, stamp_ns, deadline
            )
        except OutputFrameError:
            with self._lock:
                self._counts["output_frame_unavailable"] += 1
            raise
        return SetExtrinsics(
            self._fixed.T_camera_from_bev, T_output_from_base @ self._fixed.T_output_from_bev
        )

    def status(self) -> dict[str, str]:
        """``extrinsics_<camera>``: where each camera's extrinsics come from."""
        return {f"extrinsics_{c}": self.source for c in self.rig.cameras}

    def counters(self) -> dict[str, int]:
        """``frame_id_mismatch``: images whose frame_id is not the calibration's;
        ``output_frame_unavailable``: sets not published for want of TF to the output frame."""
        with self._lock:
            return {k: self._counts[k] for k in ("frame_id_mismatch", "output_frame_unavailable")}


class TfExtrinsics:
    """Extrinsics from TF, keyed by the images' ``frame_id``, with the rig as the fallback.

    Args:
        tf: TF at a stamp (over a ``TransformBuffer`` or the node's listener).
        fallback: the rig: its ``bev`` places the BEV frame on its ``frame_id`` (the model's
            frame), its cameras are used for any frame TF does not have.
        output_frame: the frame the map is published in.
        report: told when a camera falls back or returns to TF (kinds
            ``extrinsics_fallback`` and ``extrinsics_from_tf``).
        rig_name: how the status and the messages name the fallback rig.
    """

    def __init__(
        self,
        tf: StampedTf,
        fallback: RigCalibration,
        output_frame: str,
        report: Reporter = no_report,
        rig_name: str = "nuScenes rig",
    ) -> None:
        self.tf = tf
        self.fallback = fallback
        self.output_frame = output_frame
        self.rig_name = rig_name
        self._report = report
        self._lock = threading.Lock()
        bev = fallback.bev
        self._status: dict[str, str] = {"BEV": f"model {describe_bev_frame(bev)}"}
        self._counts: Counter[str] = Counter()

    def resolve(self, frames: Sequence[CameraFrame], stamp_ns: int) -> SetExtrinsics:
        """Look the set's frames up in TF at its stamp ``stamp_ns`` (one ``tf_timeout`` for
        the whole set). Raises OutputFrameError: TF does not connect the rig's frame to the
        output frame (needed for the BEV frame, and for a camera that fell back)."""
        deadline = self.tf.deadline()
        base: list[np.ndarray] = []  # T_output_from_base, looked up once, if a frame needs it

        def rig_pose(T_base_from_frame: np.ndarray) -> np.ndarray:
            if not base:
                try:
                    base.append(
                        output_from_base(
                            self.tf, self.output_frame, self.fallback.frame_id, stamp_ns, deadline
                        )
                    )
                except OutputFrameError:
                    with self._lock:
                        self._counts["output_frame_unavailable"] += 1
                    raise
            return base[0] @ T_base_from_frame

        T_output_from_bev = rig_pose(self.fallback.T_base_from_bev)
        T_camera_from_bev = {}
        for frame in frames:
            T_base_from_camera = self.fallback.cameras[frame.camera].T_base_from_sensor
            T_output_from_camera = self._pose(
                frame.camera, frame.frame_id, T_base_from_camera, stamp_ns, deadline, rig_pose
            )
            T_camera_from_bev[frame.camera] = invert_transform(T_output_from_camera) @ (
                T_output_from_bev
            )
        return SetExtrinsics(T_camera_from_bev, T_output_from_bev)

    def status(self) -> dict[str, str]:
        """``extrinsics_<camera>``: TF and the frame, or the fallback; ``extrinsics_BEV``:
        the model's BEV frame in the rig's frame."""
        with self._lock:
            return {f"extrinsics_{k}": v for k, v in self._status.items()}

    def counters(self) -> dict[str, int]:
        """``extrinsics_fallback``: camera lookups that fell back to the rig;
        ``output_frame_unavailable``: sets not published for want of TF to the output frame."""
        with self._lock:
            return {
                k: self._counts[k] for k in ("extrinsics_fallback", "output_frame_unavailable")
            }

    def _pose(
        self,
        name: str,
        frame_id: str,
        T_base_from_frame: np.ndarray,
        stamp_ns: int,
        deadline: float,
        rig_pose: Callable[[np.ndarray], np.ndarray],
    ) -> np.ndarray:
        """``T_output_from_frame`` from TF at the stamp, else the rig's ``T_base_from_frame``
        through ``rig_pose`` (a change of source is reported)."""
        if not frame_id:
            problem = "its images carry no frame_id"
        else:
            try:
                matrix = self.tf.at(self.output_frame, frame_id, stamp_ns, deadline).matrix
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
            f"{self.rig_name} (fallback)",
            "extrinsics_fallback",
            f"{name}: {problem}; using the {self.rig_name}'s {name} mounting instead. Publish "
            "the transform on /tf_static (or give calibration_file) for this vehicle's geometry",
        )
        return rig_pose(T_base_from_frame)

    def _set_status(self, name: str, status: str, kind: str, message: str) -> None:
        with self._lock:
            if self._status.get(name) == status:
                return
            self._status[name] = status
        self._report(kind, message)
