"""Element ids and ``/hd_map/local_map`` over DDS, on the moving vehicle of the driver.

The driver (``ros_scripts/camera_driver.py --tf-rate 50``, its own process) publishes
``odom -> base_link`` and the same images in every set. At rest, every set's elements are
the same: each keeps its id from set to set, and the local map (in ``odom``) holds the
tracked elements, no more than ``local_map_max_elements``. Driving off at 20 m/s, the map
the network sees travels with the vehicle; what the local map holds stays within
``local_map_radius`` of the vehicle at each map's stamp and within the count, however many
tracks the drive makes.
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

SPEED_M_S = 20.0
RADIUS_M = 40.0
MAX_ELEMENTS = 30
#: The tracker's rules of this node (the published-tracks profile of docs/node.md).
RULES = {
    "tracking_birth_hits": "2", "tracking_death_misses": "3", "tracking_hold_misses": "2",
    "tracking_smoothing": "0.3", "tracking_publish_tentative": "false",
}  # fmt: skip


@pytest.fixture(scope="module")
def local_mapper(ros_graph, small_checkpoint: Path, tmp_path_factory) -> Iterator[dict]:
    """``mapper`` with ``local_map:=true``, tracking in ``odom`` (TF from the driver)."""
    log = tmp_path_factory.mktemp("local_map_node") / "mapper.log"
    outputs = ros_graph.collect(MapElementArray, "/hd_map/elements", RELIABLE)
    local = ros_graph.collect(MapElementArray, "/hd_map/local_map", RELIABLE)
    diagnostics = ros_graph.collect(DiagnosticArray, "/diagnostics")
    command = [
        *mapper_command(small_checkpoint),
        "-p", "tf_timeout:=10.0", "-p", "local_map:=true",
        "-p", f"local_map_radius:={RADIUS_M}", "-p", f"local_map_max_elements:={MAX_ELEMENTS}",
    ]  # fmt: skip
    for name, value in RULES.items():
        command += ["-p", f"{name}:={value}"]
    with launched(command, log) as process:
        ros_graph.wait_for_subscriber("/CAM_BACK_RIGHT/image_raw", timeout=120.0)
        yield {
            "process": process,
            "outputs": outputs,
            "local": local,
            "diagnostics": diagnostics,
            "log": log,
        }


def local_maps(mapper: dict, first: int = 0) -> list[MapElementArray]:
    """The local maps stamped at or after ``first``."""
    return [m for m in list(mapper["local"].messages) if stamp_of(m) >= first]


def test_ids_hold_at_rest_and_the_local_map_stays_bounded_on_the_move(local_mapper, tmp_path):
    driver = DriverProcess(tmp_path / "driver.log", args=["--tf-rate", "50"], unset=())
    try:
        wait_for_status(
            local_mapper, lambda s: values_of(s).get("tracking") == "tf odom -> base_link", 120.0
        )
        wait_until(lambda: len(full_outputs(local_mapper)) >= 3, 120.0, "three answers at rest")
        assert driver.command("pause") == "ok pause"
        wait_until(lambda: local_maps(local_mapper), 60.0, "a local map")
        at_rest = full_outputs(local_mapper)[-2:]
        rest_map = local_maps(local_mapper)[-1]
        _, _, t0_ns, x0_m = driver.command(f"drive {SPEED_M_S}").split()
        t0, x0 = int(t0_ns), float(x0_m)
        assert driver.command("stream") == "ok stream"
        past_radius = t0 + int((RADIUS_M + 45.0) / SPEED_M_S * 1e9)  # the window's far corner
        wait_until(
            lambda: len(local_maps(local_mapper, past_radius)) >= 2,
            240.0,
            "local maps past the radius",
        )
        driver.command("pause")
    finally:
        driver.stop()

    # at rest: the same 50 elements, each with the same id (none 0) in both sets
    ids = [[e.id for e in m.elements] for m in at_rest]
    assert len(set(ids[0])) == len(ids[0]) == 50 and 0 not in ids[0]
    assert set(ids[1]) == set(ids[0])
    for a, b in zip(*(sorted(m.elements, key=lambda e: e.id) for m in at_rest), strict=True):
        assert a.class_id == b.class_id
    # the local map at rest: tracked elements, in odom, the nearest MAX_ELEMENTS of them
    assert rest_map.header.frame_id == "odom"
    assert 0 < len(rest_map.elements) <= MAX_ELEMENTS
    assert {e.id for e in rest_map.elements} <= set(ids[0])

    def x_at(stamp_ns: int) -> float:
        return x0 + SPEED_M_S * max(0, stamp_ns - t0) * 1e-9

    for msg in local_maps(local_mapper):
        assert msg.header.frame_id == "odom" and len(msg.elements) <= MAX_ELEMENTS
        ego = np.array([x_at(stamp_of(msg)), 0.0])
        for e in msg.elements:
            pts = np.array([[p.x, p.y] for p in e.points])
            assert np.linalg.norm(pts - ego, axis=1).min() <= RADIUS_M + 0.5, stamp_of(msg)

    values = values_of(local_mapper["diagnostics"].messages[-1].status[0])
    assert int(values["local_map_elements"]) <= MAX_ELEMENTS
    assert int(values["tracking_tracks"]) <= 50 * int(RULES["tracking_death_misses"])
    assert int(values["tracking_ids_issued"]) >= 50
    assert "Traceback" not in local_mapper["log"].read_text()
