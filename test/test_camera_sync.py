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


def test_a_camera_delivering_late_still_completes_every_set() -> None:
    # C's images arrive 250 ms after A's and B's of the same stamp (more than the slop, less
    # than the timeout): with only the latest frame of each camera kept, no set would form
    sync = CameraSynchronizer(CAMS, slop_s=0.03, timeout_s=1.0, queue_depth=4)
    stamps_ms = [1000 + 100 * k for k in range(8)]
    sets = []
    for k, stamp in enumerate(stamps_ms):
        for cam in ("A", "B"):
            sets.append(sync.add(frame(cam, stamp, stamp)))
        if k >= 2:  # C's frame of two periods ago arrives now
            late = stamps_ms[k - 2]
            sets.append(sync.add(frame("C", late, late + 250)))
    formed = [s for s in sets if s is not None]
    assert [s.stamp_ns // MS for s in formed] == stamps_ms[:6]
    assert all(s.cameras == CAMS and s.missing == () for s in formed)
    for s in formed:
        assert len({f.stamp_ns for f in s.frames}) == 1  # each frame paired with its own stamp


def test_kept_frames_are_bounded_by_the_queue_depth() -> None:
    sync = CameraSynchronizer(CAMS, slop_s=0.03, timeout_s=10.0, queue_depth=3)
    for k in range(50):
        for cam in ("A", "B"):
            sync.add(frame(cam, 1000 + 100 * k, 100 * k))
    assert len(sync._kept["A"]) == len(sync._kept["B"]) == 3
    # C lags by more than the depth covers: its frame finds no partner of its stamp
    assert sync.add(frame("C", 1000 + 100 * 40, 4950)) is None
