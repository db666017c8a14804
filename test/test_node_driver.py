"""The mapper with a camera driver written outside the project, over the default transport.

The driver (``ros_scripts/camera_driver.py``, its own process) publishes six raw 640x360
``rgb8`` cameras at 10 Hz with lower-case optical frame ids, the extrinsics on
``/tf_static`` only, reliable QoS; the node runs the shipped model with no calibration file.
Neither process uses the suite's ``FASTDDS_BUILTIN_TRANSPORTS=LARGE_DATA``: this is the
transport a user gets. The tests share one node and one driver, in file order.
"""

from __future__ import annotations

import contextlib
import queue
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from maptr_msgs.msg import MapElementArray
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.qos import ReliabilityPolicy
from ros_harness import console_script, launched, process_env, stop_process, wait_until
from test_node import RELIABLE, stamp_of

from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES
from maptr_ros.ros.qos_match import reliability_for_offers

DRIVER = Path(__file__).parent / "ros_scripts" / "camera_driver.py"
DEFAULT_TRANSPORT = ("FASTDDS_BUILTIN_TRANSPORTS",)  # unset: Fast DDS's default (UDP + SHM)
BURST = 100  # 10 s of camera sets at 10 Hz
#: A burst long enough for full camera sets to form whatever the first images' delays.
SHORT_BURST = 30
#: The node's camera timeout here. Over the default transport a reliable writer repairs a
#: lost fragment of a large image after a heartbeat (Fast DDS: 3 s), so on a loaded machine
#: an image can come seconds late; with the default 0.5 s its camera would be left out of
#: the set. These tests are about what the node makes of the sets, not about that delay: a
#: camera is kept for two heartbeats and more, and the last set of a burst forms with every
#: camera once each camera's last image is in.
CAMERA_TIMEOUT_S = 8.0


class DriverProcess:
    """The camera driver in its own process, commanded through its stdin."""

    def __init__(
        self,
        log_path: Path,
        reliability: str = "reliable",
        args: Sequence[str] = (),
        unset: Sequence[str] = DEFAULT_TRANSPORT,
    ) -> None:
        """``args``: more of the driver's options; ``unset``: variables of the suite's
        environment the driver runs without (default: the default transport)."""
        self.log_path, self.reliability = log_path, reliability
        self.args, self.unset = tuple(args), tuple(unset)
        self.settings: dict[str, str] = {}  # shift and thin commands, replayed by restart
        self.starts = 0
        self._start()

    def _start(self) -> None:
        self.starts += 1
        log_path = self.log_path
        if self.starts > 1:
            log_path = log_path.with_name(f"{log_path.stem}.{self.starts}{log_path.suffix}")
        self.log = log_path.open("w")
        command = [sys.executable, str(DRIVER), "--reliability", self.reliability, *self.args]
        self.process = subprocess.Popen(
            command,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self.log,
            text=True,
            env=process_env(unset=self.unset),
        )
        self.replies: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, args=(self.process, self.replies), daemon=True).start()

    @staticmethod
    def _read(process: subprocess.Popen, replies: queue.Queue[str]) -> None:
        assert process.stdout is not None
        for line in process.stdout:
            replies.put(line.strip())

    def command(self, line: str, timeout: float = 120.0) -> str:
        """Send one command; returns the driver's answer once it is done."""
        assert self.process.stdin is not None and self.process.poll() is None, "driver died"
        self.process.stdin.write(line + "\n")
        self.process.stdin.flush()
        words = line.split()
        if words[0] in ("shift", "thin"):
            self.settings[" ".join(words[:-1])] = line
        return self.replies.get(timeout=timeout)

    def burst(self, count: int) -> tuple[int, int]:
        """Publish ``count`` sets; their first and last stamps."""
        _, sent, first, last = self.command(f"burst {count}").split()
        assert int(sent) == count
        return int(first), int(last)

    def restart(self) -> None:
        """A new driver process (a new DDS participant) with the same shift and thinning; it
        streams, as a driver does at start."""
        self.stop()
        self._start()
        for line in list(self.settings.values()):
            self.command(line)
        self.command("stream")  # every command pauses the driver

    def stop(self) -> None:
        """Quit (idempotent)."""
        if self.process.poll() is None:
            assert self.process.stdin is not None
            with contextlib.suppress(BrokenPipeError):
                self.process.stdin.write("quit\n")
                self.process.stdin.close()
            try:
                self.process.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                stop_process(self.process)
        self.log.close()


@pytest.fixture(scope="module")
def mapper(ros_graph, tmp_path_factory) -> Iterator[dict]:
    """``mapper`` with the shipped model, extrinsics from TF, default transport."""
    log = tmp_path_factory.mktemp("driver_node") / "mapper.log"
    outputs = ros_graph.collect(MapElementArray, "/hd_map/elements", RELIABLE)
    diagnostics = ros_graph.collect(DiagnosticArray, "/diagnostics")
    command = [
        console_script("mapper"), "--ros-args", "-p", "score_threshold:=0.0",
        "-p", "diagnostics_period:=0.25",
        "-p", f"camera_timeout:={CAMERA_TIMEOUT_S}",
    ]  # fmt: skip
    with launched(command, log, unset=DEFAULT_TRANSPORT) as process:
        ros_graph.wait_for_subscriber("/CAM_BACK_RIGHT/image_raw", timeout=120.0)
        yield {"process": process, "outputs": outputs, "diagnostics": diagnostics, "log": log}


@pytest.fixture(scope="module")
def driver(mapper, tmp_path_factory) -> Iterator[DriverProcess]:
    """The reliable driver, streaming until the node has matched it and answered."""
    process = DriverProcess(tmp_path_factory.mktemp("driver") / "driver.log")
    try:
        expected = {f"qos_image_{c}": "reliable" for c in CAMERA_NAMES}
        expected |= {f"extrinsics_{c}": f"tf {c.lower()}_optical_frame" for c in CAMERA_NAMES}
        expected["extrinsics_BEV"] = "model LIDAR_TOP (0.94, 0.00, 1.84 m in base_link)"

        def ready(values: dict[str, str]) -> bool:
            return all(values.get(k) == v for k, v in expected.items())

        wait_for_status(mapper, lambda status: ready(values_of(status)), 120.0)
        wait_until(lambda: full_outputs(mapper), 120.0, "an answer with six cameras")
        yield process
    finally:
        process.stop()


def values_of(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def wait_for_status(
    mapper: dict, predicate: Callable[[DiagnosticStatus], bool], timeout: float
) -> DiagnosticStatus:
    """The first node status from now on that satisfies ``predicate``."""
    start = len(mapper["diagnostics"].messages)
    found: list[DiagnosticStatus] = []

    def check() -> bool:
        for message in mapper["diagnostics"].messages[start:]:
            if predicate(message.status[0]):
                found.append(message.status[0])
                return True
        return False

    try:
        wait_until(check, timeout, "a diagnostics status")
    except TimeoutError:
        last = mapper["diagnostics"].messages[-1:] or [None]
        raise TimeoutError(f"no such status; the last: {last[0]}") from None
    return found[0]


#: Seconds without a new image or answer after which the node is done with a burst: a
#: reliable writer resends lost fragments of a large image after a heartbeat (Fast DDS's
#: default period is 3 s), so such an image can come seconds late.
STILL_S = 4.0


def image_counts(mapper: dict, expected: dict[str, int] | None = None) -> dict[str, int]:
    """Images the node received per camera, once no more are arriving: every camera at
    ``expected``, or no new image for ``STILL_S`` (twice in a row when some camera is still
    short of ``expected``: a repaired image can come more than one heartbeat late)."""
    previous: dict[str, int] = {}
    still = 0
    deadline = time.monotonic() + 90.0
    while time.monotonic() < deadline:
        time.sleep(STILL_S)
        values = values_of(mapper["diagnostics"].messages[-1].status[0])
        counts = {c: int(values[f"images_{c}"]) for c in CAMERA_NAMES}
        if expected is not None and all(counts[c] >= expected[c] for c in CAMERA_NAMES):
            return counts
        still = still + 1 if counts == previous else 0
        if still >= (1 if expected is None else 2):
            return counts
        previous = counts
    raise TimeoutError("images kept arriving for 90 s after the driver stopped")


def full_outputs(mapper: dict, first: int = 0, last: int = 2**63) -> list[MapElementArray]:
    """The node's answers with all six cameras, stamped within [first, last]."""
    return [
        m
        for m in list(mapper["outputs"].messages)
        if len(m.cameras) == 6 and first <= stamp_of(m) <= last
    ]


def outputs_within(mapper: dict, first: int, last: int) -> list[MapElementArray]:
    """The node's answers stamped within [first, last], whatever their cameras."""
    return [m for m in list(mapper["outputs"].messages) if first <= stamp_of(m) <= last]


def answers(mapper: dict, first: int, last: int) -> list[MapElementArray]:
    """The answers to a burst stamped [first, last], full or not, once the node is done with
    it (an answer there, then none new for ``STILL_S``)."""
    try:
        wait_until(lambda: outputs_within(mapper, first, last), 60.0, "an answer to the burst")
    except TimeoutError as exc:
        last_status = mapper["diagnostics"].messages[-1].status[0]
        stamps = [(stamp_of(m), list(m.cameras)) for m in mapper["outputs"].messages[-5:]]
        raise TimeoutError(f"{exc}; last answers {stamps}; {last_status}") from None
    count = -1
    while count != len(outputs_within(mapper, first, last)):
        count = len(outputs_within(mapper, first, last))
        time.sleep(STILL_S)
    return outputs_within(mapper, first, last)


def wait_for_answer_since(mapper: dict, start_ns: int, timeout: float) -> None:
    """Wait for a full answer stamped ``start_ns`` or later (a new driver's stream: its
    stamps start at its own clock)."""
    wait_until(
        lambda: any(stamp_of(m) >= start_ns for m in full_outputs(mapper)), timeout, "an answer"
    )


def images_received(mapper: dict) -> int:
    """Images of all cameras the node has received, by its latest status."""
    values = values_of(mapper["diagnostics"].messages[-1].status[0])
    return sum(int(values[f"images_{c}"]) for c in CAMERA_NAMES)


def restart_driver(mapper: dict, driver: DriverProcess) -> None:
    """Replace the driver process and wait until the node answers the new one's stream."""
    start = time.time_ns()  # the new driver's stamps start at its clock
    driver.restart()
    wait_for_answer_since(mapper, start, 120.0)
    driver.command("pause")


def stalled(what: str, images: int) -> None:
    """Say, in the test report, that the default transport stalled on a burst."""
    warnings.warn(
        f"{what}: no answer, {images} images reached the node (Fast DDS's default transport "
        "stalled); publishing again from a new driver process",
        stacklevel=2,
    )


#: Bursts ``answered_burst`` publishes at most for one answer with all six cameras.
BURST_TRIES = 5


def answered_burst(mapper: dict, driver: DriverProcess, count: int) -> list[MapElementArray]:
    """Publish ``count`` sets until the node answers one with all six cameras; the full
    answers to that burst.

    Whether a burst gets a full answer depends on delivery, hence on the machine's load: an
    image that comes later than the camera timeout (``CAMERA_TIMEOUT_S`` here) leaves its
    camera out of that set. Such a burst is published again (with a warning), up to
    ``BURST_TRIES`` times. Now and then, on a loaded machine, Fast DDS's default transport
    (UDP + SHM) stops delivering one driver participant's large images to the node, all of
    them or all but a few (seen in about one burst in 30 under load; in the cases seen, a
    new driver process was served at once). These tests are not about that transport, so a
    burst with no answer at all is published again from a new driver process, once, with a
    warning; a second burst without an answer fails the test."""
    restarted = False
    for _ in range(BURST_TRIES):
        before = images_received(mapper)
        first, last = driver.burst(count)
        try:
            got = answers(mapper, first, last)
        except TimeoutError:
            if restarted:
                raise
            stalled(f"a burst of {count} sets", images_received(mapper) - before)
            restart_driver(mapper, driver)
            restarted = True
            continue
        full = [m for m in got if len(m.cameras) == 6]
        if full:
            return full
        warnings.warn(
            f"a burst of {count} sets: {len(got)} answers, none with all six cameras (images "
            "later than the camera timeout); publishing again",
            stacklevel=2,
        )
    raise AssertionError(f"no answer with all six cameras to {BURST_TRIES} bursts of {count}")


def test_input_qos_follows_the_offers_as_ros2_bag_record_does():
    reliable, best_effort = ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT
    assert reliability_for_offers([reliable, reliable]) == reliable
    assert reliability_for_offers([reliable, best_effort]) == best_effort
    assert reliability_for_offers([]) == best_effort  # matches whoever comes first


def test_the_default_transport_delivers_every_camera_and_the_node_counts_each_image_once(
    mapper, driver
):
    """What share of the images the default transport delivers depends on the machine's
    load (93 of 100 for one camera was seen on a loaded 2-core machine); ``maptr-bench
    --node`` prints it per camera, beside the CPU. Here: every camera is delivered, the
    node counts no image twice and none the driver did not publish, and every camera set
    the node formed is accounted for."""
    driver.command("pause")
    idle = wait_for_status(mapper, lambda status: "missing cameras" in status.message, 30.0)
    assert "(all: publisher still there" in idle.message, idle.message  # paused, not gone
    for attempt in (1, 2):
        before = image_counts(mapper)
        first, last = driver.burst(BURST)
        after = image_counts(mapper, expected={c: before[c] + BURST for c in CAMERA_NAMES})
        received = {c: after[c] - before[c] for c in CAMERA_NAMES}
        if any(received.values()) or attempt == 2:
            break  # partial loss is what this test measures; a stall (nothing) is not
        stalled(f"a burst of {BURST} sets", 0)
        restart_driver(mapper, driver)
    assert all(0 < n <= BURST for n in received.values()), str((before, received))
    assert answers(mapper, first, last), "the node did not answer the burst"  # any cameras
    values = values_of(mapper["diagnostics"].messages[-1].status[0])
    formed, in_flight = int(values["sets_formed"]), int(values["sets_in_flight"])
    done = sum(int(values[k]) for k in ("sets_processed", "sets_dropped", "inference_errors"))
    assert formed == done + in_flight, values
    assert values["tf_backend"] and values["extrinsics"] == "tf"
    assert "Traceback" not in mapper["log"].read_text()


def _points(msg: MapElementArray) -> list[tuple[int, np.ndarray]]:
    return [(e.class_id, np.array([[p.x, p.y, p.z] for p in e.points])) for e in msg.elements]


def _difference(old: MapElementArray, new: MapElementArray) -> float:
    """The largest distance between the points of two answers, element by element (in score
    order), metres; inf when their elements differ in number or size."""
    a, b = _points(old), _points(new)
    if [(c, len(p)) for c, p in a] != [(c, len(p)) for c, p in b]:
        return float("inf")
    return max(float(np.abs(p - q).max()) for (_, p), (_, q) in zip(a, b, strict=True))


def test_a_shifted_tf_static_moves_the_cameras_not_the_bev_frame(mapper, driver):
    """Every sensor 1 m forward on /tf_static (``lidar_top`` too): the cameras are 1 m further
    ahead of the BEV grid, which stays where the model has it on base_link, so the network
    sees another geometry and answers otherwise; shifted back, it answers as before. (The
    geometry itself, exactly: ``test_extrinsics.py``.)"""
    before = answered_burst(mapper, driver, SHORT_BURST)[-1]
    assert driver.command("shift 1.0") == "ok shift"
    try:
        # /tf_static reaches the node seconds after the shift at most; how many seconds
        # depends on the load, so bursts go on until an answer changed (at most a few)
        for _ in range(BURST_TRIES):
            shifted = answered_burst(mapper, driver, SHORT_BURST)[-1]
            if _difference(before, shifted) > 0.5:
                break
    finally:
        driver.command("shift 0.0")
    assert _difference(before, shifted) > 0.5
    for _ in range(BURST_TRIES):
        back = answered_burst(mapper, driver, SHORT_BURST)[-1]
        if _difference(before, back) < 0.05:
            break
    assert _difference(before, back) < 0.05
    bev = values_of(wait_for_status(mapper, lambda s: True, 30.0))["extrinsics_BEV"]
    assert bev == "model LIDAR_TOP (0.94, 0.00, 1.84 m in base_link)"


def test_a_thinned_out_camera_is_named_with_the_cause_and_the_fixes(mapper, driver):
    driver.command("thin CAM_BACK 0.5")
    driver.command("stream")

    def thinned(status: DiagnosticStatus) -> bool:
        # named, and the thinning is in its stamps (on a loaded machine a camera whose images
        # come late can be named for a moment too, before any gap: that is not this test)
        gaps = int(values_of(status).get("stamp_gaps_CAM_BACK", 0))
        return "CAM_BACK receives" in status.message and gaps > 0

    try:
        status = wait_for_status(mapper, thinned, 60.0)
    finally:
        driver.command("thin CAM_BACK 0.0")
        driver.command("pause")
    assert status.level == DiagnosticStatus.WARN
    for fix in ("input_qos", "input_type:=compressed", "FASTDDS_BUILTIN_TRANSPORTS=LARGE_DATA"):
        assert fix in status.message
    assert int(values_of(status)["images_missing_CAM_BACK"]) > 0


def _parameter(name: str, value: object) -> Parameter:
    if isinstance(value, float):
        v = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    elif isinstance(value, int):
        v = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    else:
        v = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=str(value))
    return Parameter(name=name, value=v)


def set_parameters(ros_graph, **values) -> list:
    request = SetParameters.Request(parameters=[_parameter(k, v) for k, v in values.items()])
    return ros_graph.call(SetParameters, "/mapper/set_parameters", request).results


def test_run_time_parameters_take_effect_and_the_rest_are_read_only(mapper, driver, ros_graph):
    reference = answered_burst(mapper, driver, SHORT_BURST)[-1]
    confident = [e.score for e in reference.elements if e.score >= 0.5]
    (result,) = set_parameters(ros_graph, score_threshold=0.5)
    assert result.successful, result.reason
    try:
        after = answered_burst(mapper, driver, SHORT_BURST)[-1]
        assert all(e.score >= 0.5 for e in after.elements)
        np.testing.assert_allclose([e.score for e in after.elements], confident, atol=1e-5)
    finally:
        set_parameters(ros_graph, score_threshold=0.0)
    for name, value in (("input_qos", "best_effort"), ("checkpoint", "/tmp/x.pt"),
                        ("rig", "rig.yaml"), ("cameras", "CAM_FRONT")):  # fmt: skip
        (result,) = set_parameters(ros_graph, **{name: value})
        assert not result.successful and "read-only" in result.reason, (name, result.reason)
    (result,) = set_parameters(ros_graph, min_cameras=7)
    assert not result.successful
    results = set_parameters(ros_graph, sync_slop=0.03, camera_timeout=2.0, diagnostics_period=0.3)
    assert all(r.successful for r in results), [r.reason for r in results]
    request = GetParameters.Request(names=["sync_slop", "camera_timeout", "input_qos"])
    values = ros_graph.call(GetParameters, "/mapper/get_parameters", request).values
    assert [values[0].double_value, values[1].double_value] == [0.03, 2.0]
    assert values[2].string_value == "auto"
    try:
        assert answered_burst(mapper, driver, SHORT_BURST)  # answered with the new tolerances
    finally:
        set_parameters(ros_graph, camera_timeout=CAMERA_TIMEOUT_S)
    log = mapper["log"].read_text()
    assert "parameter sync_slop is now 0.03" in log and "parameter diagnostics_period" in log


def test_a_best_effort_driver_is_matched_best_effort(mapper, driver, tmp_path):
    driver.stop()  # its publishers leave: the node re-reads the offers
    replacement = DriverProcess(tmp_path / "driver.log", reliability="best_effort")
    try:
        expected = {f"qos_image_{c}": "best_effort" for c in CAMERA_NAMES}
        wait_for_status(
            mapper, lambda s: all(values_of(s).get(k) == v for k, v in expected.items()), 60.0
        )
        wait_for_answer_since(mapper, time.time_ns(), 60.0)
    finally:
        replacement.stop()
    assert "qos_changes" in values_of(mapper["diagnostics"].messages[-1].status[0])
    assert mapper["process"].poll() is None
