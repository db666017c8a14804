"""CameraSynchronizer: set formation, slop, silent cameras, rejected stamps."""

from __future__ import annotations

import numpy as np
import pytest

from maptr_ros.ros.camera_sync import CameraFrame, CameraSynchronizer, FrameRejected

CAMS = ("A", "B", "C")
MS = 1_000_000


def frame(camera: str, stamp_ms: float, received_ms: float) -> CameraFrame:
    return CameraFrame(
        camera, int(stamp_ms * MS), np.zeros((2, 2, 3)), np.eye(3), int(received_ms * MS)
    )


def test_set_forms_when_every_camera_is_within_the_slop() -> None:
    sync = CameraSynchronizer(CAMS, slop_s=0.05, timeout_s=1.0)
    assert sync.add(frame("A", 1000, 0)) is None
    assert sync.add(frame("B", 1020, 1)) is None
    camera_set = sync.add(frame("C", 1040, 2))
    assert camera_set is not None
    assert camera_set.cameras == CAMS
    assert camera_set.stamp_ns == 1040 * MS
    assert camera_set.missing == ()
    # the next round forms exactly one new set, not one per arriving frame
    assert sync.add(frame("A", 1083, 83)) is None
    assert sync.add(frame("B", 1103, 84)) is None
    assert sync.add(frame("C", 1123, 85)) is not None


def test_frames_outside_the_slop_form_no_set() -> None:
    sync = CameraSynchronizer(CAMS, slop_s=0.03, timeout_s=1.0)
    sync.add(frame("A", 1000, 0))
    sync.add(frame("B", 1000, 1))
    assert sync.add(frame("C", 1050, 2)) is None


def test_silent_camera_is_left_out_and_rejoins() -> None:
    sync = CameraSynchronizer(CAMS, slop_s=0.03, timeout_s=0.3)
    for cam in CAMS:
        last = sync.add(frame(cam, 0, 0))
    assert last is not None
    # C goes silent: while it is within its timeout, no set; after it, sets of A and B
    assert sync.add(frame("A", 100, 100)) is None
    assert sync.add(frame("B", 100, 100)) is None
    sync.add(frame("A", 400, 400))
    camera_set = sync.add(frame("B", 400, 400))
    assert camera_set is not None
    assert camera_set.cameras == ("A", "B")
    assert camera_set.missing == ("C",)
    # C speaks again: from the next round on it is part of every set
    sync.add(frame("C", 450, 450))
    sync.add(frame("A", 500, 500))
    sync.add(frame("B", 500, 500))
    camera_set = sync.add(frame("C", 500, 500))
    assert camera_set is not None and camera_set.cameras == CAMS


@pytest.mark.parametrize(
    ("camera", "stamp_ms", "kind"),
    [("A", 900, "stamp_backwards"), ("A", 1000, "stamp_backwards"), ("A", 9000, "stamp_skew"),
     ("Z", 1000, "unknown_camera")],
)  # fmt: skip
def test_bad_frames_are_rejected_by_kind(camera: str, stamp_ms: float, kind: str) -> None:
    sync = CameraSynchronizer(CAMS, slop_s=0.05, timeout_s=1.0, max_skew_s=2.0)
    for cam in CAMS:
        sync.add(frame(cam, 1000, 0))
    with pytest.raises(FrameRejected) as info:
        sync.add(frame(camera, stamp_ms, 10))
    assert info.value.kind == kind
    # a rejected frame changes nothing: the next good round still forms a set
    for cam in CAMS[:-1]:
        sync.add(frame(cam, 1083, 83))
    assert sync.add(frame(CAMS[-1], 1083, 84)) is not None


def test_time_jumping_back_starts_a_new_timeline() -> None:
    sync = CameraSynchronizer(CAMS, slop_s=0.05, timeout_s=0.2, max_skew_s=2.0)
    for cam in CAMS:
        sync.add(frame(cam, 60_000, 0))
    # a bag loops: stamps restart at 0 once the old frames have timed out
    for cam in CAMS[:-1]:
        sync.add(frame(cam, 0, 500))
    camera_set = sync.add(frame(CAMS[-1], 0, 500))
    assert camera_set is not None and camera_set.stamp_ns == 0
