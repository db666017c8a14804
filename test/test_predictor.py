"""Predictor: checkpoint round trip, preprocessing equal to the dataset's, error cases."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from nuscenes_tiny import VERSION, write_dataset

from maptr_ros.checkpoint import model_payload, save_checkpoint
from maptr_ros.data.dataset import MapDataset, collate
from maptr_ros.data.image_cache import read_rgb
from maptr_ros.model import build_model, get_config
from maptr_ros.runtime.predictor import CameraView, CheckpointError, Predictor, PredictorError


@pytest.fixture(scope="module")
def small_ckpt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    config = get_config("small")
    path = tmp_path_factory.mktemp("ckpt") / "small.pt"
    save_checkpoint(path, model_payload(build_model(config), config))
    return path


def camera_views(images, intrinsics, T_camera_from_bev, cameras) -> dict[str, CameraView]:
    """The views of the cameras that have an image (None: missing)."""
    return {
        name: CameraView(image, k, t)
        for name, image, k, t in zip(cameras, images, intrinsics, T_camera_from_bev, strict=True)
        if image is not None
    }


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("tiny"), num_samples=1)


def test_predict_matches_the_dataset_pipeline(small_ckpt, tiny_root):
    predictor = Predictor(small_ckpt, device="cpu")
    config = predictor.config
    assert config.name == "small"
    dataset = MapDataset(
        tiny_root, VERSION, image_scale=config.image_scale, use_cache=False, train=False
    )
    record = dataset.records[0]
    images = [read_rgb(p) for p in record.image_paths]
    views = camera_views(
        images, record.intrinsics, record.T_camera_from_bev, predictor.camera_names
    )
    inputs = predictor.preprocess(views)
    sample = dataset[0]
    assert inputs[0].shape == (1, 6, 3, *config.input_size)
    torch.testing.assert_close(inputs[0][0], sample["images"], atol=1e-5, rtol=0)
    torch.testing.assert_close(inputs[1][0], sample["lidar2img"], atol=1e-3, rtol=1e-5)
    elements = predictor.predict(views)
    batched = predictor.predict_batch(collate([sample]))
    assert len(elements) == 50 and len(batched) == 1 and len(batched[0]) == 50
    for a, b in zip(elements, batched[0], strict=True):
        assert a.class_id == b.class_id
        np.testing.assert_allclose(a.pts_bev, b.pts_bev, atol=1e-3)
    pts = np.stack([e.pts_bev for e in elements])
    assert pts.shape == (50, 20, 2)
    assert np.all(np.abs(pts[..., 0]) <= 15.0) and np.all(np.abs(pts[..., 1]) <= 30.0)
    scores = [e.score for e in elements]
    assert scores == sorted(scores, reverse=True)
    kept = predictor.predict(views, score_threshold=float(np.median(scores)))
    assert 0 < len(kept) < 50


def test_missing_cameras_any_resolution_and_bad_inputs(small_ckpt, tiny_root):
    predictor = Predictor(small_ckpt, device="cpu", config="small")
    dataset = MapDataset(tiny_root, VERSION, use_cache=False)
    record = dataset.records[0]
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (300, 533, 3), dtype=np.uint8) for _ in range(6)]
    k_small = record.intrinsics / 3.0
    k_small[:, 2, 2] = 1.0
    images[3] = None  # CAM_BACK missing
    cameras = predictor.camera_names
    views = camera_views(images, k_small, record.T_camera_from_bev, cameras)
    imgs, lidar2img, mask = predictor.preprocess(views)
    assert mask[0].tolist() == [True, True, True, False, True, True]
    assert float(imgs[0, 3].abs().sum()) == 0.0
    # A 1/3-size image with 1/3 intrinsics projects like the full one scaled the same.
    full_images = [read_rgb(p) for p in record.image_paths]
    full = predictor.preprocess(
        camera_views(full_images, record.intrinsics, record.T_camera_from_bev, cameras)
    )
    torch.testing.assert_close(lidar2img[0, 0], full[1][0, 0], rtol=5e-3, atol=0.5)
    # The same small image with the full-size intrinsics and their size: the same lidar2img
    # as the full image, exactly.
    front = CameraView(images[0], record.intrinsics[0], record.T_camera_from_bev[0], (1600, 900))
    exact = predictor.preprocess({"CAM_FRONT": front})
    torch.testing.assert_close(exact[1][0, 0], full[1][0, 0], rtol=0, atol=0)
    assert len(predictor.predict(views)) == 50
    with pytest.raises(PredictorError, match="CAM_SIDE are not cameras of the model"):
        predictor.predict({**views, "CAM_SIDE": views["CAM_FRONT"]})
    with pytest.raises(PredictorError, match="uint8"):
        float_front = CameraView(images[0].astype(np.float32), k_small[0], np.eye(4))
        predictor.predict({"CAM_FRONT": float_front})
    with pytest.raises(PredictorError, match="CAM_FRONT intrinsics: expected shape"):
        predictor.predict({"CAM_FRONT": CameraView(images[0], np.eye(4), np.eye(4))})
    with pytest.raises(PredictorError, match="no camera"):
        predictor.predict({})


def test_checkpoint_errors(small_ckpt, tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        Predictor(tmp_path / "nope.pt", device="cpu")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(small_ckpt.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="cannot read"):
        Predictor(corrupt, device="cpu")
    with pytest.raises(CheckpointError, match="trained with config 'small', not 'nano'"):
        Predictor(small_ckpt, device="cpu", config="nano")
    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {}}, foreign)
    with pytest.raises(CheckpointError, match="lacks model, config, class_names"):
        Predictor(foreign, device="cpu")
    payload = torch.load(small_ckpt, weights_only=True)
    payload["config"]["embed_dims"] = 64  # weights of another shape than the config says
    mismatched = tmp_path / "mismatched.pt"
    torch.save(payload, mismatched)
    with pytest.raises(CheckpointError, match="weights do not fit"):
        Predictor(mismatched, device="cpu")
    with pytest.raises(PredictorError, match="fp16"):
        Predictor(small_ckpt, device="cpu", precision="fp16")
