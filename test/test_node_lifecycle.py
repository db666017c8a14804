"""The mapper node's start-up errors, shutdown, and compressed input, as a user runs it."""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import cv2
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from maptr_msgs.msg import MapElementArray
from nuscenes_tiny import VERSION, write_dataset
from ros_harness import console_script, launched, wait_until
from sensor_msgs.msg import CompressedImage
from test_node import RELIABLE, CameraPublisher, stamp_of

from maptr_ros.data.image_cache import read_rgb
from maptr_ros.data.nuscenes import NuScenesReader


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
