"""Per-camera loss in diagnostics, and the set accounting of the node's mailbox."""

from __future__ import annotations

import threading

import numpy as np

from maptr_ros.ros.camera_health import CameraHealth
from maptr_ros.ros.camera_sync import CameraFrame, CameraSet
from maptr_ros.ros.mailbox import LatestSetMailbox

CAMERAS = ["CAM_A", "CAM_B", "CAM_C", "CAM_D"]
PERIOD_NS = 100_000_000  # 10 Hz


def feed(health: CameraHealth, seconds: float, keep) -> int:
    """Frames of every camera at 10 Hz; ``keep(camera, k)`` says which arrive. Returns the
    clock at the end (ns)."""
    t0 = 10**12
    frames = int(seconds * 10)
    for k in range(frames):
        for camera in CAMERAS:
            if keep(camera, k):
                health.on_image(camera, 5 * 10**18 + k * PERIOD_NS, t0 + k * PERIOD_NS + 1000)
    return t0 + frames * PERIOD_NS


def test_a_camera_losing_half_its_images_is_named_with_the_cause_and_the_fixes():
    health = CameraHealth(CAMERAS)
    rng = np.random.default_rng(1)
    lost = {k for k in range(1, 79) if rng.random() < 0.5}
    now = feed(health, 8.0, lambda camera, k: camera != "CAM_C" or k not in lost)
    values, warnings = health.report(now)
    received = sum(1 for k in range(30, 80) if k not in lost)  # the last 5 s
    assert len(warnings) == 1
    assert warnings[0].startswith(f"CAM_C receives {received / 5:.1f} Hz, the other cameras 10.0")
    for expected in ("lossy transport", "input_qos", "compressed", "LARGE_DATA"):
        assert expected in warnings[0]
    assert values["rate_hz_CAM_C"] == received / 5 and values["rate_hz_CAM_A"] == 10.0
    assert values["images_missing_CAM_C"] == len(lost)  # every lost image found in the stamps
    assert 0 < values["stamp_gaps_CAM_C"] <= len(lost)
    assert values["stamp_gaps_CAM_A"] == 0 and values["images_missing_CAM_A"] == 0


def test_cameras_that_keep_up_or_fell_silent_get_no_loss_warning():
    health = CameraHealth(CAMERAS)
    rng = np.random.default_rng(0)
    lost = {(c, k) for c in CAMERAS for k in range(80) if rng.random() < 0.05}
    now = feed(health, 8.0, lambda camera, k: (camera, k) not in lost and camera != "CAM_D")
    values, warnings = health.report(now)
    assert warnings == []  # 5 % loss is noise; a silent camera is the synchroniser's report
    assert values["rate_hz_CAM_D"] == 0.0
    assert sum(values[f"images_missing_{c}"] for c in CAMERAS) == len(
        [1 for c, k in lost if c != "CAM_D" and 0 < k < 79]
    )


def _set(stamp: int) -> CameraSet:
    frame = CameraFrame("CAM_A", stamp, None, None, 0)
    return CameraSet(stamp, (frame,), ())


def test_the_mailbox_accounting_holds_in_every_snapshot():
    mailbox = LatestSetMailbox()
    snapshots = []
    done = threading.Event()

    def worker() -> None:
        k = 0
        while True:
            camera_set, _ = mailbox.take()
            if camera_set is None:
                return
            k += 1
            mailbox.done(ok=k % 7 != 0)  # every seventh set fails

    thread = threading.Thread(target=worker)
    thread.start()

    def reader() -> None:
        while not done.is_set():
            snapshots.append(mailbox.accounting())

    reading = threading.Thread(target=reader)
    reading.start()
    for stamp in range(3000):
        mailbox.put(_set(stamp))
    done.set()
    reading.join()
    mailbox.close()
    thread.join()
    snapshots.append(mailbox.accounting())
    for s in snapshots:
        total = s["sets_processed"] + s["sets_dropped"] + s["inference_errors"]
        assert s["sets_formed"] == total + s["sets_in_flight"], s
        assert 0 <= s["sets_in_flight"] <= 2
    final = snapshots[-1]
    assert final["sets_formed"] == 3000 and final["sets_in_flight"] == 0
    assert final["inference_errors"] >= 1 or final["sets_processed"] < 7


def test_a_set_the_worker_has_not_taken_is_replaced_by_a_newer_one_and_counted_dropped():
    """The mailbox's drop rule, one step at a time (the node's flood test cannot make a
    machine slow enough to drop; here the worker simply has not taken yet)."""
    mailbox = LatestSetMailbox()
    for stamp in (1, 2, 3):
        mailbox.put(_set(stamp))
    assert mailbox.accounting() == {
        "sets_formed": 3, "sets_processed": 0, "sets_dropped": 2,
        "inference_errors": 0, "sets_in_flight": 1,
    }  # fmt: skip
    camera_set, _ = mailbox.take()
    assert camera_set is not None and camera_set.stamp_ns == 3  # the newest wins
    mailbox.put(_set(4))  # while 3 is processed: one waits, nothing dropped
    assert mailbox.accounting()["sets_in_flight"] == 2
    assert mailbox.accounting()["sets_dropped"] == 2
    mailbox.done(ok=True)
    camera_set, _ = mailbox.take()
    assert camera_set is not None and camera_set.stamp_ns == 4
    mailbox.done(ok=False)
    mailbox.close()
    assert mailbox.take()[0] is None  # closed: the worker stops
    assert mailbox.accounting() == {
        "sets_formed": 4, "sets_processed": 1, "sets_dropped": 2,
        "inference_errors": 1, "sets_in_flight": 0,
    }  # fmt: skip


def test_drain_drops_the_waiting_set_and_waits_for_the_one_in_progress():
    """What deactivate does with the mailbox: the set waiting is dropped (counted), the one
    being processed is finished by the worker before ``drain`` returns."""
    mailbox = LatestSetMailbox()
    mailbox.put(_set(1))
    taken, _ = mailbox.take()  # the worker holds set 1
    mailbox.put(_set(2))  # set 2 waits
    finished = threading.Event()

    def finish() -> None:
        finished.wait()
        mailbox.done(ok=True)

    worker = threading.Thread(target=finish)
    worker.start()
    assert not mailbox.drain(timeout_s=0.05)  # set 1 still in progress
    finished.set()
    assert mailbox.drain(timeout_s=30.0)  # the timeout only catches a hang
    worker.join()
    assert taken is not None and taken.stamp_ns == 1
    assert mailbox.accounting() == {
        "sets_formed": 2, "sets_processed": 1, "sets_dropped": 1,
        "inference_errors": 0, "sets_in_flight": 0,
    }  # fmt: skip
