"""Ground truth from a map expansion: the reader and the reference-style extraction."""

from __future__ import annotations

import numpy as np
import pytest
from nuscenes_tiny import ISLAND_BOX, LOCATION, PED_BOX, ROAD_HALF_WIDTH, VERSION, write_dataset

from maptr_ros.camera.nuscenes_rig import (
    CAMERA_NAMES,
    NUSCENES_CAMERAS,
    NUSCENES_LIDAR,
    T_camera_from_bev,
)
from maptr_ros.classes import MapClass
from maptr_ros.data.map_gt import CLIP_MARGIN, MapLayers, extract_map_elements
from maptr_ros.data.nuscenes import DatasetError, NuScenesReader
from maptr_ros.frames import (
    PC_RANGE,
    apply_transform,
    invert_transform,
    planar_transform,
)
from maptr_ros.geometry import signed_area

#: A BEV pose in the global frame: BEV x axis at ``yaw`` from the global x axis.
_flat_pose = planar_transform


def _to_bev(T_global_from_bev: np.ndarray, pts_global: np.ndarray) -> np.ndarray:
    return apply_transform(invert_transform(T_global_from_bev), pts_global)[:, :2]


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory: pytest.TempPathFactory):
    return write_dataset(tmp_path_factory.mktemp("tiny"), num_samples=3, image_size=(160, 90))


@pytest.fixture(scope="module")
def layers(tiny_root) -> MapLayers:
    return MapLayers.load(tiny_root, LOCATION)


def test_reader_records_match_the_rig(tiny_root):
    reader = NuScenesReader(tiny_root, VERSION, "all")
    assert len(reader) == 3
    rec = reader[0]
    assert rec.camera_names == CAMERA_NAMES
    assert rec.intrinsics.shape == (6, 3, 3) and rec.T_camera_from_bev.shape == (6, 4, 4)
    for i, cam in enumerate(CAMERA_NAMES):
        expected = T_camera_from_bev(NUSCENES_CAMERAS[cam], NUSCENES_LIDAR)
        np.testing.assert_allclose(rec.T_camera_from_bev[i], expected, atol=1e-9)
        k_160x90 = np.diag([0.1, 0.1, 1.0]) @ NUSCENES_CAMERAS[cam].camera_matrix
        np.testing.assert_allclose(rec.intrinsics[i], k_160x90)
        assert rec.image_sizes[i] == (160, 90)
    np.testing.assert_allclose(rec.T_ego_from_bev, NUSCENES_LIDAR.T_base_from_sensor, atol=1e-9)
    # The ego moves 5 m east per key frame; the LiDAR moves with it.
    step = reader[1].T_global_from_bev[:3, 3] - reader[0].T_global_from_bev[:3, 3]
    np.testing.assert_allclose(step, [5.0, 0.0, 0.0], atol=1e-9)
    assert [r.timestamp for r in reader] == sorted(r.timestamp for r in reader)


def test_reader_splits(tiny_root, tmp_path):
    with pytest.raises(DatasetError, match="only split 'all'"):
        NuScenesReader(tiny_root, VERSION, "train")
    root = write_dataset(
        tmp_path, num_samples=1, image_size=(16, 9), splits={"train": [], "val": ["scene-tiny-0"]}
    )
    assert len(NuScenesReader(root, VERSION, "val")) == 1
    with pytest.raises(DatasetError, match="has no scene"):
        NuScenesReader(root, VERSION, "train")
    with pytest.raises(DatasetError, match="unknown split"):
        NuScenesReader(root, VERSION, "test")
    subset = NuScenesReader(root, VERSION, "val", camera_names=("CAM_BACK", "CAM_FRONT"))
    assert subset[0].T_camera_from_bev.shape == (2, 4, 4)
    assert subset[0].image_paths[0].endswith("tiny_CAM_BACK_0.jpg")


def test_dividers_ped_crossing_and_boundaries(layers):
    pose = _flat_pose(3.0, 0.5, -np.pi / 2)  # heading east: BEV y (forward) = global x
    elements = extract_map_elements(layers, pose)
    by_class = {c: [e for e in elements if e.class_id == c] for c in MapClass}

    # Dividers along global y = 9, 0, -9: BEV x = 0.5 - y, lines across the whole range.
    xs = sorted(float(np.mean(e.pts_bev[:, 0])) for e in by_class[MapClass.DIVIDER])
    np.testing.assert_allclose(xs, [-8.5, 0.5, 9.5], atol=1e-9)
    for e in by_class[MapClass.DIVIDER]:
        assert not e.closed
        np.testing.assert_allclose(e.pts_bev[:, 0], e.pts_bev[0, 0], atol=1e-9)
        np.testing.assert_allclose(sorted(e.pts_bev[[0, -1], 1]), [-30.0, 30.0], atol=1e-9)

    # The ped crossing: one closed clockwise ring with the crossing's corners.
    (ped,) = by_class[MapClass.PED_CROSSING]
    assert ped.closed and signed_area(ped.pts_bev[:-1]) < 0
    x0, y0, x1, y1 = PED_BOX
    corners = _to_bev(pose, np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]))
    np.testing.assert_allclose(
        np.sort(ped.pts_bev[:-1], axis=0), np.sort(corners, axis=0), atol=1e-9
    )

    # Boundaries: the two road edges, open and cut 0.2 m inside the range; the island closed.
    bounds = by_class[MapClass.BOUNDARY]
    open_bounds = sorted((e for e in bounds if not e.closed), key=lambda e: e.pts_bev[0, 0])
    assert len(open_bounds) == 2
    w = ROAD_HALF_WIDTH
    for e, x in zip(open_bounds, [-w + 0.5, w + 0.5], strict=True):
        np.testing.assert_allclose(e.pts_bev[:, 0], x, atol=1e-9)
        lim = PC_RANGE[4] - CLIP_MARGIN
        np.testing.assert_allclose(sorted(e.pts_bev[[0, -1], 1]), [-lim, lim], atol=1e-9)
    (island,) = [e for e in bounds if e.closed]
    assert signed_area(island.pts_bev[:-1]) > 0  # a hole: counter-clockwise
    x0, y0, x1, y1 = ISLAND_BOX
    corners = _to_bev(pose, np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]))
    np.testing.assert_allclose(
        np.sort(island.pts_bev[:-1], axis=0), np.sort(corners, axis=0), atol=1e-9
    )


def test_patch_turns_with_the_yaw(layers):
    yaw = -np.pi / 2 + 0.3
    elements = extract_map_elements(layers, _flat_pose(0.0, 0.0, yaw))
    (lane_div,) = [
        e for e in elements if e.class_id == MapClass.DIVIDER and abs(e.pts_bev[:, 0].mean()) < 3
    ]
    # The east-west divider crosses the turned patch at an angle of 0.3 rad off the y axis.
    d = lane_div.pts_bev[-1] - lane_div.pts_bev[0]
    assert np.isclose(abs(np.arctan2(d[0], d[1])) % np.pi, 0.3, atol=1e-9) or np.isclose(
        abs(np.arctan2(d[0], d[1])) % np.pi, np.pi - 0.3, atol=1e-9
    )
    for e in elements:
        assert np.all(np.abs(e.pts_bev[:, 0]) <= PC_RANGE[3] + CLIP_MARGIN + 1e-9)
        assert np.all(np.abs(e.pts_bev[:, 1]) <= PC_RANGE[4] + CLIP_MARGIN + 1e-9)


def test_ped_crossing_on_the_range_edge_stays_closed(layers):
    # The crossing spans global x 20..24; put the range's far edge (y = 30) at x = 22.
    elements = extract_map_elements(layers, _flat_pose(-8.0, 0.0, -np.pi / 2))
    (ped,) = [e for e in elements if e.class_id == MapClass.PED_CROSSING]
    assert ped.closed
    np.testing.assert_allclose(ped.pts_bev[:, 1].max(), 30.0, atol=1e-9)
    np.testing.assert_allclose(ped.pts_bev[:, 1].min(), 28.0, atol=1e-9)


def test_nothing_off_the_map(layers):
    assert extract_map_elements(layers, _flat_pose(0.0, 500.0, 0.3)) == []


def test_devkit_and_plain_json_readers_agree(tiny_root, tmp_path):
    from nuscenes_tiny import write_map

    write_map(tmp_path, location="tiny-town")  # a name the devkit refuses
    plain = MapLayers.load(tmp_path, "tiny-town")
    devkit = MapLayers.load(tiny_root, LOCATION)
    pose = _flat_pose(1.0, -2.0, 1.2)
    a, b = extract_map_elements(plain, pose), extract_map_elements(devkit, pose)
    assert len(a) == len(b) > 0
    for ea, eb in zip(a, b, strict=True):
        assert ea.class_id == eb.class_id and ea.closed == eb.closed
        np.testing.assert_allclose(ea.pts_bev, eb.pts_bev)


def test_reader_ground_truth_uses_the_lidar_pose(tiny_root, layers):
    reader = NuScenesReader(tiny_root, VERSION, "all")
    rec = reader[2]
    via_reader = reader.map_elements(rec)
    direct = extract_map_elements(layers, rec.T_global_from_bev)
    assert len(via_reader) == len(direct)
    # The LiDAR (0.94 m ahead of the ego origin, which is 10 m east) sees the crossing ahead.
    (ped,) = [e for e in via_reader if e.class_id == MapClass.PED_CROSSING]
    lidar_x = 10.0 + NUSCENES_LIDAR.translation[0]
    np.testing.assert_allclose(ped.pts_bev[:, 1].min(), PED_BOX[0] - lidar_x, atol=0.05)


def test_maptr_gt_writes_the_reference_layout(tiny_root, tmp_path, capsys):
    from maptr_ros.data.cli import gt_main
    from maptr_ros.formats.reference_json import load_gt_json

    out = tmp_path / "gt.json"
    assert gt_main(["--dataroot", str(tiny_root), "--version", VERSION, "--out", str(out)]) == 0
    gt = load_gt_json(out)
    reader = NuScenesReader(tiny_root, VERSION)
    assert list(gt) == [r.sample_token for r in reader]
    for rec in reader:
        expected = reader.map_elements(rec)
        assert [e.class_id for e in gt[rec.sample_token]] == [e.class_id for e in expected]
        for got, want in zip(gt[rec.sample_token], expected, strict=True):
            np.testing.assert_allclose(got.pts_bev, want.pts_bev)
            assert got.closed == want.closed
    bad = ["--dataroot", str(tiny_root), "--version", "v0-nope", "--out", str(out)]
    assert gt_main(bad) == 2
    assert "maptr-gt: error:" in capsys.readouterr().err


def _expected_from_truth(truth, T_global_from_bev: np.ndarray) -> dict[int, list[np.ndarray]]:
    """The reference's GT rules applied directly to the generator's world geometry."""
    import shapely
    from shapely.geometry import LinearRing, box

    c, s = T_global_from_bev[0, 0], T_global_from_bev[1, 0]
    yaw = np.arctan2(s, c)
    rot = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])  # R(-yaw)
    origin = T_global_from_bev[:2, 3]

    def local(g):
        return shapely.transform(g, lambda xy: (xy - origin) @ rot.T)

    x1, y1 = PC_RANGE[3], PC_RANGE[4]
    patch = box(-x1, -y1, x1, y1)

    def lines(g) -> list[np.ndarray]:
        parts = shapely.get_parts(g)
        out = []
        for p in parts:
            if p.geom_type in ("MultiLineString", "GeometryCollection"):
                out.extend(lines(p))
            elif p.geom_type in ("LineString", "LinearRing") and p.length > 0:
                out.append(np.asarray(p.coords)[:, :2])
        return out

    def rings(area, margin: float) -> list[np.ndarray]:
        area = area.intersection(patch)
        clip = box(-x1 - margin, -y1 - margin, x1 + margin, y1 + margin)
        out = []
        for poly in shapely.get_parts(area):
            if poly.geom_type != "Polygon":
                continue
            ext = poly.exterior
            out_rings = [LinearRing(ext.coords[::-1]) if ext.is_ccw else ext]
            out_rings += [h if h.is_ccw else LinearRing(h.coords[::-1]) for h in poly.interiors]
            for r in out_rings:
                out.extend(lines(shapely.line_merge(r.intersection(clip))))
        return out

    dividers = []
    for layer in ("road_divider", "lane_divider"):
        for name, ln in truth.dividers:
            if name == layer:
                dividers.extend(lines(local(ln).intersection(patch)))
    peds = shapely.union_all([local(p) for p in truth.ped_crossings])
    return {
        MapClass.DIVIDER: dividers,
        MapClass.PED_CROSSING: rings(peds, CLIP_MARGIN),
        MapClass.BOUNDARY: rings(local(truth.surface), -CLIP_MARGIN),
    }


def _shape_distance(a: np.ndarray, b: np.ndarray) -> float:
    """How far two elements are apart, in metres, after resampling to 20 points.

    Open lines: the largest distance between corresponding points (so the direction counts).
    Rings: a ring's start point is arbitrary and moves the resampled points along it, so
    the largest distance of either's resampled points to the other ring, infinite if the
    orientations differ.
    """
    from shapely.geometry import LineString, Point

    from maptr_ros.geometry import is_closed, resample_polyline

    ra, rb = resample_polyline(a, 20), resample_polyline(b, 20)
    if is_closed(ra) != is_closed(rb):
        return np.inf
    if not is_closed(ra):
        return float(np.linalg.norm(ra - rb, axis=1).max())
    if np.sign(signed_area(ra[:-1])) != np.sign(signed_area(rb[:-1])):
        return np.inf
    la, lb = LineString(a), LineString(b)
    return max(*(lb.distance(Point(p)) for p in ra), *(la.distance(Point(p)) for p in rb))


def test_synthetic_dataset_ground_truth_matches_the_world(tmp_path):
    from maptr_ros.data.synth.config import SynthConfig
    from maptr_ros.data.synth.truth import load_scene_truth
    from maptr_ros.data.synth.writer import generate_dataset

    config = SynthConfig(scenes=2, val_scenes=1, scene_seconds=1.5, image_scale=0.1, seed=3)
    root = generate_dataset(tmp_path / "synth", config, progress=False)
    reader = NuScenesReader(root, config.version, "all")  # the devkit loads tables and maps
    assert len(reader) == 2 * config.samples_per_scene
    assert len(NuScenesReader(root, config.version, "val")) == config.samples_per_scene
    counts = dict.fromkeys(MapClass, 0)
    for rec in reader:
        truth = load_scene_truth(root, config.version, rec.scene_name)
        expected = _expected_from_truth(truth, rec.T_global_from_bev)
        got = reader.map_elements(rec)
        for cls in MapClass:
            mine = [e.pts_bev for e in got if e.class_id == cls]
            want = expected[cls]
            assert len(mine) == len(want), (rec.sample_token, cls.name)
            unused = list(range(len(mine)))
            for w in want:
                dists = [_shape_distance(w, mine[j]) for j in unused]
                best = int(np.argmin(dists))
                assert dists[best] < 0.05, (rec.sample_token, cls.name, dists[best])
                unused.pop(best)
            counts[cls] += len(want)
    assert all(n > 0 for n in counts.values()), counts


def test_ground_points_follow_the_lidar_tilt(tiny_root):
    from maptr_ros.data.map_gt import ground_points

    rec = NuScenesReader(tiny_root, VERSION)[0]
    pts = np.array([[0.0, -20.0], [0.0, 0.0], [0.0, 20.0], [5.0, 0.0]])
    lifted = ground_points(pts, rec.T_global_from_bev)
    # Back in the global frame every point is on the road (z = 0) at the levelled position.
    glob = apply_transform(rec.T_global_from_bev, lifted)
    np.testing.assert_allclose(glob[:, 2], 0.0, atol=1e-9)
    flat = _flat_pose(*rec.T_global_from_bev[:2, 3], np.arctan2(*rec.T_global_from_bev[[1, 0], 0]))
    np.testing.assert_allclose(glob[:, :2], apply_transform(flat, pts)[:, :2], atol=1e-9)
    # The LiDAR sits 1.84 m up; its tilt makes the ground's BEV z vary along y.
    np.testing.assert_allclose(lifted[1, 2], -NUSCENES_LIDAR.translation[2], atol=1e-3)
    assert 0.05 < abs(lifted[2, 2] - lifted[0, 2]) < 2.0
    np.testing.assert_allclose(lifted[:, :2], pts, atol=0.1)  # the tilt shifts them a little
