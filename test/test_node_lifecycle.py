"""The mapper node's start-up errors, shutdown, its lifecycle transitions (a managed node,
driven through the standard ``lifecycle_msgs`` services), and compressed input, as a user
runs it."""

from __future__ import annotations

import gc
import shutil
import signal
import subprocess
import time
import weakref
from pathlib import Path

import cv2
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState
from maptr_msgs.msg import MapElementArray
from nuscenes_tiny import VERSION, write_dataset
from rclpy.lifecycle import TransitionCallbackReturn
from ros_harness import console_script, launched, wait_until
from sensor_msgs.msg import CompressedImage
from test_node import (
    RELIABLE,
    CameraPublisher,
    mapper_command,
    stamp_of,
    stream_until,
    synth_camera_sample,
)

from maptr_ros.camera.rig_calibration import default_calibration_path
from maptr_ros.data.image_cache import read_rgb
from maptr_ros.data.nuscenes import NuScenesReader

#: How long a transition may take: configure loads the model (the timeout only catches a
#: node that never answers; how long it takes depends on the machine's load).
TRANSITION_TIMEOUT_S = 300.0


@pytest.fixture(scope="module")
def checkpoint(small_checkpoint: Path) -> Path:
    return small_checkpoint


def run_mapper(*params: str, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    command = [console_script("mapper"), "--ros-args"]
    for param in params:
        command += ["-p", param]
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize(
    ("params", "message"),
    [
        (["checkpoint:=/nonexistent/model.pt"], "/nonexistent/model.pt"),
        (["calibration_file:=/nonexistent/rig.yaml"], "calibration file /nonexistent/rig.yaml"),
        (["input_type:=h264"], "input_type"),
    ],
)
def test_start_up_errors_are_one_clear_line(params, message, checkpoint, tmp_path):
    if not any(p.startswith("checkpoint") for p in params):
        params = [*params, f"checkpoint:={checkpoint}"]
    result = run_mapper(*params)
    assert result.returncode != 0
    assert "Traceback" not in result.stderr + result.stdout
    errors = [line for line in result.stderr.splitlines() if "error" in line.lower()]
    assert len(errors) == 1 and message in errors[0], result.stderr


def test_corrupt_checkpoint_is_a_clear_error(tmp_path):
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(b"not a checkpoint at all")
    result = run_mapper(f"checkpoint:={bad}")
    assert result.returncode != 0 and "Traceback" not in result.stderr
    assert str(bad) in result.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signals_shut_the_node_down_cleanly(ros_graph, checkpoint, tmp_path, sig):
    """SIGINT and SIGTERM end the node with a clean exit, not a hang or a traceback. How
    fast depends on the machine's load (0.7 to 1.7 s measured at a load of 9 on 2 cores);
    the wait's timeout only catches a node that waits on its worker or on DDS for good."""
    command = [console_script("mapper"), "--ros-args", "-p", f"checkpoint:={checkpoint}"]
    with launched(command, tmp_path / "mapper.log") as process:
        ros_graph.wait_for_subscriber("/CAM_BACK_RIGHT/image_raw", timeout=120.0)
        process.send_signal(sig)
        process.wait(timeout=120)
    assert process.returncode in (0, -sig, 128 + sig)
    assert "Traceback" not in (tmp_path / "mapper.log").read_text()


def test_autostart_node_is_active(ros_graph, checkpoint, tmp_path):
    """By default (``autostart``) the node configures and activates itself: what
    ``ros2 run maptr_ros mapper`` always did, now in the lifecycle state ``active``."""
    command = [console_script("mapper"), "--ros-args", "-p", f"checkpoint:={checkpoint}"]
    with launched(command, tmp_path / "mapper.log") as process:
        ros_graph.wait_for_subscriber("/CAM_FRONT/image_raw", timeout=120.0)
        assert lifecycle_state(ros_graph) == "active"
        assert process.poll() is None


def lifecycle_state(ros_graph) -> str:
    """The mapper's state, from its ``get_state`` service."""
    return ros_graph.call(GetState, "/mapper/get_state", GetState.Request()).current_state.label


def change_state(ros_graph, label: str) -> bool:
    """Ask the mapper for a transition (``configure``, ``activate``, ...) through its
    ``change_state`` service, as ``ros2 lifecycle set /mapper <label>`` does."""
    request = ChangeState.Request(transition=Transition(label=label))
    response = ros_graph.call(ChangeState, "/mapper/change_state", request, TRANSITION_TIMEOUT_S)
    return response.success


def available_transitions(ros_graph) -> set[str]:
    request = GetAvailableTransitions.Request()
    response = ros_graph.call(
        GetAvailableTransitions, "/mapper/get_available_transitions", request
    )
    return {t.transition.label for t in response.available_transitions}


class ManagedMapper:
    """What a test of the transitions watches: the maps and diagnostics the node publishes,
    the camera sets sent while it is not active, and when it was not."""

    def __init__(self, ros_graph, publisher: CameraPublisher, log: Path) -> None:
        self.graph, self.publisher, self.log = ros_graph, publisher, log
        self.image_pubs = list(publisher.image_pubs.values())
        self.outputs = ros_graph.collect(MapElementArray, "/hd_map/elements", RELIABLE)
        self.diagnostics = ros_graph.collect(DiagnosticArray, "/diagnostics")
        self.unanswered: list[int] = []  # stamps of sets sent while not active
        self.not_active: list[tuple[int, int]] = []  # (from, to) wall-clock ns
        self._since: int | None = 0

    def transition(self, label: str, state: str) -> None:
        """``label`` succeeds and leaves the node in ``state``; keeps the spans of time in
        which it was not active (from the answer of the transition that left ``active``
        to the request of the one that entered it)."""
        if state == "active" and self._since is not None:
            self.not_active.append((self._since, time.time_ns()))
            self._since = None
        assert change_state(self.graph, label), label
        if state != "active" and self._since is None:
            self._since = time.time_ns()
        assert lifecycle_state(self.graph) == state

    def send_sets(self) -> None:
        """A second of camera sets, none of which may be answered."""
        for _ in range(10):
            stamp = self.publisher.next_stamp()
            self.publisher.publish_set(stamp)
            self.unanswered.append(stamp)
            time.sleep(0.1)

    def answered(self, what: str) -> None:
        """Once subscribed, camera sets until one is answered."""
        pubs = self.image_pubs
        wait_until(lambda: all(p.get_subscription_count() > 0 for p in pubs), 60.0, what)
        start = self.publisher.next_stamp()
        outputs = self.outputs.messages
        stream_until(
            self.publisher, start, lambda: any(stamp_of(m) >= start for m in outputs), what
        )

    def unsubscribed(self, what: str) -> None:
        pubs = self.image_pubs
        wait_until(lambda: all(p.get_subscription_count() == 0 for p in pubs), 60.0, what)

    def model_loads(self) -> str:
        """``model_loads`` in the next diagnostics message."""
        since = len(self.diagnostics.messages)
        wait_until(lambda: len(self.diagnostics.messages) > since, 60.0, "diagnostics")
        status = self.diagnostics.messages[since].status[0]
        return {kv.key: kv.value for kv in status.values}["model_loads"]

    def published_while_not_active(self) -> list[str]:
        """Diagnostics stamped, and maps of sets sent, while the node was not active."""
        found = [
            f"diagnostics at {stamp_of(m)}"
            for m in self.diagnostics.messages
            if any(a < stamp_of(m) < b for a, b in self.not_active)
        ]
        unanswered = set(self.unanswered)
        found += [
            f"map of {stamp_of(m)}" for m in self.outputs.messages if stamp_of(m) in unanswered
        ]
        return found


def test_transitions_through_the_lifecycle_services(ros_graph, checkpoint, tmp_path):
    """configure, activate, deactivate, activate, cleanup, configure, activate, shutdown
    from another node over DDS: maps and diagnostics only while active, the model kept over
    deactivate (``model_loads`` stays 1), unloaded by cleanup (configure loads it again)."""
    publisher = CameraPublisher(ros_graph, synth_camera_sample(tmp_path / "synth"), False)
    log = tmp_path / "mapper.log"
    node = ManagedMapper(ros_graph, publisher, log)

    def elements_publishers() -> int:
        return ros_graph.node.count_publishers("/hd_map/elements")

    with launched([*mapper_command(checkpoint), "-p", "autostart:=false"], log) as process:
        wait_for_lifecycle_services(ros_graph)
        assert lifecycle_state(ros_graph) == "unconfigured"
        assert "configure" in available_transitions(ros_graph)
        assert elements_publishers() == 0
        assert "mapper configured" not in log.read_text()  # no model loaded yet

        node.transition("configure", "inactive")
        ros_graph.wait_for_publisher("/hd_map/elements", timeout=60.0)  # there, not publishing
        assert ros_graph.node.count_subscribers("/CAM_FRONT/image_raw") == 0
        node.send_sets()
        node.transition("activate", "active")
        node.answered("an answer once active")
        assert node.model_loads() == "1"

        node.transition("deactivate", "inactive")
        node.unsubscribed("the node to unsubscribe when deactivated")
        node.send_sets()
        node.transition("activate", "active")  # the model was kept: no second load
        node.answered("an answer after reactivation")
        assert node.model_loads() == "1"
        assert log.read_text().count("mapper configured") == 1

        node.transition("deactivate", "inactive")
        node.transition("cleanup", "unconfigured")
        assert "model unloaded" in log.read_text()
        node.unsubscribed("the node to unsubscribe when cleaned up")
        wait_until(lambda: elements_publishers() == 0, 60.0, "the publishers to go")
        node.send_sets()
        node.transition("configure", "inactive")  # cleanup unloaded it: loaded again
        node.transition("activate", "active")
        node.answered("an answer after cleanup and configure")
        assert node.model_loads() == "2"
        assert log.read_text().count("mapper configured") == 2

        assert change_state(ros_graph, "shutdown")
        process.wait(timeout=60)
        assert process.returncode == 0
    text = log.read_text()
    assert "Traceback" not in text and "mapper shut down" in text
    assert len(node.not_active) == 3 and node.diagnostics.messages
    assert node.published_while_not_active() == []


def wait_for_lifecycle_services(ros_graph) -> None:
    """Until the mapper's ``get_state`` service is in the graph (the node is up)."""
    wait_until(
        lambda: "/mapper/get_state" in dict(ros_graph.node.get_service_names_and_types()),
        120.0,
        "the lifecycle services",
    )


def test_configure_errors_leave_the_node_unconfigured(ros_graph, checkpoint, tmp_path):
    """A missing calibration file, a missing checkpoint, a calibration without a camera of
    the model: each is one error line and the node stays unconfigured and running; once the
    files are right, configure succeeds."""
    rig = tmp_path / "rig.yaml"
    model = tmp_path / "later" / "model.pt"
    log = tmp_path / "mapper.log"
    command = [
        *mapper_command(model), "-p", f"calibration_file:={rig}", "-p", "autostart:=false",
    ]  # fmt: skip
    full_rig = yaml.safe_load(default_calibration_path().read_text())
    no_back = {**full_rig, "cameras": dict(full_rig["cameras"])}
    del no_back["cameras"]["CAM_BACK"]

    def refused(cause: str) -> None:
        failures = log.read_text().count("configure failed")
        assert not change_state(ros_graph, "configure")
        assert lifecycle_state(ros_graph) == "unconfigured"
        assert process.poll() is None
        lines = [line for line in log.read_text().splitlines() if "configure failed" in line]
        assert len(lines) == failures + 1 and cause in lines[-1], lines
        assert "ERROR" in lines[-1]

    with launched(command, log) as process:
        wait_for_lifecycle_services(ros_graph)
        refused(str(rig))
        rig.write_text(yaml.safe_dump(no_back))
        refused(str(model))
        model.parent.mkdir()
        shutil.copy(checkpoint, model)
        refused("CAM_BACK")  # the rig is checked against the model's cameras
        rig.write_text(yaml.safe_dump(full_rig))
        assert change_state(ros_graph, "configure")
        assert lifecycle_state(ros_graph) == "inactive"
        assert change_state(ros_graph, "shutdown")
        process.wait(timeout=60)
        assert process.returncode == 0
    assert "Traceback" not in log.read_text()


def test_compressed_input_and_corrupt_jpeg(ros_graph, checkpoint, tmp_path):
    root = write_dataset(tmp_path / "tiny", num_samples=1, image_size=(640, 360))
    record = NuScenesReader(root, VERSION)[0]
    sample = {"record": record, "images": [read_rgb(p) for p in record.image_paths]}
    outputs = ros_graph.collect(MapElementArray, "/hd_map/elements", RELIABLE)
    diagnostics = ros_graph.collect(DiagnosticArray, "/diagnostics")
    command = [
        console_script("mapper"), "--ros-args", "-p", f"checkpoint:={checkpoint}",
        "-p", "input_type:=compressed", "-p", "input_qos:=reliable", "-p", "score_threshold:=0.0",
        "-p", "camera_timeout:=4.0", "-p", "diagnostics_period:=0.2",
    ]  # fmt: skip
    with launched(command, tmp_path / "mapper.log") as process:
        ros_graph.wait_for_subscriber("/CAM_FRONT/image_raw/compressed", timeout=120.0)
        publisher = CameraPublisher(ros_graph, sample, compressed=True)
        publisher.wait_matched()
        deadline = time.monotonic() + 60.0
        while not outputs.messages:
            assert time.monotonic() < deadline, "no answer to compressed camera sets"
            publisher.publish_set(publisher.next_stamp())
            time.sleep(0.3)
        _, jpeg = cv2.imencode(".jpg", sample["images"][0][..., ::-1])
        corrupt = CompressedImage(format="jpeg", data=jpeg.tobytes()[: len(jpeg) // 3])
        corrupt.header.stamp = publisher.image_msg(0, publisher.next_stamp()).header.stamp
        corrupt.header.frame_id = "CAM_FRONT"
        publisher.image_pubs["CAM_FRONT"].publish(corrupt)
        time.sleep(0.2)
        after = publisher.next_stamp()
        publisher.publish_set(after)
        # the set after the corrupt image is answered (matched by stamp: late answers to
        # the sets before may still come in); the timeouts only catch a hang
        wait_until(
            lambda: any(stamp_of(m) == after for m in outputs.messages), 60.0, "the next answer"
        )

        def corrupt_counted() -> bool:
            if not diagnostics.messages:
                return False
            values = {kv.key: kv.value for kv in diagnostics.messages[-1].status[0].values}
            return int(values.get("corrupt_image", 0)) >= 1

        wait_until(corrupt_counted, 60.0, "corrupt_image in diagnostics")
        answer = next(m for m in outputs.messages if stamp_of(m) == after)
        assert len(answer.elements) == 50
        assert process.poll() is None


def test_cleanup_lets_the_model_go(checkpoint):
    """After cleanup nothing holds the model any more (it would keep its memory, on a GPU
    gigabytes); deactivate keeps it. The node in this process, its transitions called
    directly."""
    import rclpy

    from maptr_ros.ros.node import MapperNode

    params = [f"checkpoint:={checkpoint}", "autostart:=false", "device:=cpu", "backend:=eager"]
    context = rclpy.Context()
    rclpy.init(args=["--ros-args", *(a for p in params for a in ("-p", p))], context=context)
    node = MapperNode(context=context)
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        model = weakref.ref(node.predictor)
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        gc.collect()
        assert model() is not None
        assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
        gc.collect()
        assert model() is None
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
