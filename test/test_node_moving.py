"""The mapper on a moving vehicle: with ``output_frame:=odom`` the map stays where the world is.

The driver (``ros_scripts/camera_driver.py --tf-rate 50 --delay 0.15``, its own process) is a
vehicle: ``odom -> base_link`` on ``/tf`` at 50 Hz, its images stamped at capture and
delivered 150 ms late, the same images in every set. The network sees the same images and
the same camera geometry in every set, so its map is fixed relative to the vehicle, and the
node publishes it in ``odom``. Placed with the pose at the images' stamp, every answer taken
back to ``base_link`` through the driver's own pose at that stamp is the map the node gave at
rest; placed with the newest pose, it would lie ahead by the speed times the delay and the
node's latency (1.5 m or more at 10 m/s), whatever the machine's load.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from maptr_msgs.msg import MapElementArray
from ros_harness import launched, wait_until
from test_node import RELIABLE, mapper_command, stamp_of
from test_node_driver import DriverProcess, full_outputs, values_of, wait_for_status

from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES

SPEED_M_S = 10.0
DELAY_S = 0.15
#: How far an answer may lie from where the map at rest says the world is, metres.
WORLD_M = 0.2
#: Answers on the move compared, stamped this long after the drive began (past the kink of
#: the pose between two 50 Hz samples).
MOVING_AFTER_NS = 100_000_000
MOVING_ANSWERS = 3


@pytest.fixture(scope="module")
def odom_mapper(ros_graph, small_checkpoint: Path, tmp_path_factory) -> Iterator[dict]:
    """``mapper`` publishing in ``odom``, extrinsics from TF. Its ``tf_timeout`` only catches
    a hang: a set waits for the TF of its stamp however loaded the machine is."""
    log = tmp_path_factory.mktemp("moving_node") / "mapper.log"
    outputs = ros_graph.collect(MapElementArray, "/hd_map/elements", RELIABLE)
    diagnostics = ros_graph.collect(DiagnosticArray, "/diagnostics")
    command = [
        *mapper_command(small_checkpoint), "-p", "output_frame:=odom",
        "-p", "tf_timeout:=10.0",
    ]  # fmt: skip
    with launched(command, log) as process:
        ros_graph.wait_for_subscriber("/CAM_BACK_RIGHT/image_raw", timeout=120.0)
        yield {"process": process, "outputs": outputs, "diagnostics": diagnostics, "log": log}


def in_base_link(msg: MapElementArray, x_m: float) -> list[tuple[int, np.ndarray]]:
    """An answer's elements in ``base_link``, the vehicle being at ``x_m`` on odom's x axis."""
    return [
        (e.class_id, np.array([[p.x - x_m, p.y, p.z] for p in e.points])) for e in msg.elements
    ]


def farthest_from(got: list, reference: list) -> float:
    """The largest distance (max over points) from an element of ``got`` to the nearest
    element of its class in ``reference``."""
    worst = 0.0
    for class_id, pts in got:
        errors = [
            float(np.abs(p - pts).max())
            for c, p in reference
            if c == class_id and p.shape == pts.shape
        ]
        worst = max(worst, min(errors, default=np.inf))
    return worst


def test_on_a_moving_vehicle_the_odom_map_stays_where_the_world_is(odom_mapper, tmp_path):
    driver = DriverProcess(
        tmp_path / "driver.log", args=["--tf-rate", "50", "--delay", str(DELAY_S)], unset=()
    )
    try:
        expected = {f"extrinsics_{c}": f"tf {c.lower()}_optical_frame" for c in CAMERA_NAMES}
        expected["extrinsics_BEV"] = "model LIDAR_TOP (0.94, 0.00, 1.84 m in base_link)"
        wait_for_status(
            odom_mapper,
            lambda s: all(values_of(s).get(k) == v for k, v in expected.items()),
            120.0,
        )
        wait_until(lambda: full_outputs(odom_mapper), 120.0, "an answer at rest")
        assert driver.command("pause") == "ok pause"
        at_rest = full_outputs(odom_mapper)[-1]
        _, _, t0_ns, x0_m = driver.command(f"drive {SPEED_M_S}").split()
        t0, x0 = int(t0_ns), float(x0_m)
        assert x0 == 0.0 and stamp_of(at_rest) < t0  # at rest at the origin until t0
        assert driver.command("stream") == "ok stream"
        first = t0 + MOVING_AFTER_NS
        wait_until(
            lambda: len(full_outputs(odom_mapper, first)) >= MOVING_ANSWERS,
            180.0,
            f"{MOVING_ANSWERS} answers on the move",
        )
        driver.command("pause")
    finally:
        driver.stop()

    def x_at(stamp_ns: int) -> float:
        return x0 + SPEED_M_S * max(0, stamp_ns - t0) * 1e-9

    reference = in_base_link(at_rest, x_at(stamp_of(at_rest)))
    assert len(reference) == 50 and at_rest.header.frame_id == "odom"
    moving = full_outputs(odom_mapper, first)
    assert x_at(stamp_of(moving[-1])) - x_at(stamp_of(moving[0])) > 0.5  # answers metres apart
    for answer in moving:
        got = in_base_link(answer, x_at(stamp_of(answer)))
        assert answer.header.frame_id == "odom" and len(got) == 50
        worst = farthest_from(got, reference)
        print(f"at x = {x_at(stamp_of(answer)):.2f} m: {worst:.3f} m from the world")
        assert worst < WORLD_M, (stamp_of(answer) - t0, worst)
    values = values_of(odom_mapper["diagnostics"].messages[-1].status[0])
    assert "tf_newest_fallback" in values and "output_frame_unavailable" in values
    assert "Traceback" not in odom_mapper["log"].read_text()
