"""The mapper with a model of another rig than nuScenes', over DDS.

The driver (``ros_scripts/camera_driver.py --rig``, its own process) is the four-camera robot
of ``config/rigs/four_cam_robot.yaml``: raw 480x300 cameras on ``/cam_front/image_raw`` ...,
their ``CameraInfo``, the mountings on ``/tf_static`` under ``cam_front_optical_frame`` ...,
and no LiDAR frame at all. The node gets nothing but the checkpoint (an untrained ``small``
network for that rig, which records the rig and its BEV frame): it takes its cameras from
the model, the extrinsics from TF and the BEV frame from the checkpoint, and publishes what
the ``Predictor`` computes from the same images and geometry.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from diagnostic_msgs.msg import DiagnosticArray
from maptr_msgs.msg import MapElementArray
from ros_harness import launched, wait_until
from test_node import NODE_VS_PREDICTOR_M, RELIABLE, mapper_command
from test_node_driver import DriverProcess, values_of, wait_for_status

from maptr_ros.bench import camera_driver  # the driver's own images and intrinsics
from maptr_ros.camera.bev_frame import BASE_LINK_BEV
from maptr_ros.camera.rig_calibration import load_rig
from maptr_ros.checkpoint import model_payload, save_checkpoint
from maptr_ros.model import build_model, get_config
from maptr_ros.ros.messages import msg_to_elements
from maptr_ros.runtime.predictor import CameraView, Predictor

RIG_FILE = Path(__file__).resolve().parents[1] / "config" / "rigs" / "four_cam_robot.yaml"


@pytest.fixture(scope="module")
def robot_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained ``small`` network for the four-camera rig, recording the rig."""
    rig = load_rig(RIG_FILE)
    config = get_config("small").for_rig(rig.camera_names)
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("robot_checkpoint") / "robot.pt"
    return save_checkpoint(path, model_payload(build_model(config), config, rig.bev, rig))


@pytest.fixture(scope="module")
def robot_mapper(ros_graph, robot_checkpoint: Path, tmp_path_factory) -> Iterator[dict]:
    log = tmp_path_factory.mktemp("robot_node") / "mapper.log"
    outputs = ros_graph.collect(MapElementArray, "/hd_map/elements", RELIABLE)
    diagnostics = ros_graph.collect(DiagnosticArray, "/diagnostics")
    command = [*mapper_command(robot_checkpoint), "-p", "backend:=eager"]
    with launched(command, log) as process:
        ros_graph.wait_for_subscriber("/cam_rear/image_raw", timeout=120.0)
        yield {"process": process, "outputs": outputs, "diagnostics": diagnostics, "log": log}


def expected_elements(checkpoint: Path) -> list:
    """What the Predictor makes of the driver's images with the rig's geometry (BEV frame)."""
    predictor = Predictor(checkpoint, device="cpu", precision="fp32", backend="eager")
    rig = camera_driver.Rig(str(RIG_FILE))
    images = camera_driver.camera_images(rig)
    views = {}
    for camera in rig.cameras:
        width, height, k = rig.info(camera)
        T = predictor.rig.T_camera_from_bev(camera)
        views[camera] = CameraView(images[camera], k, T, (width, height))
    return predictor.predict(views, 0.0)


def test_a_four_camera_rig_over_dds_with_extrinsics_from_tf_publishes_maps(
    robot_mapper, robot_checkpoint, tmp_path
):
    driver = DriverProcess(tmp_path / "driver.log", args=["--rig", str(RIG_FILE)], unset=())
    try:
        cameras = ("cam_front", "cam_left", "cam_right", "cam_rear")
        expected = {f"extrinsics_{c}": f"tf {c}_optical_frame" for c in cameras}
        expected["extrinsics_BEV"] = "model base_link (0.00, 0.00, 1.84 m in base_link)"
        status = wait_for_status(
            robot_mapper,
            lambda s: all(values_of(s).get(k) == v for k, v in expected.items()),
            120.0,
        )
        assert values_of(status)["extrinsics_fallback"] == "0"  # every camera from TF

        def full() -> list[MapElementArray]:
            return [m for m in robot_mapper["outputs"].messages if tuple(m.cameras) == cameras]

        wait_until(full, 120.0, "an answer with the rig's four cameras")
    finally:
        driver.stop()
    answer = full()[-1]
    assert answer.header.frame_id == "base_link" and answer.elements
    got = msg_to_elements(answer, BASE_LINK_BEV.T_base_from_sensor)
    want = expected_elements(robot_checkpoint)
    assert len(got) == len(want)
    for a, b in zip(got, want, strict=True):
        assert a.class_id == b.class_id
        assert float(np.abs(a.pts_bev - b.pts_bev).max()) < NODE_VS_PREDICTOR_M
    log = robot_mapper["log"].read_text()
    assert "cameras cam_front, cam_left, cam_right, cam_rear" in log
    assert "checkpoint's rig, BEV frame base_link" in log
