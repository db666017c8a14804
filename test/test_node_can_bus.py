"""A converted official checkpoint in the mapper node: its ``can_bus`` input from TF.

The node runs the nano checkpoint converted from the shared reference fixture (random weights
in the official layout). The test publishes the ego pose (``odom -> base_link``) on ``/tf``
for two camera sets and checks that the node's answers are the Predictor's with the
``can_bus`` that ``EgoMotion`` computes from the same two poses, not with the fallback.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from maptr_msgs.msg import MapElementArray
from ros_harness import launched, wait_until
from test_extrinsics import tf
from test_node import (
    RELIABLE,
    CameraPublisher,
    counter,
    last_diagnostics,
    mapper_command,
    offline_elements,
    prime,
    stamp_of,
    synth_camera_sample,
)
from test_official import OFFICIAL, needs_fixture
from tf2_msgs.msg import TFMessage

from maptr_ros.camera.rig_calibration import nuscenes_rig
from maptr_ros.can_bus import EgoMotion
from maptr_ros.convert_official import convert
from maptr_ros.frames import matrix_to_quaternion
from maptr_ros.ros.ego_pose import fallback_can_bus
from maptr_ros.ros.messages import msg_to_elements

pytestmark = needs_fixture


def ego_pose(x: float, y: float, yaw_deg: float) -> np.ndarray:
    """``T_odom_from_base``: a pose on the ground plane."""
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = x, y
    return T


#: Two poses half a second apart: 2 m along a 30 degree heading, turning 3 degrees.
POSES = (ego_pose(100.0, 50.0, 30.0), ego_pose(101.732, 51.0, 33.0))
GAP_NS = 500_000_000
#: The pose of the priming sets, the span of their stamps, and the gap to the tested sets.
PRIMING_POSE = ego_pose(90.0, 40.0, 30.0)
PRIMING_SPAN_NS = 5_000_000_000
PRIMING_GAP_NS = 1_500_000_000
#: The node's synchroniser for sets published one by one: every set has all six cameras
#: (however long an answer takes), and a stamp may jump ahead of the previous set's.
SYNC_PARAMS = ["-p", "camera_timeout:=60.0", "-p", "min_cameras:=6", "-p", "max_stamp_skew:=60.0"]


@pytest.fixture(scope="module")
def camera_sample(tmp_path_factory: pytest.TempPathFactory) -> dict:
    return synth_camera_sample(tmp_path_factory.mktemp("synth") / "data")


@pytest.fixture(scope="module")
def converted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("converted") / "nano_official.pt"
    convert(OFFICIAL, out)
    return out


@pytest.fixture(scope="module")
def nano_node(ros_graph, converted: Path, tmp_path_factory) -> Iterator[dict]:
    log = tmp_path_factory.mktemp("nano_node") / "mapper.log"
    outputs = ros_graph.collect(MapElementArray, "/hd_map/elements", RELIABLE)
    diagnostics = ros_graph.collect(DiagnosticArray, "/diagnostics")
    # Sets are published one at a time, each after the answer to the one before: cameras
    # stay in the sets however long that takes, and the tested stamps may jump ahead.
    command = [*mapper_command(converted), *SYNC_PARAMS]
    with launched(command, log) as process:
        ros_graph.wait_for_subscriber("/CAM_BACK_RIGHT/image_raw", timeout=120.0)
        ros_graph.wait_for_subscriber("/tf", timeout=30.0)
        yield {"process": process, "outputs": outputs, "diagnostics": diagnostics, "log": log}


#: How close an element of the node's answer must be to one of the Predictor's: the two
#: processes may run different kernels (in the full suite the test process's Predictor
#: differed from the node's by up to 6 cm on these random weights, alone by 1e-14 m), while
#: the can_bus moves this network's elements by metres.
ALIKE_M = 0.2


def matched_share(a: list, b: list, tol_m: float = ALIKE_M) -> float:
    """The share of ``a``'s elements that have an element of their class in ``b`` within
    ``tol_m`` (max over points). Order-free and robust to a few swaps: random weights give
    scores so alike that the last bits of the arithmetic decide which elements make the top
    50."""
    assert len(a) == len(b)
    near = [
        any(
            y.class_id == x.class_id and float(np.abs(x.pts_bev - y.pts_bev).max()) < tol_m
            for y in b
        )
        for x in a
    ]
    return sum(near) / len(near)


def test_the_node_feeds_a_converted_model_the_can_bus_of_the_ego_pose_in_tf(
    ros_graph, nano_node, converted, camera_sample
):
    publisher = CameraPublisher(ros_graph, camera_sample, compressed=False).wait_matched()
    tf_pub = ros_graph.node.create_publisher(TFMessage, "/tf", RELIABLE)
    wait_until(lambda: tf_pub.get_subscription_count() > 0, 30.0, "the node's /tf listener")

    # Every pose goes out in one TFMessage before any image: a reliable sample that DDS must
    # repeat (a packet lost beside the large images) arrives only at the writer's next
    # heartbeat, seconds later, and holds back every later sample on /tf. Priming goes on
    # until a set found its pose, so the node has them all before the tested sets.
    priming_start = publisher.next_stamp()
    priming_end = priming_start + PRIMING_SPAN_NS
    # More than EgoMotion's max_gap_s (1 s) after any priming set: the node's motion starts over.
    first = priming_end + PRIMING_GAP_NS
    stamps = (first, first + GAP_NS)
    poses = [(priming_start, PRIMING_POSE), (priming_end, PRIMING_POSE)]
    poses += list(zip(stamps, POSES, strict=True))
    tf_pub.publish(TFMessage(transforms=[tf("odom", "base_link", T, t) for t, T in poses]))

    def pose_found() -> bool:
        assert publisher.next_stamp() <= priming_end, "the poses on /tf never reached the node"
        return last_diagnostics(nano_node, required=False).get("can_bus") == "tf odom -> base_link"

    prime(publisher, nano_node["outputs"], until=pose_found)
    processed_before = counter(nano_node, "sets_processed")
    fallbacks_before = int(last_diagnostics(nano_node)["can_bus_fallback"])
    motion, expected = EgoMotion(), []
    for stamp_ns, T in zip(stamps, POSES, strict=True):
        motion.update(stamp_ns * 1e-9, T, matrix_to_quaternion(T[:3, :3]))
        expected.append(motion.can_bus(first_frame=True))
    answers = []
    for stamp_ns in stamps:
        publisher.publish_set(stamp_ns)

        def answered(stamp_ns=stamp_ns):
            return [m for m in nano_node["outputs"].messages if stamp_of(m) == stamp_ns]

        wait_until(answered, 120.0, f"the answer to the set stamped {stamp_ns}")
        answers.append(answered()[0])

    wait_until(
        lambda: counter(nano_node, "sets_processed") >= processed_before + 2,
        60.0,
        "diagnostics after both",
    )
    values = last_diagnostics(nano_node)
    assert values["can_bus"] == "tf odom -> base_link"
    assert values["tracking"] == "tf odom -> base_link"  # the element tracker's ego motion
    assert int(values["can_bus_fallback"]) == fallbacks_before  # neither tested set fell back

    T_base_from_bev = nuscenes_rig().T_base_from_bev
    moving = offline_elements(converted, camera_sample, can_bus=expected[1])
    at_rest = offline_elements(converted, camera_sample, can_bus=fallback_can_bus())
    assert expected[1][13] != 0.0  # moving: a forward velocity
    print(f"moving vs at rest: {matched_share(moving, at_rest):.2f} of the elements alike")
    assert matched_share(moving, at_rest) < 0.5  # the can_bus changes this network's answer
    for answer, can_bus in zip(answers, expected, strict=True):
        assert len(answer.cameras) == 6, list(answer.cameras)
        got = msg_to_elements(answer, T_base_from_bev)
        share = matched_share(got, offline_elements(converted, camera_sample, can_bus=can_bus))
        print(f"node vs Predictor: {share:.2f} of the elements alike")
        assert share >= 0.9, share
