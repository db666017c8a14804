"""``maptr-bag dataset`` (bags + a Lanelet2 map to a nuScenes-format dataset) and
``maptr-synth --recording`` (a synthetic world as Lanelet2 + rosbag2).

Real files throughout: Lanelet2 maps written and read with the ``lanelet2`` package, mcap bags
written with the bag layer, datasets read back with ``nuscenes-devkit`` through
``NuScenesReader`` (what ``maptr-gt``, ``maptr-train`` and ``maptr-eval`` read).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import shapely
from shapely.geometry import LineString

from maptr_ros.bag.cli import main as bag_main
from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES, NUSCENES_CAMERAS
from maptr_ros.camera.rig_calibration import RigCalibration, nuscenes_rig, save_calibration
from maptr_ros.classes import CLASS_NAMES, MapClass
from maptr_ros.data.cli import synth_main
from maptr_ros.data.map_gt import MapLayers, bev_yaw, extract_map_elements
from maptr_ros.data.nuscenes import NuScenesReader
from maptr_ros.elements import MapElement

ORIGIN = (48.9850, 8.3900)
VERSION = "v1.0-recorded"


# ---------------------------------------------------------------- helpers


def chamfer(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Chamfer distance of two polylines (mean of both directions), metres,
    measured from points every 5 cm to the other line."""
    la, lb = LineString(a), LineString(b)

    def one_way(x: LineString, y: LineString) -> float:
        pts = shapely.get_coordinates(shapely.segmentize(x, 0.05))
        return float(np.mean(shapely.distance(shapely.points(pts), y)))

    return (one_way(la, lb) + one_way(lb, la)) / 2


def match(expected: list[MapElement], found: list[MapElement], tol: float = 0.1):
    """(matched expected elements, unmatched found elements): greedy per class on Chamfer."""
    left = list(found)
    matched = 0
    for e in expected:
        same = [i for i, f in enumerate(left) if f.class_id == e.class_id]
        dist = [chamfer(e.pts_bev, left[i].pts_bev) for i in same]
        if dist and min(dist) <= tol:
            matched += 1
            del left[same[int(np.argmin(dist))]]
    return matched, left


def to_map(pts_bev: np.ndarray, T_global_from_bev: np.ndarray) -> np.ndarray:
    """Element vertices from the levelled BEV frame the GT lies in back to the map frame."""
    yaw = bev_yaw(T_global_from_bev)
    c, s = np.cos(yaw), np.sin(yaw)
    return pts_bev @ np.array([[c, s], [-s, c]]) + T_global_from_bev[:2, 3]


def run_dataset(*args: str) -> int:
    return bag_main(["dataset", "--quiet", *args])


# ------------------------------------------------- a Lanelet2 map made with its API


def straight_road_map(path: Path, local_tags: bool = False) -> Path:
    """A straight two-lane road along x (0..200 m): a dashed marking at y = 0, a road border
    at y = -3.5 and a curb at y = 3.5; a crosswalk lanelet over x 100..104; and a line_thin
    that bounds no lanelet and a stop line, which are no class."""
    import lanelet2.io
    from lanelet2.core import AttributeMap, Lanelet, LaneletMap, LineString3d, Point3d, getId
    from lanelet2.projection import UtmProjector

    def line(xy, tags):
        pts = []
        for x, y in xy:
            p = Point3d(getId(), float(x), float(y), 0.0)
            if local_tags:
                p.attributes["local_x"] = f"{x:.6f}"
                p.attributes["local_y"] = f"{y:.6f}"
            pts.append(p)
        return LineString3d(getId(), pts, AttributeMap(tags))

    xs = np.linspace(0.0, 200.0, 21)
    right = line([(x, -3.5) for x in xs], {"type": "road_border"})
    middle = line([(x, 0.0) for x in xs], {"type": "line_thin", "subtype": "dashed"})
    left = line([(x, 3.5) for x in xs], {"type": "curbstone", "subtype": "high"})
    road = {"type": "lanelet", "subtype": "road"}
    lmap = LaneletMap()
    lmap.add(Lanelet(getId(), middle, right, AttributeMap(road)))
    lmap.add(Lanelet(getId(), left, middle, AttributeMap(road)))
    cw_left = line([(100.0, -3.5), (100.0, 3.5)], {"type": "virtual"})
    cw_right = line([(104.0, -3.5), (104.0, 3.5)], {"type": "virtual"})
    crosswalk = {"type": "lanelet", "subtype": "crosswalk"}
    lmap.add(Lanelet(getId(), cw_left, cw_right, AttributeMap(crosswalk)))
    lmap.add(line([(20.0, 8.0), (180.0, 8.0)], {"type": "line_thin", "subtype": "solid"}))
    lmap.add(line([(60.0, -3.5), (60.0, 0.0)], {"type": "stop_line"}))
    lanelet2.io.write(str(path), lmap, UtmProjector(lanelet2.io.Origin(*ORIGIN)))
    return path


def write_drive_bag(
    path: Path,
    cameras: tuple[str, ...] = ("CAM_FRONT", "CAM_BACK"),
    x0: float = 50.0,
    seconds: float = 3.0,
    tf: bool = True,
    info: bool = True,
    stagger_s: float = 0.0,
    raw: bool = False,
) -> Path:
    """A bag of a drive along the road's right lane (y = -1.75) at 10 m/s: ``/tf_static``
    (base_link to each camera, the nuScenes mounting), ``/tf`` at 50 Hz, and 10 Hz tiny JPEGs
    with ``camera_info`` (the second and later cameras stamped ``stagger_s`` late: a clock
    out of step; ``raw``: rgb8 ``Image`` s instead)."""
    from sensor_msgs.msg import CompressedImage
    from std_msgs.msg import Header
    from tf2_msgs.msg import TFMessage

    from maptr_ros.bag.convert import camera_info_msg, raw_image_msg, transform_msg
    from maptr_ros.bag.io import BagWriter
    from maptr_ros.frames import planar_transform
    from maptr_ros.ros.messages import ns_to_stamp

    t0 = 1_700_000_000 * 10**9
    width, height = 64, 36
    ok, jpeg = cv2.imencode(".jpg", np.full((height, width, 3), 90, np.uint8))
    assert ok
    with BagWriter(path) as bag:
        static = []
        for i, cam in enumerate(cameras):
            base_cam = NUSCENES_CAMERAS[CAMERA_NAMES[i % 6]]
            static.append(
                transform_msg(
                    base_cam.T_base_from_sensor, "base_link", f"{cam}_optical", ns_to_stamp(t0)
                )
            )
        bag.write("/tf_static", TFMessage(transforms=static), t0)
        for tick in range(int(seconds * 50) + 1):
            t = t0 + tick * 20_000_000
            if tf:
                T = planar_transform(x0 + 10.0 * tick / 50, -1.75, 0.0)
                msg = TFMessage(transforms=[transform_msg(T, "map", "base_link", ns_to_stamp(t))])
                bag.write("/tf", msg, t)
            if tick % 5:
                continue
            for i, cam in enumerate(cameras):
                stamp = t + (round(stagger_s * 1e9) if i else 0)
                header = Header(stamp=ns_to_stamp(stamp), frame_id=f"{cam}_optical")
                if info:
                    k = NUSCENES_CAMERAS["CAM_FRONT"].camera_matrix * (width / 1600)
                    k[2, 2] = 1.0
                    bag.write(f"/{cam}/camera_info", camera_info_msg(k, width, height, header), t)
                if raw:
                    image = raw_image_msg(jpeg.tobytes(), header, cam)
                    bag.write(f"/{cam}/image_raw", image, t)
                else:
                    image = CompressedImage(header=header, format="jpeg", data=jpeg.tobytes())
                    bag.write(f"/{cam}/image_raw/compressed", image, t)
    return path


@pytest.fixture(scope="module")
def road_map(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return straight_road_map(tmp_path_factory.mktemp("l2map") / "straight_road.osm")


# ------------------------------------------------------------ the geometry test


def test_straight_road_ground_truth_is_where_the_geometry_says(road_map: Path, tmp_path: Path):
    bag = write_drive_bag(tmp_path / "drive", cameras=CAMERA_NAMES)
    out = tmp_path / "ds"
    origin = f"{ORIGIN[0]},{ORIGIN[1]}"
    assert run_dataset("--bag", str(bag), "--map", str(road_map), "--origin", origin,
                       "--out", str(out)) == 0  # fmt: skip
    # The six nuScenes cameras: the reader of every training and evaluation tool takes it.
    reader = NuScenesReader(out, VERSION)
    assert len(reader) == 7  # 3 s at 2 Hz, both ends
    assert all(Path(p).is_file() for r in reader for p in r.image_paths)
    assert reader[0].image_sizes == ((64, 36),) * 6
    for record in reader:
        ego_x = record.T_global_from_ego[0, 3]
        elements = reader.map_elements(record)
        by_class = {c: [e for e in elements if e.class_id == c] for c in MapClass}
        (divider,) = by_class[MapClass.DIVIDER]  # the dashed marking only
        pts = to_map(divider.pts_bev, record.T_global_from_bev)
        assert np.allclose(pts[:, 1], 0.0, atol=1e-4)
        # The patch is centred on the BEV origin (the LiDAR mounting, 0.94 m ahead of
        # base_link) and turned with it (a few mrad off the road's axis: mm at the ends).
        bev_x = record.T_global_from_bev[0, 3]
        assert np.isclose(bev_x, ego_x + 0.94, atol=0.01)
        assert np.isclose(pts[:, 0].min(), bev_x - 30.0, atol=0.02)
        assert np.isclose(pts[:, 0].max(), bev_x + 30.0, atol=0.02)
        ys = sorted(float(np.mean(to_map(e.pts_bev, record.T_global_from_bev)[:, 1]))
                    for e in by_class[MapClass.BOUNDARY])  # fmt: skip
        assert np.allclose(ys, [-3.5, 3.5], atol=1e-4)  # road border and curb
        for e in by_class[MapClass.BOUNDARY]:  # clipped 0.2 m inside the patch
            xs = to_map(e.pts_bev, record.T_global_from_bev)[:, 0]
            assert np.isclose(xs.max() - xs.min(), 59.6, atol=0.02)
        crossings = by_class[MapClass.PED_CROSSING]
        if bev_x + 30.0 < 100.0:
            assert not crossings, ego_x
        elif bev_x + 30.0 > 104.2:
            (crossing,) = crossings
            assert crossing.closed
            pts = to_map(crossing.pts_bev, record.T_global_from_bev)
            assert np.allclose(pts.min(0), [100.0, -3.5], atol=1e-4)
            assert np.allclose(pts.max(0), [104.0, 3.5], atol=1e-4)
    assert {Path(p).parent.name for p in reader[0].image_paths} == set(CAMERA_NAMES)
    # The training dataset and maptr-bag convert take it as they take nuScenes.
    from maptr_ros.bag.io import read_bag
    from maptr_ros.data.dataset import MapDataset

    item = MapDataset(out, VERSION, image_scale=1.0, cache_dir=tmp_path / "cache")[6]
    assert item["images"].shape[:2] == (6, 3)
    assert sorted(item["gt_labels"].tolist()) == [0, 1, 2, 2]  # near the crosswalk
    assert bag_main(["convert", "--dataroot", str(out), "--version", VERSION,
                     "--out", str(tmp_path / "converted")]) == 0  # fmt: skip
    gt = [m for m in read_bag(tmp_path / "converted", ["/hd_map/gt"])]
    assert len(gt) == 7


def test_local_xy_tags_raw_images_renamed_cameras_and_a_class_table(tmp_path: Path):
    road_map = straight_road_map(tmp_path / "tagged.osm", local_tags=True)
    bag = write_drive_bag(tmp_path / "drive", ("front_cam", "rear_cam"), seconds=1.0, raw=True)
    classes = tmp_path / "classes.yaml"
    classes.write_text("boundary:\n  line_types: [road_border]\n")  # the curb is no boundary
    out = tmp_path / "ds"
    assert run_dataset("--bag", str(bag), "--map", str(road_map), "--out", str(out),
                       "--classes", str(classes),
                       "--cameras", "front_cam=CAM_FRONT,rear_cam=CAM_BACK") == 0  # fmt: skip
    # Renamed to nuScenes channels: the reader takes them as it takes nuScenes' cameras.
    reader = NuScenesReader(out, VERSION, camera_names=("CAM_FRONT", "CAM_BACK"))
    assert len(reader) == 3
    for path in reader[0].image_paths:  # raw images are written as JPEG
        assert path.endswith(".jpg") and cv2.imread(path).shape == (36, 64, 3)
    for record in reader:
        bounds = [e for e in reader.map_elements(record) if e.class_id == MapClass.BOUNDARY]
        (border,) = bounds
        assert np.allclose(to_map(border.pts_bev, record.T_global_from_bev)[:, 1], -3.5, atol=1e-4)


# ----------------------------------------------------------------- bad inputs


@pytest.mark.parametrize(
    ("bag_kwargs", "map_kind", "expected"),
    [
        ({"tf": False}, "origin", "has no localisation"),
        ({"info": False}, "origin", "has images but no camera_info"),
        ({}, "no_origin", "has no projection origin"),
        ({"stagger_s": 1000.0}, "origin", "never align"),
        ({"x0": 5000.0}, "origin", "no map element near the trajectory"),
    ],
    ids=["no-localisation", "no-camera-info", "no-origin", "stamps-never-align", "far-away"],
)
def test_bad_input_is_one_line_and_leaves_nothing(
    road_map: Path, tmp_path: Path, capsys, bag_kwargs, map_kind, expected
):
    bag = write_drive_bag(tmp_path / "drive", seconds=1.0, **bag_kwargs)
    out = tmp_path / "ds"
    args = ["--bag", str(bag), "--map", str(road_map), "--out", str(out)]
    if map_kind == "origin":
        args += ["--origin", f"{ORIGIN[0]},{ORIGIN[1]}"]
    assert run_dataset(*args) != 0
    err = capsys.readouterr().err.strip()
    assert expected in err
    assert len(err.splitlines()) == 1 and err.startswith("maptr-bag dataset: error:")
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["drive"]  # no partial folder


# ------------------------------------------------ the synthetic world, round trip


def four_camera_rig(path: Path) -> Path:
    """A rig file with four cameras of its own names and frame ids."""
    names = {"CAM_FRONT": "front", "CAM_FRONT_LEFT": "front_left",
             "CAM_FRONT_RIGHT": "front_right", "CAM_BACK": "rear"}  # fmt: skip
    cams = {v: replace(NUSCENES_CAMERAS[k], name=v) for k, v in names.items()}
    frames = {v: f"{v}_camera_optical_frame" for v in names.values()}
    save_calibration(path, RigCalibration("base_link", nuscenes_rig().bev, cams, frames))
    return path


def test_synthetic_recording_round_trip(tmp_path: Path):
    from maptr_ros.bag.io import read_bag
    from maptr_ros.bag.synth_recording import recording_plan, scene_offset
    from maptr_ros.data.synth.config import SynthConfig
    from maptr_ros.data.synth.mapexp import MapBuilder
    from maptr_ros.data.synth.sensors import lidar_calibration
    from maptr_ros.frames import transform_from_pose

    rig = four_camera_rig(tmp_path / "rig4.yaml")
    rec = tmp_path / "rec"
    common = ["--scenes", "2", "--scene-seconds", "1.5", "--image-scale", "0.1",
              "--night-fraction", "0", "--seed", "3", "--quiet"]  # fmt: skip
    assert (
        synth_main(["--out", str(rec), "--recording", "--recording-rig", str(rig), *common]) == 0
    )
    bags = [rec / "synth-0000", rec / "synth-0001"]
    topics = {m.topic for m in read_bag(bags[0])}
    assert {"/tf", "/tf_static", "/front/image_raw/compressed", "/rear/camera_info"} <= topics
    static = [t for m in read_bag(bags[0], ["/tf_static"]) for t in m.decode().transforms]
    frames = {t.child_frame_id for t in static}
    assert frames == {
        f"{c}_camera_optical_frame" for c in ("front", "front_left", "front_right", "rear")
    } | {"LIDAR_TOP"}
    tf_stamps = [m.log_time_ns for m in read_bag(bags[0], ["/tf"])]
    assert np.allclose(np.diff(tf_stamps), 20_000_000)  # 50 Hz

    out = tmp_path / "ds"
    flags = [f for b in bags for f in ("--bag", str(b))]
    assert run_dataset(*flags, "--map", str(rec / "map.osm"), "--out", str(out),
                       "--val-fraction", "0.5") == 0  # fmt: skip
    reader = NuScenesReader(out, VERSION, camera_names=())
    assert len(reader) == 6  # 2 scenes x 3 key frames (0, 0.5, 1 s)
    assert NuScenesReader(out, VERSION, "val", camera_names=()).records[0].scene_name == (
        "synth-0001-000"
    )
    # The generator's own ground truth at the same key frames, from its own map expansion.
    config = SynthConfig(scenes=2, seed=3, scene_seconds=1.5, image_scale=0.1, night_fraction=0)
    shift = np.array([5000.0, 5000.0])  # the map expansion wants positive coordinates
    T_ego_from_lidar = transform_from_pose(*lidar_calibration())
    expected_total = found_total = matched_total = 0
    extras: list[MapElement] = []
    for i in range(2):
        plan = recording_plan(config, i)
        builder = MapBuilder(plan.location)
        builder.add_world(plan.world, scene_offset(i) + shift, "roundtrip")
        builder.write(tmp_path / f"gen{i}")
        layers = MapLayers.load(tmp_path / f"gen{i}", plan.location)
        records = [r for r in reader if r.scene_name == f"synth-000{i}-000"]
        for record, pose in zip(records, plan.poses[::5], strict=True):
            T = pose.T_global_from_ego() @ T_ego_from_lidar
            T[:2, 3] += scene_offset(i)
            assert np.allclose(record.T_global_from_bev, T, atol=1e-6)
            T[:2, 3] += shift
            expected = extract_map_elements(layers, T)
            found = reader.map_elements(record)
            matched, left = match(expected, found)
            expected_total += len(expected)
            found_total += len(found)
            matched_total += matched
            extras += left
    assert expected_total > 20
    assert matched_total >= 0.99 * expected_total
    assert not extras, [CLASS_NAMES[e.class_id] for e in extras]


def test_a_recording_is_rendered_from_its_rig(tmp_path: Path):
    """``--recording --recording-rig``: the bag's cameras are the rig's own (names, frame
    ids, mountings, intrinsics, resolution), not nuScenes' renamed, and ``LIDAR_TOP`` is the
    rig's BEV frame."""
    from maptr_ros.bag.io import read_bag
    from maptr_ros.camera.rig_calibration import load_rig

    rig_path = Path(__file__).resolve().parents[1] / "config" / "rigs" / "four_cam_robot.yaml"
    rig = load_rig(rig_path)
    rec = tmp_path / "rec"
    argv = ["--out", str(rec), "--recording", "--recording-rig", str(rig_path),
            "--scenes", "1", "--scene-seconds", "0.2", "--image-scale", "0.1",
            "--night-fraction", "0", "--quiet"]  # fmt: skip
    assert synth_main(argv) == 0
    bag = rec / "synth-0000"
    static = {t.child_frame_id: t.transform.translation
              for m in read_bag(bag, ["/tf_static"]) for t in m.decode().transforms}  # fmt: skip
    for name, cam in rig.cameras.items():
        info = next(m.decode() for m in read_bag(bag, [f"/{name}/camera_info"]))
        assert (info.width, info.height) == (round(cam.width * 0.1), round(cam.height * 0.1))
        assert info.header.frame_id == rig.camera_frame_id(name)
        assert info.k[0] == pytest.approx(cam.camera_matrix[0, 0] * 0.1, rel=0.02)
        t = static[rig.camera_frame_id(name)]
        assert np.allclose([t.x, t.y, t.z], cam.translation, atol=0.08)  # the jitter: 1.5 cm
        image = next(m.decode() for m in read_bag(bag, [f"/{name}/image_raw/compressed"]))
        jpeg = cv2.imdecode(np.frombuffer(bytes(image.data), np.uint8), cv2.IMREAD_COLOR)
        assert jpeg.shape[:2] == (info.height, info.width)
    lidar = static["LIDAR_TOP"]
    assert np.allclose([lidar.x, lidar.y, lidar.z], rig.bev.translation, atol=1e-6)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("lanes: {}\n", "unknown class 'lanes'"),
        ("divider:\n  line_type: [line_thin]\n", "divider takes the keys"),
        ("boundary:\n  line_types: road_border\n", "must be a list of strings"),
        ("divider:\n  areas: [crosswalk]\n", "divider takes line strings only"),
    ],
)
def test_a_bad_class_table_is_one_line(road_map: Path, tmp_path: Path, capsys, text, expected):
    classes = tmp_path / "classes.yaml"
    classes.write_text(text)
    bag = write_drive_bag(tmp_path / "drive", seconds=0.5)
    out = tmp_path / "ds"
    assert run_dataset("--bag", str(bag), "--map", str(road_map), "--origin",
                       f"{ORIGIN[0]},{ORIGIN[1]}", "--classes", str(classes),
                       "--out", str(out)) != 0  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert expected in err and len(err.splitlines()) == 1
    assert not out.exists()
