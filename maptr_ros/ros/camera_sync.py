"""Grouping camera frames into synchronized sets (the project's own; no message_filters).

The last few frames of every camera are kept (``queue_depth``). Each arriving frame is
tried as the pivot of a set: every other *active* camera contributes its kept frame nearest
the pivot's stamp, and the set is complete when those stamps all lie within the slop; it is
emitted once, with the newest stamp among them, and only when that stamp is newer than the
last set's. A camera whose images arrive late (more than the slop behind the others) still
completes sets from the others' kept frames when its frame arrives. A camera is active while
its latest frame arrived less than ``timeout_s`` ago (wall clock).
At start-up, and after every camera fell silent, each camera gets one timeout to send its
first frame. A silent camera drops out and the set forms from the others; it rejoins with
its next frame. Frames whose stamp is not newer than the camera's previous frame, or lies
more than ``max_skew_s`` away from the other active cameras, are rejected.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class CameraFrame:
    """One camera's decoded image with its intrinsics, ready for the network.

    Attributes:
        camera: camera name.
        stamp_ns: the image header stamp, nanoseconds.
        image: ``(H, W, 3)`` uint8 RGB, as decoded (a JPEG possibly at a reduced size).
        intrinsics: ``(3, 3)`` camera matrix of images of ``camera_size``.
        received_ns: monotonic clock when it arrived, nanoseconds.
        frame_id: the image header's ``frame_id`` (the camera's optical frame in TF).
        camera_size: ``(width, height)`` ``intrinsics`` refer to (its ``CameraInfo``'s);
            None: the size of ``image``.
    """

    camera: str
    stamp_ns: int
    image: np.ndarray
    intrinsics: np.ndarray
    received_ns: int
    frame_id: str = ""
    camera_size: tuple[int, int] | None = None


@dataclass(frozen=True)
class CameraSet:
    """A synchronized set: one frame per contributing camera, in the configured order."""

    stamp_ns: int
    frames: tuple[CameraFrame, ...]
    missing: tuple[str, ...]

    @property
    def cameras(self) -> tuple[str, ...]:
        """Names of the contributing cameras."""
        return tuple(f.camera for f in self.frames)


class FrameRejected(Exception):  # noqa: N818 - a verdict, not a failure of the synchroniser
    """A frame the synchroniser will not use; ``kind`` names the reason for diagnostics."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass
class CameraSynchronizer:
    """Builds synchronized camera sets from frames arriving in any order.

    Args:
        cameras: all camera names, in the network's camera order.
        slop_s: largest stamp spread within a set, seconds.
        timeout_s: a camera silent for longer is left out of sets, seconds.
        max_skew_s: a frame further than this from the other cameras is rejected, seconds.
        min_cameras: the fewest cameras a set may have.
        queue_depth: frames kept per camera to pair with late cameras' frames.
    """

    cameras: Sequence[str]
    slop_s: float = 0.06
    timeout_s: float = 0.5
    max_skew_s: float = 2.0
    min_cameras: int = 1
    queue_depth: int = 3
    _latest: dict[str, CameraFrame] = field(default_factory=dict)
    _kept: dict[str, deque[CameraFrame]] = field(default_factory=dict)
    _last_set_stamp_ns: int = -1
    _first_received_ns: int | None = None

    def add(self, frame: CameraFrame) -> CameraSet | None:
        """Take a frame; returns the set it completes, if any. Raises FrameRejected."""
        if frame.camera not in self.cameras:
            msg = f"frame from unknown camera {frame.camera!r}"
            raise FrameRejected("unknown_camera", msg)
        timeout_ns = int(self.timeout_s * 1e9)
        previous = self._latest.get(frame.camera)
        if (
            previous is not None
            and frame.stamp_ns <= previous.stamp_ns
            and frame.received_ns - previous.received_ns <= timeout_ns
        ):
            msg = (
                f"{frame.camera}: stamp {frame.stamp_ns * 1e-9:.3f} s is not newer than the "
                f"previous frame's {previous.stamp_ns * 1e-9:.3f} s"
            )
            raise FrameRejected("stamp_backwards", msg)
        others = [
            f.stamp_ns
            for name, f in self._latest.items()
            if name != frame.camera and frame.received_ns - f.received_ns <= timeout_ns
        ]
        if others:
            reference = sorted(others)[len(others) // 2]
            skew = abs(frame.stamp_ns - reference) * 1e-9
            if skew > self.max_skew_s:
                msg = (
                    f"{frame.camera}: stamp {frame.stamp_ns * 1e-9:.3f} s is {skew:.2f} s away "
                    f"from the other cameras (more than {self.max_skew_s:.2f} s)"
                )
                raise FrameRejected("stamp_skew", msg)
        if not others:  # start-up, or every camera fell silent: start over
            self._latest.clear()
            self._kept.clear()
            self._first_received_ns = frame.received_ns
        self._latest[frame.camera] = frame
        self._kept.setdefault(frame.camera, deque(maxlen=max(1, self.queue_depth))).append(frame)
        return self._try_complete(frame)

    def active_cameras(self, now_ns: int) -> list[str]:
        """Cameras whose latest frame arrived within the timeout, in camera order."""
        timeout_ns = int(self.timeout_s * 1e9)
        return [
            c
            for c in self.cameras
            if c in self._latest and now_ns - self._latest[c].received_ns <= timeout_ns
        ]

    def latest_offsets_ms(self, now_ns: int) -> dict[str, tuple[float, float]]:
        """Per camera: its latest stamp relative to the newest camera's (ms), and its age (ms)."""
        if not self._latest:
            return {}
        newest = max(f.stamp_ns for f in self._latest.values())
        return {
            c: ((f.stamp_ns - newest) * 1e-6, (now_ns - f.received_ns) * 1e-6)
            for c, f in self._latest.items()
        }

    def _nearest_kept(self, camera: str, stamp_ns: int) -> CameraFrame:
        return min(self._kept[camera], key=lambda f: abs(f.stamp_ns - stamp_ns))

    def _try_complete(self, pivot: CameraFrame) -> CameraSet | None:
        assert self._first_received_ns is not None
        now_ns = pivot.received_ns
        starting = now_ns - self._first_received_ns <= int(self.timeout_s * 1e9)
        if starting and len(self._latest) < len(self.cameras):
            return None  # at start-up, give every camera one timeout to speak first
        active = self.active_cameras(now_ns)
        if len(active) < self.min_cameras:
            return None
        frames = tuple(
            pivot if c == pivot.camera else self._nearest_kept(c, pivot.stamp_ns) for c in active
        )
        stamps = [f.stamp_ns for f in frames]
        if max(stamps) - min(stamps) > int(self.slop_s * 1e9):
            return None
        stamp = max(stamps)
        jumped_back = self._last_set_stamp_ns - stamp > int(self.max_skew_s * 1e9)
        if stamp <= self._last_set_stamp_ns and not jumped_back:  # a jump back: a new timeline
            return None
        self._last_set_stamp_ns = stamp
        missing = tuple(c for c in self.cameras if c not in active)
        return CameraSet(stamp, frames, missing)
