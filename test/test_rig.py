"""Rigs as data: rig files, a network for four cameras, checkpoints of another rig, the BEV
frame a checkpoint records, synthetic data rendered from a rig, training and evaluation on it.

The rig is the shipped example ``config/rigs/four_cam_robot.yaml`` (four 960x600 cameras of
other fields of view and mountings than nuScenes'); the networks are the ``small`` config.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from maptr_ros.camera.bev_frame import BASE_LINK_BEV, LIDAR_TOP_BEV, checkpoint_bev_frame
from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES
from maptr_ros.camera.rig_calibration import (
    CalibrationError,
    load_calibration,
    load_rig,
    save_calibration,
)
from maptr_ros.checkpoint import load_checkpoint, model_payload, save_checkpoint
from maptr_ros.data.cli import synth_main
from maptr_ros.data.dataset import MapDataset, collate
from maptr_ros.evaluation.cli import main as eval_main
from maptr_ros.frames import invert_transform
from maptr_ros.model import build_model, get_config
from maptr_ros.model.config import ModelConfigError
from maptr_ros.model.from_checkpoint import camera_weights
from maptr_ros.runtime.predictor import Predictor, default_checkpoint
from maptr_ros.training.cli import main as train_main

REPO = Path(__file__).resolve().parents[1]
RIG_FILE = REPO / "config" / "rigs" / "four_cam_robot.yaml"
ROBOT_CAMERAS = ("cam_front", "cam_left", "cam_right", "cam_rear")
#: Written images: a quarter of the rig's 960x600.
SCALE = 0.25


@pytest.fixture(scope="module")
def robot_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A synthetic dataset of the four-camera rig: one scene, two key frames, small images."""
    root = tmp_path_factory.mktemp("robot")
    argv = ["--rig", str(RIG_FILE), "--out", str(root), "--scenes", "1", "--seed", "5",
            "--scene-seconds", "1", "--image-scale", str(SCALE), "--night-fraction", "0",
            "--lidar-azimuths", "64", "--quiet"]  # fmt: skip
    assert synth_main(argv) == 0
    return root


@pytest.fixture(autouse=True)
def _image_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("MAPTR_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


def test_the_shipped_rig_file_round_trips(tmp_path: Path) -> None:
    rig = load_rig(RIG_FILE)
    assert rig.camera_names == ROBOT_CAMERAS  # file order is the network's camera order
    assert {(c.width, c.height) for c in rig.cameras.values()} == {(960, 600)}
    assert rig.camera_frame_id("cam_left") == "cam_left_optical_frame"
    assert rig.bev == BASE_LINK_BEV  # no bev_frame in the file: base_link's grid
    save_calibration(tmp_path / "again.yaml", rig)
    assert load_rig(tmp_path / "again.yaml") == rig
    front = rig.cameras["cam_front"]  # tilted down: ground 3 m ahead is below the centre
    p = invert_transform(front.T_base_from_sensor) @ np.array([3.0, 0.0, 0.0, 1.0])
    u, v = (front.camera_matrix @ p[:3] / p[2])[:2]
    assert p[2] > 0 and 0 < u < 960 and 300 < v < 600


@pytest.mark.parametrize(
    ("text", "match"),
    [("cameras: {}", "no cameras"),
     ("cameras: {a/b: {translation: [0, 0, 1], rotation: [1, 0, 0, 0]}}", "free of '/'"),
     ("cameras: {c: {translation: [0, 0, 1], rotation: [1, 0, 0, 0]}}", "no intrinsics"),
     ("cameras: {c: {translation: [0, 0, 1], rotation: [1, 0, 0, 0], width: wide,"
      " intrinsics: [[1, 0, 1], [0, 1, 1], [0, 0, 1]]}}", "c.width: expected a positive"),
     ("cameras: {c: {translation: [0, 0, 1], rotation: [1, 0, 0, 0], height: 0,"
      " intrinsics: [[1, 0, 1], [0, 1, 1], [0, 0, 1]]}}", "c.height"),
     ("bev_frame: {translation: [0, 0], rotation: [1, 0, 0, 0]}\ncameras: {}",
      "bev_frame.translation")],
)  # fmt: skip
def test_bad_rig_files_say_what_is_wrong_in_one_line(tmp_path: Path, text: str, match: str):
    path = tmp_path / "rig.yaml"
    path.write_text(text)
    with pytest.raises(CalibrationError, match=match) as caught:
        load_rig(path)
    assert str(path) in str(caught.value) and "\n" not in str(caught.value)


def test_a_network_for_four_cameras_runs_forward_and_back() -> None:
    config = get_config("small").for_rig(ROBOT_CAMERAS)
    torch.manual_seed(0)
    model = build_model(config)
    assert tuple(model.encoder.layers[0].cross_attn.cams_embeds.shape) == (4, config.embed_dims)
    images = torch.randn(1, 4, 3, *config.input_size)
    lidar2img = torch.eye(4).expand(1, 4, 4, 4).clone()
    lidar2img[..., 0, 3] = 96.0
    logits, points = model(images, lidar2img, torch.ones(1, 4, dtype=torch.bool))[:2]
    assert logits.shape[-2:] == (config.num_queries, config.num_classes)
    assert points.shape[-3:] == (config.num_queries, config.num_points, 2)
    (logits.sum() + points.sum()).backward()
    assert model.encoder.layers[0].cross_attn.cams_embeds.grad is not None
    with pytest.raises(ModelConfigError, match="distinct"):
        config.for_rig(("cam_front", "cam_front"))


def test_per_camera_weights_of_another_rig_keep_shared_cameras_and_say_what_starts_fresh():
    six = build_model(get_config("small")).state_dict()
    names = ("CAM_FRONT", "cam_left", "cam_right", "CAM_BACK")
    torch.manual_seed(1)
    four = build_model(get_config("small").for_rig(names)).state_dict()
    weights, report = camera_weights(six, four, CAMERA_NAMES, names)
    (key,) = weights
    assert key.endswith("cams_embeds") and weights[key].shape == four[key].shape
    torch.testing.assert_close(weights[key][0], six[key][CAMERA_NAMES.index("CAM_FRONT")])
    torch.testing.assert_close(weights[key][3], six[key][CAMERA_NAMES.index("CAM_BACK")])
    torch.testing.assert_close(weights[key][1:3], four[key][1:3])  # fresh
    (line,) = report
    assert "(6, 128) -> (4, 128)" in line and "re-initialised for cameras cam_left, cam_right"
    assert "kept CAM_FRONT, CAM_BACK" in line


def test_checkpoints_record_their_bev_frame_and_older_ones_mean_lidar_top(tmp_path: Path):
    shipped = load_checkpoint(default_checkpoint())
    assert checkpoint_bev_frame(shipped) == LIDAR_TOP_BEV  # recorded since stage 18
    older = {k: v for k, v in shipped.items() if k != "bev_frame"}  # as stage 17 and before
    assert checkpoint_bev_frame(older) == LIDAR_TOP_BEV
    predictor = Predictor(default_checkpoint(), device="cpu", backend="eager")
    assert predictor.bev_frame == LIDAR_TOP_BEV and predictor.rig.camera_names == CAMERA_NAMES
    rig = load_rig(RIG_FILE)
    config = get_config("small").for_rig(rig.camera_names)
    path = save_checkpoint(
        tmp_path / "robot.pt", model_payload(build_model(config), config, rig.bev, rig)
    )
    robot = Predictor(path, device="cpu", backend="eager")
    assert robot.bev_frame == BASE_LINK_BEV and robot.rig == rig
    assert robot.camera_names == ROBOT_CAMERAS
    ckpt = load_checkpoint(path)
    ckpt["bev_frame"]["rotation"] = [2.0, 0.0, 0.0, 0.0]
    save_checkpoint(tmp_path / "bad.pt", ckpt)
    with pytest.raises(Exception, match=r"bad\.pt.*not a unit quaternion"):
        Predictor(tmp_path / "bad.pt", device="cpu", backend="eager")


def test_synth_renders_the_rigs_cameras_at_its_resolution(robot_root: Path) -> None:
    tables = robot_root / "v1.0-synth"
    sample_data = json.loads((tables / "sample_data.json").read_text())
    sizes = {(d["width"], d["height"]) for d in sample_data if d["fileformat"] == "jpg"}
    assert sizes == {(240, 150)}  # 960x600 at a quarter
    channels = {s["channel"] for s in json.loads((tables / "sensor.json").read_text())}
    assert channels == {*ROBOT_CAMERAS, "LIDAR_TOP"}
    dataset = MapDataset(robot_root, "v1.0-synth", camera_names=ROBOT_CAMERAS,
                         fit_size=(128, 192), use_cache=False)  # fmt: skip
    record = dataset.records[0]
    # the dataset's BEV frame (its LIDAR_TOP) is the rig's: base_link's grid
    np.testing.assert_allclose(record.T_ego_from_bev, BASE_LINK_BEV.T_base_from_sensor)
    rig = load_rig(RIG_FILE)
    K = record.intrinsics[ROBOT_CAMERAS.index("cam_rear")]
    focal = rig.cameras["cam_rear"].camera_matrix[0, 0] * SCALE
    np.testing.assert_allclose(K[0, 0], focal, rtol=0.02)  # the synthetic rig's jitter: 0.5 %
    sample = collate([dataset[0]])
    assert tuple(sample["images"].shape) == (1, 4, 3, 128, 192)  # 240x150 fitted: 192x120
    assert sample["gt_elements"][0], "no ground truth around the robot"
    with pytest.raises(Exception, match=r"no key frame of camera CAM_FRONT.*cam_front"):
        MapDataset(robot_root, "v1.0-synth", use_cache=False)


def test_train_for_the_rig_from_a_six_camera_model_then_evaluate(
    robot_root: Path, small_checkpoint: Path, tmp_path: Path, capsys
) -> None:
    out = tmp_path / "run"
    argv = ["--config", "small", "--dataroot", str(robot_root), "--version", "v1.0-synth",
            "--train-split", "all", "--val-split", "", "--out", str(out), "--device", "cpu",
            "--precision", "fp32", "--workers", "0", "--max-steps", "1", "--batch-size", "2",
            "--no-augment", "--rig", str(RIG_FILE),
            "--init-weights", str(small_checkpoint)]  # fmt: skip
    assert train_main(argv) == 0
    err = capsys.readouterr().err
    assert "encoder.layers.0.cross_attn.cams_embeds (6, 128) -> (4, 128)" in err
    assert "re-initialised for cameras cam_front, cam_left, cam_right, cam_rear" in err
    ckpt = load_checkpoint(out / "last.pt")
    assert tuple(ckpt["config"]["camera_names"]) == ROBOT_CAMERAS
    assert ckpt["bev_frame"]["name"] == "base_link" and list(ckpt["rig"]["cameras"]) == list(
        ROBOT_CAMERAS
    )
    start, after = load_checkpoint(small_checkpoint)["model"], ckpt["model"]
    key = "decoder.instance_embedding.weight"  # carried over, then one step of training
    assert float((after[key] - start[key]).abs().max()) < 0.05
    bad = [*argv[:-4], "--rig", str(tmp_path / "none.yaml")]
    bad[bad.index(str(out))] = str(tmp_path / "other")
    assert train_main(bad) == 2
    assert "does not exist" in capsys.readouterr().err
    results = tmp_path / "eval.json"
    assert eval_main(["--checkpoint", str(out / "last.pt"), "--dataroot", str(robot_root),
                      "--version", "v1.0-synth", "--split", "all", "--device", "cpu",
                      "--workers", "0", "--json", str(results)]) == 0  # fmt: skip
    table = json.loads(results.read_text())
    assert table["num_samples"] == 2 and 0.0 <= table["mAP"] <= 100.0
    assert sum(c["num_gt"] for c in table["classes"].values()) > 0


def test_the_nuscenes_rig_stays_the_default_everywhere(tmp_path: Path) -> None:
    assert get_config("nano").camera_names == CAMERA_NAMES
    nuscenes = load_calibration(REPO / "config" / "nuscenes_rig.yaml")
    assert nuscenes.camera_names == CAMERA_NAMES and nuscenes.bev.translation[0] == 0.943713


def write_three_camera_bag(path: Path, info_frame: str = "{camera}_optical_frame") -> None:
    """The issue's recording: /cam_front, /cam_left, /cam_right with their camera_info and
    /tf_static from base_link, no LiDAR frame (mountings from the four-camera rig)."""
    from geometry_msgs.msg import TransformStamped
    from sensor_msgs.msg import CameraInfo
    from tf2_msgs.msg import TFMessage

    from maptr_ros.bag.io import BagWriter
    from maptr_ros.frames import matrix_to_quaternion

    rig = load_rig(RIG_FILE)
    static = TFMessage()
    with BagWriter(path) as writer:
        for camera in ROBOT_CAMERAS[:3]:
            T = rig.cameras[camera].T_base_from_sensor
            tf = TransformStamped()
            tf.header.frame_id, tf.child_frame_id = "base_link", f"{camera}_optical_frame"
            t, r = tf.transform.translation, tf.transform.rotation
            t.x, t.y, t.z = (float(v) for v in T[:3, 3])
            r.w, r.x, r.y, r.z = (float(v) for v in matrix_to_quaternion(T[:3, :3]))
            static.transforms.append(tf)
        writer.write("/tf_static", static, 0)
        for camera in ROBOT_CAMERAS[:3]:
            cal = rig.cameras[camera]
            info = CameraInfo(width=cal.width, height=cal.height)
            info.k = [float(v) for v in cal.camera_matrix.reshape(-1)]
            info.header.frame_id = info_frame.format(camera=camera)
            writer.write(f"/{camera}/camera_info", info, 1)


def test_a_bag_without_a_lidar_frame_gives_its_cameras_rig(tmp_path: Path) -> None:
    from maptr_ros.bag.cli import main as bag_main
    from maptr_ros.bag.errors import BagError
    from maptr_ros.bag.recorded_rig import rig_from_bag

    write_three_camera_bag(tmp_path / "three")
    out = tmp_path / "r.yaml"
    assert bag_main(["calibration", str(tmp_path / "three"), "--out", str(out)]) == 0
    rig = load_rig(out)
    assert rig.camera_names == ROBOT_CAMERAS[:3] and rig.bev == BASE_LINK_BEV
    assert rig.camera_frame_id("cam_left") == "cam_left_optical_frame"
    robot = load_rig(RIG_FILE)
    for camera in rig.camera_names:
        np.testing.assert_allclose(
            rig.T_camera_from_bev(camera), robot.T_camera_from_bev(camera), atol=1e-9
        )
    write_three_camera_bag(tmp_path / "lost", info_frame="{camera}_link")
    with pytest.raises(BagError, match="no base_link -> cam_front_link") as caught:
        rig_from_bag(tmp_path / "lost")
    assert "\n" not in str(caught.value)


def test_maptr_bench_times_a_model_of_the_rig(tmp_path: Path, capsys) -> None:
    from maptr_ros.bench.inference import main as bench_main

    report = tmp_path / "bench.json"
    argv = ["--config", "small", "--rig", str(RIG_FILE), "--paths", "eager-fp32",
            "--repeats", "1", "--warmup", "1", "--top-ops", "0", "--no-node", "--peak-budget", "0",
            "--json", str(report)]  # fmt: skip
    assert bench_main(argv) == 0
    (path,) = json.loads(report.read_text())["paths"]
    assert path["error"] is None and path["total_ms"] > 0
    assert bench_main(["--rig", str(tmp_path / "none.yaml"), "--no-node"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_cameras_a_model_does_not_have_stop_the_node_with_what_to_do() -> None:
    from maptr_ros.ros.map_inference import MapInference

    predictor = Predictor(default_checkpoint(), device="cpu", backend="eager")  # nuScenes'
    rig = load_rig(RIG_FILE)
    inference = MapInference(predictor, rig.with_bev(predictor.bev_frame))
    with pytest.raises(CalibrationError, match=r"cam_front.*not cameras of the model.*--rig"):
        inference.check_cameras(["cam_front", "cam_left", "cam_right"])
    with pytest.raises(CalibrationError, match=r"CAM_FRONT.*not in the rig \(cam_front"):
        inference.check_cameras(["CAM_FRONT"])
