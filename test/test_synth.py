"""The synthetic generator: a dataset nuscenes-devkit loads, painted where its map says."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from shapely.geometry import Point

from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES, NUSCENES_CAMERAS
from maptr_ros.camera.preprocess import resize_image
from maptr_ros.data.image_cache import read_rgb
from maptr_ros.data.synth.config import LOCATIONS, SynthConfig
from maptr_ros.data.synth.writer import generate_dataset, plan_scene
from maptr_ros.frames import transform_from_pose

TABLE_NAMES = (
    "attribute",
    "calibrated_sensor",
    "category",
    "ego_pose",
    "instance",
    "log",
    "map",
    "sample",
    "sample_annotation",
    "sample_data",
    "scene",
    "sensor",
    "visibility",
)


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> tuple[Path, SynthConfig]:
    config = SynthConfig(
        scenes=2, val_scenes=1, seed=11, scene_seconds=2.0, image_scale=0.5, night_fraction=0.0
    )
    root = generate_dataset(tmp_path_factory.mktemp("synth") / "ds", config, progress=False)
    return root, config


def test_devkit_loads_tables_and_maps(small):
    from nuscenes.map_expansion.map_api import NuScenesMap
    from nuscenes.nuscenes import NuScenes

    root, config = small
    for name in TABLE_NAMES:
        assert (root / config.version / f"{name}.json").exists()
    nusc = NuScenes(version=config.version, dataroot=str(root), verbose=False)
    assert len(nusc.scene) == 2
    assert len(nusc.sample) == 2 * config.samples_per_scene
    sample = nusc.sample[0]
    assert set(sample["data"]) == {*CAMERA_NAMES, "LIDAR_TOP"}
    for ch in CAMERA_NAMES:
        sd = nusc.get("sample_data", sample["data"][ch])
        img = cv2.imread(str(root / sd["filename"]))
        assert img.shape[:2] == (sd["height"], sd["width"]) == (450, 800)
        k = np.array(
            nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])["camera_intrinsic"]
        )
        f_rig = NUSCENES_CAMERAS[ch].camera_matrix[0, 0]
        assert abs(k[0, 0] / (0.5 * f_rig) - 1.0) < 0.015  # jittered, written at scale 0.5
    lidar = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
    assert np.fromfile(root / lidar["filename"], np.float32).size % 5 == 0
    for loc in LOCATIONS:
        m = NuScenesMap(dataroot=str(root), map_name=loc)
        assert m.version >= "1.3"
    splits = json.loads((root / config.version / "splits.json").read_text())
    assert splits == {"train": [nusc.scene[0]["name"]], "val": [nusc.scene[1]["name"]]}
    # The devkit's map queries work on the generated layers around the ego.
    log = nusc.get("log", nusc.scene[0]["log_token"])
    m = NuScenesMap(dataroot=str(root), map_name=log["location"])
    pose = nusc.get(
        "ego_pose", nusc.get("sample_data", sample["data"]["LIDAR_TOP"])["ego_pose_token"]
    )
    x, y = pose["translation"][:2]
    layers = ["road_segment", "lane", "ped_crossing", "road_divider", "lane_divider"]
    geoms = dict(m.get_map_geom((x, y, 60.0, 30.0), 0.0, layers))
    assert len(geoms["lane"]) > 0 and len(geoms["road_segment"]) > 0
    assert m.layers_on_point(x, y)["road_segment"] or m.layers_on_point(x, y)["lane"]
    # Lane centres (arcline paths): the ego starts on one, heading along it.
    lane = m.get_closest_lane(x, y)
    centre = np.array(m.discretize_lanes([lane], 0.5)[lane])
    nearest = centre[np.argmin(np.linalg.norm(centre[:, :2] - [x, y], axis=1))]
    assert np.linalg.norm(nearest[:2] - [x, y]) < 0.6
    ego_yaw = 2 * np.arctan2(pose["rotation"][3], pose["rotation"][0])
    assert abs(np.angle(np.exp(1j * (nearest[2] - ego_yaw)))) < 0.05


def _truth_layers(world) -> dict:
    from maptr_ros.data.map_gt import LayerGeometry

    truth = world.truth()
    layers = {
        "road_divider": [ln for name, ln in truth.dividers if name == "road_divider"],
        "lane_divider": [ln for name, ln in truth.dividers if name == "lane_divider"],
        "ped_crossing": truth.ped_crossings,
        "road_segment": world.road_polygons + world.junction_polygons,
        "lane": [ln.polygon for ln in world.lanes],
    }
    return {k: LayerGeometry.from_geoms(v) for k, v in layers.items()}


def _T_global_from_bev(pose) -> np.ndarray:
    from maptr_ros.camera.nuscenes_rig import NUSCENES_LIDAR

    c, s = np.cos(pose.yaw), np.sin(pose.yaw)
    T_global_from_ego = np.eye(4)
    T_global_from_ego[:2, :2] = [[c, -s], [s, c]]
    T_global_from_ego[:2, 3] = pose.xy
    return T_global_from_ego @ NUSCENES_LIDAR.T_base_from_sensor


def test_enough_ground_truth_elements_per_sample():
    """The reference GT rules find at least 10 elements per key frame on average."""
    from maptr_ros.data.map_gt import MapLayers, extract_map_elements

    config = SynthConfig(scenes=6, seed=5)
    counts = []
    for index in range(config.scenes):
        plan = plan_scene(config, index)
        layers = MapLayers("synth", _truth_layers(plan.world))
        for pose in plan.poses[::5]:
            counts.append(len(extract_map_elements(layers, _T_global_from_bev(pose))))
    assert np.mean(counts) >= 10, counts


def _tables(root: Path, version: str) -> dict[str, dict[str, dict]]:
    out = {}
    for name in ("sample", "sample_data", "ego_pose", "calibrated_sensor", "scene"):
        out[name] = {
            r["token"]: r for r in json.loads((root / version / f"{name}.json").read_text())
        }
    return out


def test_painted_elements_are_where_their_vectors_project(small):
    """Divider paint, projected with the tables' calibration and poses, is bright; 1 m beside it
    (on the road, away from other paint) is asphalt."""
    root, config = small
    t = _tables(root, config.version)
    paint_v, asphalt_v = [], []
    for sc in t["scene"].values():
        plan = plan_scene(config, int(sc["name"].split("-")[-1]))
        world, offset = plan.world, plan.offset
        strips = [p.outline for d in world.dividers for p in d.paint]
        centres = np.array([o.mean(axis=0) for o in strips])
        # Each strip's long axis: from its first vertex to the last one of the same side.
        axes = [o[len(o) // 2 - 1] - o[0] for o in strips]
        beside = []
        for c, a in zip(centres, axes, strict=True):
            side = np.array([-a[1], a[0]]) / max(np.linalg.norm(a), 1e-9)
            ok = [
                q
                for q in (c + side, c - side)
                if world.surface.contains(Point(q))
                and np.min(np.linalg.norm(centres - q, axis=1)) > 0.8
            ]
            beside.append(ok[0] if ok else None)
        samples = [s for s in t["sample"].values() if s["scene_token"] == sc["token"]]
        for sample in sorted(samples, key=lambda s: s["timestamp"]):
            for sd in t["sample_data"].values():
                if sd["sample_token"] != sample["token"] or sd["fileformat"] != "jpg":
                    continue
                cs = t["calibrated_sensor"][sd["calibrated_sensor_token"]]
                ep = t["ego_pose"][sd["ego_pose_token"]]
                T_global_from_cam = transform_from_pose(
                    ep["translation"], ep["rotation"]
                ) @ transform_from_pose(cs["translation"], cs["rotation"])
                T_cam_from_global = np.linalg.inv(T_global_from_cam)
                K = np.array(cs["camera_intrinsic"])
                img = cv2.imread(str(root / sd["filename"]), cv2.IMREAD_GRAYSCALE).astype(float)

                def pixel(
                    p_local: np.ndarray, K=K, T=T_cam_from_global, img=img, offset=offset
                ) -> float | None:
                    p = T @ np.array([*(p_local + offset), 0.0, 1.0])
                    if not 3.0 < p[2] < 14.0:
                        return None
                    u = K[0, 0] * p[0] / p[2] + K[0, 2]
                    v = K[1, 1] * p[1] / p[2] + K[1, 2]
                    if not (0 <= u < img.shape[1] and 0 <= v < img.shape[0]):
                        return None
                    return float(img[int(v), int(u)])

                for c, b in zip(centres, beside, strict=True):
                    if b is None:
                        continue
                    pc, pb = pixel(c), pixel(b)
                    if pc is not None and pb is not None:
                        paint_v.append(pc)
                        asphalt_v.append(pb)
    assert len(paint_v) >= 30
    diff = np.array(paint_v) - np.array(asphalt_v)
    assert np.median(diff) > 40, (len(diff), np.median(paint_v), np.median(asphalt_v))
    assert np.mean(diff > 15) > 0.75, (len(diff), np.mean(diff > 15))


def _digest(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def test_same_seed_same_dataset(tmp_path):
    config = SynthConfig(scenes=1, seed=2, scene_seconds=1.0, image_scale=0.1)
    a = _digest(generate_dataset(tmp_path / "a", config, progress=False))
    b = _digest(generate_dataset(tmp_path / "b", config, progress=False))
    other = SynthConfig(scenes=1, seed=3, scene_seconds=1.0, image_scale=0.1)
    c = _digest(generate_dataset(tmp_path / "c", other, progress=False))
    assert a == b != c


def test_cli_writes_dataset_and_previews(tmp_path, capsys):
    from maptr_ros.data.cli import synth_main

    out, prev = tmp_path / "ds", tmp_path / "prev"
    args = [
        "--out",
        str(out),
        "--scenes",
        "1",
        "--scene-seconds",
        "1",
        "--image-scale",
        "0.2",
        "--quiet",
    ]
    assert synth_main([*args, "--preview", str(prev), "--preview-samples", "1"]) == 0
    (png,) = prev.glob("*.png")
    assert cv2.imread(str(png)).shape[1] > 600
    assert synth_main(args) == 2  # exists already
    assert "exists" in capsys.readouterr().err
    assert synth_main(["--out", str(tmp_path / "x"), "--scenes", "0"]) == 2
    assert (
        synth_main(["--out", str(tmp_path / "missing"), "--preview-only", "--preview", str(prev)])
        == 2
    )
    assert "maptr-synth: error:" in capsys.readouterr().err


def test_worlds_are_valid_for_many_seeds():
    """Every map polygon is valid and every divider lies on the road, for a range of seeds."""
    from shapely.geometry import LineString, Polygon

    for index in range(6):
        plan = plan_scene(SynthConfig(scenes=6, seed=21), index)
        world = plan.world
        polygons = (
            world.road_polygons + world.junction_polygons + [c.polygon for c in world.crossings]
        )
        polygons += [ln.polygon for ln in world.lanes]
        for poly in polygons:
            rebuilt = Polygon(poly.exterior.coords[:-1], [r.coords[:-1] for r in poly.interiors])
            assert rebuilt.is_valid and rebuilt.area > 1.0
        road = world.surface.buffer(0.05)
        for _, line in world.truth().dividers:
            assert line.length > 0.5 and road.contains(line)
        # The drive stays on the road and moves forward.
        xy = np.array([p.xy for p in plan.poses])
        assert all(road.contains(Point(p)) for p in xy)
        assert LineString(xy).length > 10.0


def test_render_scale_writes_a_camera_of_the_written_size(tmp_path):
    """Rendered at full size and area-averaged to 320 x 180: the same tables and projections
    as a plain 320 x 180 set, pictures that are the 1600 x 900 render's."""
    base = SynthConfig(scenes=1, seed=9101, scene_seconds=0.5)
    plain = generate_dataset(tmp_path / "plain", replace(base, image_scale=0.2), progress=False)
    camera = generate_dataset(
        tmp_path / "camera", replace(base, image_scale=0.2, render_scale=1.0), progress=False
    )
    full = generate_dataset(tmp_path / "full", base, progress=False)
    tables = ("calibrated_sensor.json", "sample_data.json", "ego_pose.json")
    for name in tables:
        a = (plain / "v1.0-synth" / name).read_text()
        assert a == (camera / "v1.0-synth" / name).read_text(), name
    jpg = sorted((camera / "samples" / "CAM_FRONT").glob("*.jpg"))[0].name
    read = {r: read_rgb(r / "samples" / "CAM_FRONT" / jpg) for r in (plain, camera, full)}
    assert read[camera].shape == read[plain].shape == (180, 320, 3)
    reference = resize_image(read[full], (320, 180), "area")
    to_camera = np.abs(read[camera].astype(int) - reference).mean()
    to_plain = np.abs(read[plain].astype(int) - reference).mean()
    # Measured: 2.0 against 5.3 grey levels (its JPEG at 320 x 180 is most of the 2.0).
    assert to_camera < 3.0 and to_camera < to_plain / 2, (to_camera, to_plain)
