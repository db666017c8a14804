"""The mapper node on a real DDS graph, started through its console script.

One node per input type serves the tests of a module; each test publishes camera sets from
a small nuScenes-format sample and checks what the node publishes.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from maptr_msgs.msg import MapElementArray
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import console_script, launched, wait_until
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from visualization_msgs.msg import Marker, MarkerArray

from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES
from maptr_ros.camera.rig_calibration import nuscenes_rig
from maptr_ros.data.image_cache import read_rgb
from maptr_ros.data.nuscenes import NuScenesReader
from maptr_ros.ros.messages import msg_to_elements, ns_to_stamp
from maptr_ros.runtime.predictor import CameraView, Predictor

SET_PERIOD_NS = 83_333_333  # 12 Hz cameras
#: How close the node's element points must be to the test process's Predictor's, metres.
NODE_VS_PREDICTOR_M = 0.01
RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture(scope="module")
def checkpoint(small_checkpoint: Path) -> Path:
    return small_checkpoint


@pytest.fixture(scope="module")
def camera_sample(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One key frame of a synthetic scene (maptr-synth), images at 320x180."""
    return synth_camera_sample(tmp_path_factory.mktemp("synth") / "data")


def synth_camera_sample(root: Path) -> dict:
    """Write a one-second synthetic scene to ``root``; its first key frame and images."""
    from maptr_ros.data.synth import SynthConfig, generate_dataset

    config = SynthConfig(scenes=1, val_scenes=0, seed=3, image_scale=0.2, scene_seconds=1.0)
    generate_dataset(root, config, progress=False)
    record = NuScenesReader(root, config.version)[0]
    images = [read_rgb(p) for p in record.image_paths]
    return {"record": record, "images": images}


class CameraPublisher:
    """Publishes camera sets (CameraInfo + Image or CompressedImage) from the test process."""

    def __init__(self, graph, sample: dict, compressed: bool, scale: float = 1.0) -> None:
        self.graph, self.sample, self.compressed = graph, sample, compressed
        self.last_stamp = 1_500_000_000_000_000_000
        self.images = [
            im
            if scale == 1.0
            else cv2.resize(im, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            for im in sample["images"]
        ]
        self.cameras = sample["record"].camera_names
        msg_type = CompressedImage if compressed else Image
        suffix = "image_raw/compressed" if compressed else "image_raw"
        self.image_pubs = {
            c: graph.node.create_publisher(msg_type, f"/{c}/{suffix}", RELIABLE)
            for c in self.cameras
        }
        self.info_pubs = {
            c: graph.node.create_publisher(CameraInfo, f"/{c}/camera_info", RELIABLE)
            for c in self.cameras
        }

    def wait_matched(self, timeout: float = 20.0) -> CameraPublisher:
        """Block until the node subscribes to every publisher (else messages are lost)."""
        pubs = [*self.image_pubs.values(), *self.info_pubs.values()]
        wait_until(lambda: all(p.get_subscription_count() > 0 for p in pubs), timeout, "match")
        return self

    def image_msg(self, index: int, stamp_ns: int, frame_id: str | None = None):
        camera = self.cameras[index]
        rgb = self.images[index]
        if self.compressed:
            _, jpeg = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
            msg = CompressedImage(format="jpeg", data=jpeg.tobytes())
        else:
            h, w = rgb.shape[:2]
            msg = Image(height=h, width=w, encoding="rgb8", step=w * 3, data=rgb.tobytes())
        msg.header.stamp = ns_to_stamp(stamp_ns)
        msg.header.frame_id = camera if frame_id is None else frame_id
        return msg

    def info_msg(self, index: int, stamp_ns: int) -> CameraInfo:
        record = self.sample["record"]
        height, width = self.sample["images"][index].shape[:2]  # what the intrinsics describe
        info = CameraInfo(width=width, height=height)
        info.k = [float(v) for v in record.intrinsics[index].reshape(-1)]
        info.header.stamp = ns_to_stamp(stamp_ns)
        info.header.frame_id = self.cameras[index]
        return info

    def next_stamp(self) -> int:
        """A stamp one camera period after the last set published."""
        return self.last_stamp + SET_PERIOD_NS

    def publish_set(self, stamp_ns: int, skip: tuple[str, ...] = ()) -> None:
        self.last_stamp = max(self.last_stamp, stamp_ns)
        for i, camera in enumerate(self.cameras):
            if camera in skip:
                continue
            self.info_pubs[camera].publish(self.info_msg(i, stamp_ns))
            self.image_pubs[camera].publish(self.image_msg(i, stamp_ns))


def offline_elements(checkpoint: Path, sample: dict, cameras=None, can_bus=None) -> list:
    """What the Predictor returns for the sample with the node's default (nuScenes) rig."""
    predictor = Predictor(checkpoint, device="cpu", precision="fp32")
    rig = nuscenes_rig()
    record = sample["record"]
    use = set(cameras or record.camera_names)
    views = {
        c: CameraView(im, k, rig.T_camera_from_bev(c))
        for c, im, k in zip(record.camera_names, sample["images"], record.intrinsics, strict=True)
        if c in use
    }
    return predictor.predict(views, score_threshold=0.0, can_bus=can_bus)


def mapper_command(checkpoint: Path) -> list[str]:
    """The mapper as the node tests run it: fp32 on the CPU, every element, reliable input."""
    return [
        console_script("mapper"), "--ros-args", "-p", f"checkpoint:={checkpoint}",
        "-p", "score_threshold:=0.0", "-p", "device:=cpu", "-p", "precision:=fp32",
        "-p", "camera_timeout:=4.0", "-p", "diagnostics_period:=0.2",
        "-p", "input_qos:=reliable",
    ]  # fmt: skip


@pytest.fixture(scope="module")
def raw_node(ros_graph, checkpoint: Path, tmp_path_factory) -> Iterator[dict]:
    log = tmp_path_factory.mktemp("node") / "mapper.log"
    outputs = ros_graph.collect(MapElementArray, "/hd_map/elements", RELIABLE)
    markers = ros_graph.collect(MarkerArray, "/hd_map/markers", RELIABLE)
    diagnostics = ros_graph.collect(DiagnosticArray, "/diagnostics")
    with launched(mapper_command(checkpoint), log) as process:
        ros_graph.wait_for_subscriber("/CAM_BACK_RIGHT/image_raw", timeout=120.0)
        yield {
            "process": process, "outputs": outputs, "markers": markers,
            "diagnostics": diagnostics, "log": log,
        }  # fmt: skip


def prime(publisher: CameraPublisher, outputs, until=None) -> None:
    """Publish sets until the node answered one with all six cameras (and ``until()`` holds,
    if given), then let it drain.

    New DDS connections can hold their first large messages back for seconds (a set formed
    meanwhile lacks the held cameras); priming keeps that start-up delay out of a test.
    """
    stamp = publisher.next_stamp()
    deadline = time.monotonic() + 60.0
    while not (any(len(m.cameras) == 6 for m in outputs.messages) and (until is None or until())):
        assert time.monotonic() < deadline, "the node never answered a full camera set"
        publisher.publish_set(stamp)
        stamp += SET_PERIOD_NS
        time.sleep(0.25)
    count = -1  # drained: no new output for a second
    while count != len(outputs.messages):
        count = len(outputs.messages)
        time.sleep(1.0)


@pytest.fixture(scope="module")
def cameras(ros_graph, raw_node, camera_sample) -> CameraPublisher:
    """One set of camera publishers for the module, primed: the node has answered a set.

    New DDS connections can hold their first large messages back for seconds; priming
    keeps that start-up delay out of the tests' timing.
    """
    publisher = CameraPublisher(ros_graph, camera_sample, compressed=False).wait_matched()
    prime(publisher, raw_node["outputs"])
    return publisher


def last_diagnostics(node: dict, required: bool = True) -> dict[str, str]:
    """The key/values of the node's latest diagnostics; {} before any unless ``required``."""
    messages = node["diagnostics"].messages
    assert messages or not required, "no diagnostics received"
    return {kv.key: kv.value for kv in messages[-1].status[0].values} if messages else {}


def counter(node: dict, key: str) -> int:
    """A counter in the node's latest diagnostics (0 before any)."""
    return int(last_diagnostics(node, required=False).get(key, 0))


def stamp_of(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def wait_for_stamp(node: dict, stamp_ns: int, timeout: float = 30.0):
    """The node's output for the camera set stamped ``stamp_ns`` (late outputs of earlier
    sets may arrive in between, so outputs are matched by stamp, not counted)."""

    def found():
        return next((m for m in node["outputs"].messages if stamp_of(m) == stamp_ns), None)

    try:
        wait_until(lambda: found() is not None, timeout, f"the output stamped {stamp_ns}")
    except TimeoutError as exc:
        diagnostics = last_diagnostics(node, required=False)
        raise TimeoutError(f"{exc}; node diagnostics: {diagnostics}") from None
    return found()


def publish_full_set(publisher: CameraPublisher, node: dict, offset_ns: int = 0, tries: int = 3):
    """Publish one set and return the node's answer to it with all six cameras. On a loaded
    machine DDS can hold a camera's large messages back past the camera timeout, and that
    set is answered without it; such a set is published again at a new stamp (a warning)."""
    for attempt in range(tries):
        stamp_ns = publisher.next_stamp() + offset_ns
        publisher.publish_set(stamp_ns)
        received = wait_for_stamp(node, stamp_ns)
        if len(received.cameras) == len(publisher.cameras):
            return stamp_ns, received
        warnings.warn(
            f"try {attempt + 1}: the set stamped {stamp_ns} was answered with cameras "
            f"{list(received.cameras)} only; publishing again",
            stacklevel=2,
        )
    raise AssertionError(f"no set answered with all cameras in {tries} tries")


def test_node_publishes_what_the_predictor_returns(raw_node, cameras, camera_sample, checkpoint):
    publisher = cameras
    stamp_ns, received = publish_full_set(publisher, raw_node, offset_ns=123_456_789)
    assert (received.header.stamp.sec, received.header.stamp.nanosec) == divmod(stamp_ns, 10**9)
    assert received.header.frame_id == "base_link"
    assert list(received.cameras) == list(camera_sample["record"].camera_names)
    assert received.inference_ms > 0
    expected = offline_elements(checkpoint, camera_sample)
    got = msg_to_elements(received, nuscenes_rig().T_base_from_bev)
    assert len(got) == len(expected) == 50
    # The node's process and this one may run other kernels (1 or 2 threads differ by 1e-5 m
    # here; 3e-4 m seen once in a full suite, cause not traced): elements alike within a
    # centimetre, in any order (random weights give near-equal scores), where a wrong frame,
    # camera order or transform would put them metres off.
    for a in got:
        assert any(
            a.class_id == b.class_id
            and a.closed == b.closed
            and abs(a.score - b.score) < 1e-4
            and float(np.abs(a.pts_bev - b.pts_bev).max()) < NODE_VS_PREDICTOR_M
            for b in expected
        ), (a.class_id, a.score, a.pts_bev[:2])
    markers = raw_node["markers"].wait_for(1)[-1].markers
    assert markers[0].action == Marker.DELETEALL and len(markers) == 51
    wait_until(lambda: counter(raw_node, "sets_processed") >= 1, 60.0, "diagnostics")
    values = last_diagnostics(raw_node)
    assert "inference_ms_p50" in values and "end_to_end_ms_p99" in values
    # the node's own CPU time per set: decoding six images and building the messages
    assert 0.0 < float(values["node_cpu_ms_p50"]) <= float(values["node_cpu_ms_p99"])
    # of which on the latency path: the completing image's callback and the worker's part
    assert 0.0 < float(values["node_path_cpu_ms_p50"]) <= float(values["node_cpu_ms_p50"])
    # no TF in this graph: the nuScenes rig, said once per frame in the log and shown in
    # the diagnostics (the images carry the rig's own names, which TF does not have)
    assert values["extrinsics_CAM_FRONT"] == "nuScenes rig (fallback)"
    # the BEV frame is the checkpoint's (nuScenes' LIDAR_TOP: it records none), never TF's
    assert values["extrinsics_BEV"] == "model LIDAR_TOP (0.94, 0.00, 1.84 m in base_link)"
    assert int(values["extrinsics_fallback"]) > 0
    assert raw_node["diagnostics"].messages[-1].status[0].level == DiagnosticStatus.WARN
    log = raw_node["log"].read_text()
    assert log.count("using the nuScenes rig's CAM_FRONT mounting") == 1


def test_elements_keep_their_ids_from_set_to_set(raw_node, cameras):
    """The same images twice: every element keeps its id. This graph has no TF, so the
    tracker runs without ego-motion compensation, which the node says once and counts."""
    publisher = cameras
    T = nuscenes_rig().T_base_from_bev
    answers: list[MapElementArray] = []
    full = len(publisher.cameras)
    # two answers in a row with every camera (on a loaded machine DDS can hold a camera back
    # past the timeout: a set without it is another map, and the tracker follows it)
    for _ in range(6):
        stamp_ns = publisher.next_stamp()
        publisher.publish_set(stamp_ns)
        answers.append(wait_for_stamp(raw_node, stamp_ns))
        if len(answers) >= 2 and all(len(m.cameras) == full for m in answers[-2:]):
            break
    sets = answers[-2:]
    assert all(len(m.cameras) == full for m in sets), "no two full answers in a row"
    first, second = ({e.id: e for e in msg.elements} for msg in sets)
    assert 0 not in first and len(first) == len(sets[0].elements) == 50  # unique, all given
    assert set(second) == set(first)
    for element_id, element in second.items():
        # near-equal elements of an untrained model may trade ids; never for another place
        before = first[element_id]
        assert before.class_id == element.class_id
        a, b = (msg_to_elements(_one(m), T)[0].pts_bev for m in (before, element))
        assert np.abs(a - b).max() < NODE_VS_PREDICTOR_M
    wait_until(lambda: counter(raw_node, "tracking_no_tf") >= 2, 60.0, "tracking diagnostics")
    values = last_diagnostics(raw_node)
    assert values["tracking"] == "no ego-motion compensation (no TF)"
    assert int(values["tracking_ids_issued"]) >= 50
    log = raw_node["log"].read_text()
    assert log.count("element tracking without ego-motion compensation") == 1


def _one(element) -> MapElementArray:
    """A ``MapElementArray`` of one element (for ``msg_to_elements``)."""
    msg = MapElementArray()
    msg.elements = [element]
    return msg


def publish_stream(
    publisher: CameraPublisher, start_ns: int, seconds: float, rate_hz: float, skip=()
) -> int:
    """Camera sets at ``rate_hz`` for ``seconds`` (wall clock); returns the next stamp."""
    period = 1.0 / rate_hz
    stamp_ns = start_ns
    deadline = time.monotonic() + seconds
    next_time = time.monotonic()
    while time.monotonic() < deadline:
        publisher.publish_set(stamp_ns, skip)
        stamp_ns += int(period * 1e9)
        next_time += period
        time.sleep(max(0.0, next_time - time.monotonic()))
    return stamp_ns


def stream_until(
    publisher: CameraPublisher, start_ns: int, done, what: str, skip=(), timeout: float = 120.0
) -> int:
    """Camera sets at 12 Hz until ``done()`` holds; returns the next stamp. The timeout
    only catches a node that never gets there: how long it takes depends on the load."""
    period = 1.0 / 12.0
    stamp_ns = start_ns
    deadline = time.monotonic() + timeout
    next_time = time.monotonic()
    while not done():
        assert time.monotonic() < deadline, f"timed out after {timeout:.0f} s waiting for {what}"
        publisher.publish_set(stamp_ns, skip)
        stamp_ns += int(period * 1e9)
        next_time += period
        time.sleep(max(0.0, next_time - time.monotonic()))
    return stamp_ns


def _bad_inputs(publisher):
    """``(send, counter)`` pairs: each ``send(stamp)`` publishes one bad message about the
    camera set of ``stamp``, which the node counts under ``counter``."""

    def bad_encoding(stamp):
        msg = publisher.image_msg(0, stamp + 1000)
        msg.encoding = "yuv422"
        publisher.image_pubs["CAM_FRONT"].publish(msg)

    def bad_step(stamp):
        msg = publisher.image_msg(1, stamp + 1000)
        msg.step = msg.step + 16  # claims padding the data does not have
        publisher.image_pubs["CAM_FRONT_RIGHT"].publish(msg)

    def zero_camera_info(stamp):
        info = publisher.info_msg(2, stamp)
        info.k = [0.0] * 9
        publisher.info_pubs["CAM_FRONT_LEFT"].publish(info)

    def nan_camera_info(stamp):
        info = publisher.info_msg(3, stamp)
        info.k = [float("nan")] * 9
        publisher.info_pubs["CAM_BACK"].publish(info)

    def stamp_backwards(stamp):
        publisher.image_pubs["CAM_FRONT"].publish(publisher.image_msg(0, stamp - 10**9))

    def stamp_far_away(stamp):
        publisher.image_pubs["CAM_BACK"].publish(publisher.image_msg(3, stamp + 100 * 10**9))

    def wrong_size(stamp):
        msg = publisher.image_msg(5, stamp + 1000)
        h, w = 100, 300  # not the aspect of its CameraInfo
        msg.height, msg.width, msg.step = h, w, w * 3
        msg.data = bytes(h * w * 3)
        publisher.image_pubs["CAM_BACK_RIGHT"].publish(msg)

    return [
        (bad_encoding, "bad_encoding"), (bad_step, "bad_size"),
        (zero_camera_info, "bad_camera_info"), (nan_camera_info, "bad_camera_info"),
        (stamp_backwards, "stamp_backwards"),
        (stamp_far_away, "stamp_skew"), (wrong_size, "bad_size"),
    ]  # fmt: skip


def test_bad_input_is_dropped_counted_and_the_node_keeps_running(raw_node, cameras):
    publisher = cameras
    stamp = publisher.next_stamp()
    cases = _bad_inputs(publisher)
    wait_until(lambda: bool(raw_node["diagnostics"].messages), 10.0, "diagnostics")
    before = {kind: counter(raw_node, kind) for _, kind in cases}
    # A warm-up set: after a pause longer than the camera timeout the first set may be
    # formed before every camera's new frame is in (the rule for silent cameras).
    publisher.publish_set(stamp)
    wait_for_stamp(raw_node, stamp)
    stamp += SET_PERIOD_NS
    first_stamp = stamp
    publisher.publish_set(stamp)
    wait_for_stamp(raw_node, stamp)
    for send_bad, _ in cases:
        send_bad(stamp)
        time.sleep(0.1)
        stamp += SET_PERIOD_NS
        publisher.publish_set(stamp)
        wait_for_stamp(raw_node, stamp)
    assert raw_node["process"].poll() is None, "the node died"
    expected = {}
    for _, kind in cases:
        expected[kind] = expected.get(kind, 0) + 1
    # each rejection is counted when its message is handled; the diagnostics say so a
    # period or more later, however loaded the machine (the timeout only catches a hang)
    wait_until(
        lambda: all(counter(raw_node, kind) - before[kind] >= n for kind, n in expected.items()),
        60.0,
        f"the rejections {expected} in the diagnostics",
    )
    answered = [m for m in raw_node["outputs"].messages if stamp_of(m) >= first_stamp]
    stamps = [stamp_of(m) for m in answered]
    assert stamps == [first_stamp + i * SET_PERIOD_NS for i in range(len(cases) + 1)]
    # Every good set is answered; which cameras made it depends on delivery (a camera whose
    # frame comes late after a pause longer than the timeout is left out of that set).
    assert all(set(m.cameras) <= set(CAMERA_NAMES) and m.cameras for m in answered)
    log = raw_node["log"].read_text()
    assert "Traceback" not in log
    assert "unsupported encoding 'yuv422'" in log


def test_silent_camera_is_left_out_then_rejoins(raw_node, cameras):
    """Sets go on without a camera silent for longer than the camera timeout (4 s) and take
    it back with its next frame. Matched by stamp, not counted: how many sets the node
    answers meanwhile depends on the machine's load."""
    publisher = cameras
    outputs = raw_node["outputs"].messages

    def answered(first_ns: int, cameras: int):
        return lambda: any(stamp_of(m) >= first_ns and len(m.cameras) == cameras for m in outputs)

    start = publisher.next_stamp()
    silent = stream_until(publisher, start, answered(start, 6), "a set of all six cameras")
    back = stream_until(
        publisher, silent, answered(silent, 5), "a set without CAM_BACK", skip=("CAM_BACK",)
    )
    stream_until(publisher, back, answered(back, 6), "CAM_BACK back in the sets")
    # CAM_BACK sent nothing stamped in [silent, back): no answer to those stamps has it
    quiet = [m for m in list(outputs) if silent <= stamp_of(m) < back]
    assert quiet and all("CAM_BACK" not in m.cameras for m in quiet)
    assert any(len(m.cameras) == 5 for m in quiet)
    assert raw_node["process"].poll() is None


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def test_flood_drops_old_sets_and_keeps_latency_and_memory_bounded(raw_node, cameras):
    """Sets at 30 Hz, faster than the node answers them on a small machine. Whether it
    drops any depends on the machine (``test_camera_health`` drops sets deterministically
    through the mailbox, and ``maptr-bench --node`` reports the node's figures); what holds
    on any machine: the node's books balance, it never holds more than the set in progress
    and one waiting, it never answers a set twice or an older one after a newer, and its
    memory does not grow with the flood."""
    publisher = cameras
    pid = raw_node["process"].pid
    first = publisher.next_stamp()
    stamp = publish_stream(publisher, first, 1.5, 30.0)
    rss_start = _rss_mb(pid)
    formed_start = counter(raw_node, "sets_formed")
    errors_start = counter(raw_node, "inference_errors")
    reports_start = len(raw_node["diagnostics"].messages)
    publish_stream(publisher, stamp, 4.0, 30.0)  # several times what the node can do
    rss_end = _rss_mb(pid)
    # drained: the node reports nothing in flight (the timeout only catches a hang)
    wait_until(
        lambda: (
            counter(raw_node, "sets_formed") > formed_start
            and counter(raw_node, "sets_in_flight") == 0
        ),
        120.0,
        "the node to form the flood's sets and finish them",
    )
    values = last_diagnostics(raw_node)
    # nothing silently lost: one diagnostics message accounts for every set formed, the one
    # in progress and the one waiting included (the node counts them under one lock)
    formed, processed = int(values["sets_formed"]), int(values["sets_processed"])
    dropped, failed = int(values["sets_dropped"]), int(values["inference_errors"])
    assert formed == processed + dropped + failed + int(values["sets_in_flight"])
    assert values["accounting"].startswith("sets_formed = sets_processed + sets_dropped")
    assert failed == errors_start
    print(f"flood: {formed - formed_start} sets formed, {dropped} dropped in all")

    # the newest set wins: answers come in stamp order, each set at most once
    def flood_stamps() -> list[int]:
        return [stamp_of(m) for m in list(raw_node["outputs"].messages) if stamp_of(m) >= first]

    wait_until(lambda: bool(flood_stamps()), 60.0, "an answer to the flood")
    stamps = flood_stamps()
    assert stamps == sorted(set(stamps)), stamps
    assert rss_end - rss_start < 100.0, (rss_start, rss_end)
    # one set may wait for the one in progress: never a growing queue (the node's own
    # count; its latency under a flood depends on the machine's load, not on the node)
    in_flight = [
        int(kv.value)
        for m in list(raw_node["diagnostics"].messages)[reports_start:]
        for kv in m.status[0].values
        if kv.key == "sets_in_flight"
    ]
    assert in_flight and max(in_flight) <= 2
    assert raw_node["process"].poll() is None
