"""The camera-appearance augmentations (``maptr_ros.data.augment``): each deterministic under
a seed, shape and dtype kept, off by default and then drawing nothing."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
import torch
from nuscenes_tiny import VERSION, write_dataset

from maptr_ros.camera.preprocess import resize_image
from maptr_ros.data.augment import (
    CAMERA_ROBUST,
    AugmentConfig,
    camera_appearance,
    camera_source_image,
)
from maptr_ros.data.dataset import MapDataset
from maptr_ros.data.image_cache import read_rgb
from maptr_ros.model.config import get_config
from maptr_ros.training.config import TrainConfig
from maptr_ros.training.trainer import build_datasets

OFF = AugmentConfig(photometric=False, gridmask=False)
ONE_AT_A_TIME = {
    "jpeg": dataclasses.replace(OFF, jpeg_prob=1.0, jpeg_quality_range=(40, 50)),
    "blur": dataclasses.replace(OFF, blur_prob=1.0),
    "exposure": dataclasses.replace(OFF, exposure_prob=1.0, exposure_range=(0.5, 0.7)),
    "white_balance": dataclasses.replace(OFF, white_balance_prob=1.0),
    "noise": dataclasses.replace(OFF, noise_prob=1.0),
}


def picture(width: int = 192, height: int = 108) -> np.ndarray:
    """A camera-like RGB picture: smooth shading with edges (a road, markings)."""
    yy, xx = np.mgrid[0:height, 0:width]
    img = np.stack([60 + xx * 0.3, 80 + yy * 0.6, 90 + (xx + yy) * 0.2], -1)
    img[height // 2 :, width // 3 : width // 3 + 3] = 230  # a bright line
    return np.clip(img, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("name", sorted(ONE_AT_A_TIME))
def test_each_camera_augmentation_is_seeded_and_keeps_shape(name):
    config, image = ONE_AT_A_TIME[name], picture()
    first = camera_appearance(image, np.random.default_rng(5), config)
    again = camera_appearance(image, np.random.default_rng(5), config)
    other = camera_appearance(image, np.random.default_rng(6), config)
    assert first.shape == image.shape and first.dtype == np.uint8
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, image)
    if name != "blur":  # one sigma range, smooth picture: seeds may blur alike
        assert not np.array_equal(first, other)


def test_exposure_and_white_balance_move_the_right_way():
    image = picture()
    brighter = camera_appearance(image, np.random.default_rng(0), ONE_AT_A_TIME["exposure"])
    assert brighter.astype(float).mean() > image.astype(float).mean() + 10
    warm = dataclasses.replace(OFF, white_balance_prob=1.0, white_balance_range=0.3)
    out = camera_appearance(image, np.random.default_rng(0), warm).astype(int)
    assert np.abs(out[..., 1] - image[..., 1]).max() == 0  # green is the reference
    assert np.abs(out[..., [0, 2]] - image[..., [0, 2]]).mean() > 1


def test_off_draws_nothing_and_changes_nothing():
    rng = np.random.default_rng(3)
    state = rng.bit_generator.state
    image = picture()
    assert not AugmentConfig().camera_appearance
    assert camera_appearance(image, rng, AugmentConfig()) is not None
    np.testing.assert_array_equal(camera_appearance(image, rng, AugmentConfig()), image)
    assert rng.bit_generator.state == state


def test_a_camera_of_another_resolution_is_seeded_and_close(tmp_path):
    big = resize_image(picture(400, 225), (1600, 900))
    path = tmp_path / "camera.jpg"
    cv2.imwrite(str(path), big[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
    decodes = []

    def decode(reduction: int) -> np.ndarray:
        decodes.append(reduction)
        return read_rgb(path, reduction)

    out = [
        camera_source_image(decode, (1600, 900), (192, 108), np.random.default_rng(s), OFF)
        for s in (1, 1, *range(2, 12))
    ]
    assert all(o.shape == (108, 192, 3) and o.dtype == np.uint8 for o in out)
    np.testing.assert_array_equal(out[0], out[1])
    assert set(decodes) <= {1, 2, 4} and len(set(decodes)) > 1  # random DCT reductions
    plain = resize_image(read_rgb(path), (192, 108))
    for o in out:
        assert np.abs(o.astype(int) - plain).mean() < 3.0  # the same view, another camera


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory: pytest.TempPathFactory):
    return write_dataset(tmp_path_factory.mktemp("tiny"), num_samples=1)


def test_the_robust_preset_in_the_dataset_is_seeded_and_keeps_the_contract(tiny_root, tmp_path):
    plain = MapDataset(tiny_root, VERSION, cache_dir=tmp_path, augment=OFF)[0]
    robust = MapDataset(tiny_root, VERSION, cache_dir=tmp_path, train=True, augment=CAMERA_ROBUST)
    robust.reseed(11)
    first = robust[0]
    robust.reseed(11)
    torch.testing.assert_close(robust[0]["images"], first["images"])
    for key in ("images", "lidar2img", "camera_mask", "gt_pts"):
        assert first[key].shape == plain[key].shape and first[key].dtype == plain[key].dtype
    assert not torch.allclose(first["images"], plain["images"])


def test_train_config_camera_robust_selects_the_preset(tiny_root):
    cfg = TrainConfig(
        dataroot=str(tiny_root),
        version=VERSION,
        train_split="all",
        val_split="",
        camera_robust=True,
    )
    train_set, _ = build_datasets(cfg, get_config("nano"))
    assert train_set.augment == CAMERA_ROBUST
    plain_set, _ = build_datasets(cfg.replace(camera_robust=False), get_config("nano"))
    assert plain_set.augment == AugmentConfig()
