"""The mapper node on a real DDS graph, started through its console script.

One node per input type serves the tests of a module; each test publishes camera sets from
a small nuScenes-format sample and checks what the node publishes.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from diagnostic_msgs.msg import DiagnosticArray
from maptr_msgs.msg import MapElementArray
from nuscenes_tiny import VERSION, write_dataset
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import console_script, launched, wait_until
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from visualization_msgs.msg import Marker, MarkerArray

from maptr_ros.calibration import nuscenes_rig
from maptr_ros.data.image_cache import read_rgb
from maptr_ros.data.nuscenes import NuScenesReader
from maptr_ros.model import build_model, get_config
from maptr_ros.predictor import Predictor
from maptr_ros.ros.messages import msg_to_elements, ns_to_stamp
from maptr_ros.training.checkpoint import model_payload, save_checkpoint

IMAGE_SIZE = (480, 270)
SET_PERIOD_NS = 83_333_333  # 12 Hz cameras
RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    config = get_config("small")
    path = tmp_path_factory.mktemp("ckpt") / "small.pt"
    save_checkpoint(path, model_payload(build_model(config), config))
    return path


@pytest.fixture(scope="module")
def camera_sample(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = write_dataset(tmp_path_factory.mktemp("tiny"), num_samples=1, image_size=IMAGE_SIZE)
    record = NuScenesReader(root, VERSION)[0]
    images = [read_rgb(p) for p in record.image_paths]
    return {"record": record, "images": images}


class CameraPublisher:
    """Publishes camera sets (CameraInfo + Image or CompressedImage) from the test process."""

    def __init__(self, graph, sample: dict, compressed: bool) -> None:
        self.graph, self.sample, self.compressed = graph, sample, compressed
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

    def image_msg(self, index: int, stamp_ns: int, frame_id: str | None = None):
        camera = self.cameras[index]
        rgb = self.sample["images"][index]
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
        info = CameraInfo(width=IMAGE_SIZE[0], height=IMAGE_SIZE[1])
        info.k = [float(v) for v in record.intrinsics[index].reshape(-1)]
        info.header.stamp = ns_to_stamp(stamp_ns)
        info.header.frame_id = self.cameras[index]
        return info

    def publish_set(self, stamp_ns: int, skip: tuple[str, ...] = ()) -> None:
        for i, camera in enumerate(self.cameras):
            if camera in skip:
                continue
            self.info_pubs[camera].publish(self.info_msg(i, stamp_ns))
            self.image_pubs[camera].publish(self.image_msg(i, stamp_ns))


def offline_elements(checkpoint: Path, sample: dict, cameras=None) -> list:
    """What the Predictor returns for the sample with the node's default (nuScenes) rig."""
    predictor = Predictor(checkpoint, device="cpu", precision="fp32")
    rig = nuscenes_rig()
    record = sample["record"]
    use = set(cameras or record.camera_names)
    images = [
        im if c in use else None
        for c, im in zip(record.camera_names, sample["images"], strict=True)
    ]
    extrinsics = [rig.T_camera_from_bev(c) for c in record.camera_names]
    return predictor.predict(images, list(record.intrinsics), extrinsics, score_threshold=0.0)


@pytest.fixture(scope="module")
def raw_node(ros_graph, checkpoint: Path, tmp_path_factory) -> Iterator[dict]:
    log = tmp_path_factory.mktemp("node") / "mapper.log"
    outputs = ros_graph.collect(MapElementArray, "/hd_map/elements", RELIABLE)
    markers = ros_graph.collect(MarkerArray, "/hd_map/markers", RELIABLE)
    diagnostics = ros_graph.collect(DiagnosticArray, "/diagnostics")
    command = [
        console_script("mapper"), "--ros-args", "-p", f"checkpoint:={checkpoint}",
        "-p", "score_threshold:=0.0", "-p", "device:=cpu", "-p", "precision:=fp32",
        "-p", "camera_timeout:=0.4", "-p", "diagnostics_period:=0.2",
        "-p", "input_qos:=reliable",
    ]  # fmt: skip
    with launched(command, log) as process:
        ros_graph.wait_for_subscriber("/CAM_BACK_RIGHT/image_raw", timeout=120.0)
        yield {
            "process": process, "outputs": outputs, "markers": markers,
            "diagnostics": diagnostics, "log": log,
        }  # fmt: skip


def last_diagnostics(node: dict) -> dict[str, str]:
    messages = node["diagnostics"].messages
    assert messages, "no diagnostics received"
    return {kv.key: kv.value for kv in messages[-1].status[0].values}


def counter(node: dict, key: str) -> int:
    return int(last_diagnostics(node).get(key, 0))


def wait_outputs(node: dict, count: int, timeout: float = 30.0) -> list:
    return node["outputs"].wait_for(count, timeout=timeout)


def test_node_publishes_what_the_predictor_returns(ros_graph, raw_node, camera_sample, checkpoint):
    publisher = CameraPublisher(ros_graph, camera_sample, compressed=False)
    time.sleep(0.5)
    before = len(raw_node["outputs"].messages)
    stamp_ns = 1_600_000_000_123_456_789
    publisher.publish_set(stamp_ns)
    received = wait_outputs(raw_node, before + 1)[before]
    assert (received.header.stamp.sec, received.header.stamp.nanosec) == divmod(stamp_ns, 10**9)
    assert received.header.frame_id == "base_link"
    assert list(received.cameras) == list(camera_sample["record"].camera_names)
    assert received.inference_ms > 0
    expected = offline_elements(checkpoint, camera_sample)
    got = msg_to_elements(received, nuscenes_rig().T_base_from_bev)
    assert len(got) == len(expected) == 50
    for a, b in zip(got, expected, strict=True):
        assert a.class_id == b.class_id and a.closed == b.closed
        assert a.score == pytest.approx(b.score, abs=1e-6)
        np.testing.assert_allclose(a.pts_bev, b.pts_bev, atol=1e-4)
    markers = raw_node["markers"].wait_for(1)[-1].markers
    assert markers[0].action == Marker.DELETEALL and len(markers) == 51
    wait_until(lambda: counter(raw_node, "sets_processed") >= 1, 10.0, "diagnostics")
    values = last_diagnostics(raw_node)
    assert "inference_ms_p50" in values and "end_to_end_ms_p99" in values
