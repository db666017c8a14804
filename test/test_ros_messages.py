"""Element <-> message conversions, markers, and the calibration files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from visualization_msgs.msg import Marker

from maptr_ros.camera.rig_calibration import (
    CalibrationError,
    load_calibration,
    nuscenes_rig,
    save_calibration,
)
from maptr_ros.elements import MapElement
from maptr_ros.ros.messages import (
    elements_msg_to_markers,
    msg_to_elements,
    output_map,
    output_map_to_msg,
)
from maptr_ros.ros.node_params import PARAMETERS

REPO = Path(__file__).resolve().parents[1]


def test_elements_round_trip_through_the_message() -> None:
    T = nuscenes_rig().T_base_from_bev
    ring = np.array([[1.0, 2.0], [4.0, 2.0], [4.0, 6.0], [1.0, 2.0]])
    line = np.array([[-5.0, -20.0], [-5.0, 0.0], [-4.0, 25.0]])
    elements = [MapElement(0, line, 0.4), MapElement(1, ring, 0.9, closed=True, id=42)]
    out = output_map(elements, T, 1_533_151_603_512_404_000, "base_link", "m", ["CAM_FRONT"])
    msg = output_map_to_msg(out)
    assert msg.header.stamp.sec == 1_533_151_603 and msg.header.stamp.nanosec == 512_404_000
    assert [e.label for e in msg.elements] == ["ped_crossing", "divider"]  # by score
    assert [e.id for e in msg.elements] == [42, 0]
    assert len(msg.elements[0].points) == 3  # the ring's repeated vertex is dropped
    # BEV y (forward) is base_link x: a point 25 m ahead in BEV is ~25.9 m ahead of base_link
    assert msg.elements[1].points[2].x == pytest.approx(25.0 + 0.94, abs=0.15)
    back = msg_to_elements(msg, T)
    np.testing.assert_allclose(back[0].pts_bev, ring, atol=1e-9)
    np.testing.assert_allclose(back[1].pts_bev, line, atol=1e-9)
    assert [e.id for e in back] == [42, 0]
    markers = elements_msg_to_markers(msg).markers
    assert markers[0].action == Marker.DELETEALL
    assert [m.type for m in markers[1:]] == [Marker.LINE_STRIP] * 2
    assert len(markers[1].points) == 4  # closed ring closed in RViz


def test_shipped_calibration_is_the_nuscenes_rig(tmp_path: Path) -> None:
    shipped = load_calibration(REPO / "config" / "nuscenes_rig.yaml")
    rig = nuscenes_rig()
    assert shipped.cameras == rig.cameras and shipped.bev == rig.bev
    save_calibration(tmp_path / "rig.yaml", rig)
    assert load_calibration(tmp_path / "rig.yaml") == rig


@pytest.mark.parametrize(
    ("text", "match"),
    [("cameras: 3", "cameras"), ("cameras: {A: {translation: [1, 2], rotation: [1, 0, 0, 0]}}",
     "translation"), ("cameras: {A: {translation: [1, 2, 3], rotation: [2, 0, 0, 0]}}", "unit"),
     (": : :", "cannot be read")],
)  # fmt: skip
def test_bad_calibration_files_name_the_problem(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "rig.yaml"
    path.write_text(text)
    with pytest.raises(CalibrationError, match=match):
        load_calibration(path)
    with pytest.raises(CalibrationError, match="does not exist"):
        load_calibration(tmp_path / "missing.yaml")


def test_parameter_file_matches_the_declared_defaults() -> None:
    data = yaml.safe_load((REPO / "config" / "mapper.yaml").read_text())
    params = data["mapper"]["ros__parameters"]
    assert params == {spec.name: spec.default for spec in PARAMETERS}
    text = (REPO / "config" / "mapper.yaml").read_text()
    for spec in PARAMETERS:  # the file says which parameters change at run time
        comment = text.split(f"    {spec.name}:")[0].rsplit("\n", 2)[-2]
        assert ("run time" in comment) == spec.runtime, spec.name
