"""The training/evaluation dataset (contract 1), its augmentations and the image cache."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from nuscenes_tiny import VERSION, write_dataset

from maptr_ros.camera.preprocess import lidar2img_matrix, prepare_inputs, scale_image
from maptr_ros.classes import MapClass
from maptr_ros.data.augment import (
    AugmentConfig,
    grid_mask,
    perturb_extrinsics,
    photometric_distortion,
)
from maptr_ros.data.dataset import JoinedDataset, MapDataset, collate, element_targets
from maptr_ros.data.image_cache import ImageCache, read_rgb
from maptr_ros.elements import MapElement
from maptr_ros.frames import PC_RANGE, denormalize_bev
from maptr_ros.geometry import PERMUTATION_FILL, max_permutations

NO_AUG = AugmentConfig(photometric=False, gridmask=False)


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory: pytest.TempPathFactory):
    return write_dataset(tmp_path_factory.mktemp("tiny"), num_samples=2)


def test_sample_follows_the_contract(tiny_root, tmp_path):
    ds = MapDataset(tiny_root, VERSION, cache_dir=tmp_path / "cache")
    assert len(ds) == 2
    s = ds[0]
    assert s["images"].shape == (6, 3, 192, 320) and s["images"].dtype == torch.float32
    assert s["lidar2img"].shape == (6, 4, 4) and s["lidar2img"].dtype == torch.float32
    assert s["camera_mask"].dtype == torch.bool and bool(s["camera_mask"].all())
    m = len(s["gt_elements"])
    assert m > 0 and s["gt_labels"].shape == (m,) and s["gt_labels"].dtype == torch.int64
    p_max = max_permutations(20, "full")
    assert s["gt_pts"].shape == (m, p_max, 20, 2) and s["gt_pts"].dtype == torch.float32
    assert s["gt_perm_mask"].shape == (m, p_max)
    assert s["sample_token"] == ds.records[0].sample_token
    # The padding rows (180..191) are zero; the normalised image is not.
    assert float(s["images"][:, :, 180:].abs().max()) == 0.0
    assert float(s["images"][:, :, :180].abs().mean()) > 0.1


def test_projection_matches_the_scaled_image(tiny_root, tmp_path):
    ds = MapDataset(tiny_root, VERSION, cache_dir=tmp_path / "cache")
    rec = ds.records[0]
    lidar2img = ds[0]["lidar2img"].double().numpy()
    # A point 10 m ahead on the ground projects into CAM_FRONT at 0.2 x its full-size pixel.
    p = np.array([0.0, 10.0, -1.8, 1.0])
    cam = rec.T_camera_from_bev[0] @ p
    full = rec.intrinsics[0] @ cam[:3]
    q = lidar2img[0] @ p
    np.testing.assert_allclose(q[:2] / q[2], 0.2 * full[:2] / full[2], rtol=1e-6)


def test_targets_are_resampled_clamped_and_permuted():
    ring = np.array([[-1.0, 0.0], [1.0, 0.0], [1.0, 40.0], [-1.0, 40.0], [-1.0, 0.0]])
    line = np.array([[0.0, -50.0], [0.0, 10.0]])
    elements = [
        MapElement(int(MapClass.PED_CROSSING), ring, closed=True),
        MapElement(int(MapClass.DIVIDER), line),
    ]
    labels, pts, mask = element_targets(elements, "full")
    assert labels.tolist() == [1, 0]
    assert mask.sum(axis=1).tolist() == [38, 2]
    real = pts[mask]
    assert real.min() >= 0.0 and real.max() <= 1.0
    assert np.all(pts[~mask] == PERMUTATION_FILL)
    metres = denormalize_bev(pts[1, 0].astype(np.float64))
    assert np.isclose(metres[0, 1], PC_RANGE[1])  # clamped at the range edge
    np.testing.assert_allclose(np.diff(metres[:, 1])[7:], 60 / 19, rtol=1e-4)  # past the clamp
    _, pts_v2, mask_v2 = element_targets(elements, "v2")
    assert pts_v2.shape[1] == 19 and mask_v2.sum(axis=1).tolist() == [19, 2]
    assert element_targets([], "full")[1].shape == (0, 38, 20, 2)


def test_image_cache_hits_the_second_time(tiny_root, tmp_path):
    ds = MapDataset(tiny_root, VERSION, cache_dir=tmp_path / "cache")
    first = ds[1]["images"]
    assert (ds.cache.hits, ds.cache.misses) == (0, 6)
    again = MapDataset(tiny_root, VERSION, cache_dir=tmp_path / "cache")
    second = again[1]["images"]
    assert (again.cache.hits, again.cache.misses) == (6, 0)
    torch.testing.assert_close(first, second)  # PNG is lossless
    uncached = MapDataset(tiny_root, VERSION, use_cache=False)[1]["images"]
    torch.testing.assert_close(first, uncached)


def test_npy_cache_format(tiny_root, tmp_path):
    path = MapDataset(tiny_root, VERSION, cache_dir=tmp_path).records[0].image_paths[0]
    cache = ImageCache(tmp_path / "npy", fmt="npy")
    a, b = cache.load(path, (320, 180)), cache.load(path, (320, 180))
    assert (cache.hits, cache.misses) == (1, 1)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, scale_image(read_rgb(path), 0.2))
    assert a.shape == (180, 320, 3) and a.dtype == np.uint8


def test_augmentations_keep_shapes_and_change_pixels(tiny_root, tmp_path):
    plain = MapDataset(tiny_root, VERSION, cache_dir=tmp_path, augment=NO_AUG)[0]
    torch.manual_seed(0)
    aug = AugmentConfig(gridmask_prob=1.0, extrinsic_noise_rotation=0.02)
    train = MapDataset(tiny_root, VERSION, cache_dir=tmp_path, train=True, augment=aug)[0]
    for key in ("images", "lidar2img", "camera_mask", "gt_pts", "gt_perm_mask"):
        assert train[key].shape == plain[key].shape, key
    assert not torch.allclose(train["images"], plain["images"])
    assert not torch.allclose(train["lidar2img"], plain["lidar2img"])
    torch.testing.assert_close(train["gt_pts"], plain["gt_pts"])


def test_reseed_makes_augmentation_repeatable(tiny_root, tmp_path):
    aug = AugmentConfig(gridmask_prob=1.0, extrinsic_noise_rotation=0.02, camera_dropout=0.3)
    dataset = MapDataset(tiny_root, VERSION, cache_dir=tmp_path, train=True, augment=aug)
    dataset.reseed(7)
    first = dataset[0]
    dataset[0]  # advances the generator
    dataset.reseed(7)
    again = dataset[0]
    for key in ("images", "lidar2img", "camera_mask"):
        torch.testing.assert_close(first[key], again[key])
    dataset.reseed(8)
    assert not torch.allclose(dataset[0]["images"], first["images"])


def test_joined_dataset_indexes_both_and_forwards_reseed(tiny_root, tmp_path):
    other = write_dataset(tmp_path / "other", num_samples=3, yaw=0.4)
    aug = AugmentConfig(gridmask_prob=1.0, extrinsic_noise_rotation=0.02)
    first = MapDataset(tiny_root, VERSION, cache_dir=tmp_path, train=True, augment=aug)
    second = MapDataset(other, VERSION, cache_dir=tmp_path, train=True, augment=aug)
    joined = JoinedDataset([first, second])
    assert len(joined) == 5
    assert joined[1]["sample_token"] == first.records[1].sample_token
    assert joined[3]["sample_token"] == second.records[1].sample_token
    # The trainer reseeds before every sample: the same seed gives the same augmentation
    # in the second dataset too (its own generator would have moved on).
    joined.reseed(7)
    once = joined[4]
    joined[4]
    joined.reseed(7)
    again = joined[4]
    for key in ("images", "lidar2img"):
        torch.testing.assert_close(once[key], again[key])


def test_camera_dropout_zeroes_images_and_keeps_one(tiny_root, tmp_path):
    torch.manual_seed(1)
    ds = MapDataset(
        tiny_root,
        VERSION,
        cache_dir=tmp_path,
        augment=AugmentConfig(False, False, camera_dropout=1.0),
    )
    s = ds[0]
    assert int(s["camera_mask"].sum()) == 1
    dropped = ~s["camera_mask"]
    assert float(s["images"][dropped].abs().max()) == 0.0
    assert float(s["images"][~dropped].abs().max()) > 0.0


def test_camera_subset_and_collate(tiny_root, tmp_path):
    ds = MapDataset(tiny_root, VERSION, cache_dir=tmp_path, camera_names=("CAM_FRONT",))
    batch = collate([ds[0], ds[1]])
    assert batch["images"].shape == (2, 1, 3, 192, 320)
    assert batch["lidar2img"].shape == (2, 1, 4, 4) and batch["camera_mask"].shape == (2, 1)
    assert len(batch["gt_pts"]) == 2 and len(batch["gt_elements"]) == 2
    assert batch["sample_token"] == [r.sample_token for r in ds.records]


def test_photometric_distortion_keeps_shape_and_varies():
    rng = np.random.default_rng(3)
    img = rng.uniform(0, 255, (18, 32, 3)).astype(np.float32)
    outs = [photometric_distortion(img, rng) for _ in range(8)]
    assert all(o.shape == img.shape and o.dtype == np.float32 for o in outs)
    assert sum(not np.allclose(o, img, atol=1e-3) for o in outs) >= 4


def test_grid_mask_keeps_stripes():
    rng = np.random.default_rng(0)
    imgs = np.ones((2, 3, 64, 96), dtype=np.float32)
    out = grid_mask(imgs, rng, prob=1.0)
    assert out.shape == imgs.shape
    kept = out[0, 0] > 0
    assert 0.0 < kept.mean() < 1.0
    # One mask for all images and channels; kept pixels form full rows or full columns.
    assert np.array_equal(out[0], out[1]) and np.array_equal(out[0, 0], out[0, 2])
    full_rows, full_cols = kept.all(axis=1), kept.all(axis=0)
    assert np.array_equal(kept, full_rows[:, None] | full_cols[None, :])
    assert grid_mask(imgs, rng, prob=0.0) is imgs


def test_perturb_extrinsics_is_rigid_and_sized():
    rng = np.random.default_rng(0)
    t = np.stack([np.eye(4)] * 6)
    noisy = perturb_extrinsics(t, rng, 0.1, 0.01)
    rot = noisy[:, :3, :3]
    np.testing.assert_allclose(rot @ rot.transpose(0, 2, 1), np.stack([np.eye(3)] * 6), atol=1e-12)
    assert 0.0 < np.abs(noisy[:, :3, 3]).mean() < 0.5
    angles = np.arccos(np.clip((np.trace(rot, axis1=1, axis2=2) - 1) / 2, -1, 1))
    assert np.all(angles < 0.1)
    np.testing.assert_array_equal(perturb_extrinsics(t, rng, 0.0, 0.0), t)


def test_data_loader_with_a_worker(tiny_root, tmp_path):
    from torch.utils.data import DataLoader

    ds = MapDataset(tiny_root, VERSION, cache_dir=tmp_path, train=True)
    (batch,) = list(DataLoader(ds, batch_size=2, collate_fn=collate, num_workers=1))
    assert batch["images"].shape == (2, 6, 3, 192, 320)


def test_prepare_inputs_matches_the_dataset(tiny_root, tmp_path):
    ds = MapDataset(tiny_root, VERSION, cache_dir=tmp_path, augment=NO_AUG, preload_gt=False)
    rec = ds.records[0]
    raw = [read_rgb(p) for p in rec.image_paths]
    images, lidar2img, mask = prepare_inputs(raw, rec.intrinsics, rec.T_camera_from_bev)
    s = ds[0]
    np.testing.assert_allclose(images, s["images"].numpy(), atol=1e-6)
    np.testing.assert_allclose(lidar2img, s["lidar2img"].numpy(), rtol=1e-6)
    assert mask.all()
    raw[3] = None
    images, lidar2img, mask = prepare_inputs(raw, rec.intrinsics, rec.T_camera_from_bev)
    assert mask.tolist() == [True, True, True, False, True, True]
    assert float(np.abs(images[3]).max()) == 0.0
    np.testing.assert_allclose(lidar2img[3], s["lidar2img"][3].numpy(), rtol=1e-6)


def test_image_size_overrides_the_scale(tmp_path):
    # A dataset stored at 320x180 (like a synthetic one written at scale 0.2).
    root = write_dataset(tmp_path / "small", num_samples=1, image_size=(320, 180))
    ds = MapDataset(root, VERSION, cache_dir=tmp_path / "c", image_size=(320, 180))
    s = ds[0]
    assert s["images"].shape == (6, 3, 192, 320)
    rec = ds.records[0]
    # The tables hold intrinsics of the stored 320x180 images: no further scaling.
    expected = lidar2img_matrix(
        rec.intrinsics[0], rec.T_camera_from_bev[0], (320, 180), (320, 180)
    )
    np.testing.assert_allclose(s["lidar2img"][0].numpy(), expected, rtol=1e-6)
    shrunk = MapDataset(root, VERSION, cache_dir=tmp_path / "c", image_scale=0.5)[0]
    assert shrunk["images"].shape == (6, 3, 96, 160)


def test_cache_checks_the_recorded_image_size(tiny_root, tmp_path):
    path = MapDataset(tiny_root, VERSION, cache_dir=tmp_path).records[0].image_paths[0]
    with pytest.raises(ValueError, match="record says 800x450"):
        ImageCache(tmp_path / "chk").load(path, (320, 180), source_size=(800, 450))
    small = ImageCache(tmp_path / "chk").load(path, (32, 18), source_size=(1600, 900))
    assert small.shape == (18, 32, 3)


def test_fast_jpeg_decode_is_close_and_cached_apart(tmp_path):
    from maptr_ros.camera.preprocess import jpeg_reduction

    assert jpeg_reduction((1600, 900), (320, 180)) == 1  # a box of 5: no 2 x 2 step
    assert jpeg_reduction((1600, 900), (400, 225)) == 4  # a box of 4
    assert jpeg_reduction((1600, 900), (192, 108)) == 4  # two halvings, then area
    assert jpeg_reduction((1600, 900), (800, 450), "bilinear") == 2
    assert jpeg_reduction((1600, 900), (320, 180), "bilinear") == 1
    assert jpeg_reduction((320, 180), (320, 180)) == 1
    # A smooth picture, like a camera image (the fixture's blocky noise is not).
    yy, xx = np.mgrid[0:900, 0:1600]
    smooth = np.stack([xx * 0.15, yy * 0.25, (xx + yy) * 0.1], -1).astype(np.uint8)
    path = tmp_path / "smooth.jpg"
    cv2.imwrite(str(path), smooth)
    full = ImageCache(tmp_path / "c").load(path, (192, 108), source_size=(1600, 900))
    fast_cache = ImageCache(tmp_path / "c", fast_jpeg=True)
    fast = fast_cache.load(path, (192, 108), source_size=(1600, 900))
    assert fast_cache.misses == 1  # not served the full decode's file
    assert np.abs(fast.astype(int) - full.astype(int)).mean() < 1.5


def test_resize_filters_are_cached_apart(tmp_path):
    image = np.random.default_rng(3).integers(0, 256, (900, 1600, 3), dtype=np.uint8)
    path = tmp_path / "noise.png"
    cv2.imwrite(str(path), image)
    cache = ImageCache(tmp_path / "c")
    area = cache.load(path, (320, 180))
    bilinear = cache.load(path, (320, 180), resize_filter="bilinear")
    assert cache.misses == 2  # the bilinear image is not served the area image's file
    rgb = image[..., ::-1]
    np.testing.assert_array_equal(bilinear, rgb[2::5, 2::5])  # 1/5: taps on pixels
    np.testing.assert_array_equal(area, cv2.resize(rgb, (320, 180), interpolation=cv2.INTER_AREA))
    assert np.array_equal(cache.load(path, (320, 180), resize_filter="bilinear"), bilinear)
    assert cache.hits == 1


def test_records_and_ground_truth_are_cached(tmp_path):
    root = write_dataset(tmp_path / "data", num_samples=2, image_size=(160, 90))
    cache = tmp_path / "cache"
    first = MapDataset(root, VERSION, cache_dir=cache, image_scale=1.0)
    assert len(list((cache / "records").glob("records_*.npz"))) == 1
    assert len(list((cache / "records").glob("gt_*.json"))) == 1
    # The devkit needs this table, the cache does not: a second dataset reads no table.
    (root / VERSION / "sample_annotation.json").unlink()
    again = MapDataset(root, VERSION, cache_dir=cache, image_scale=1.0)
    for a, b in zip(first.records, again.records, strict=True):
        assert a.sample_token == b.sample_token and a.image_paths == b.image_paths
        np.testing.assert_array_equal(a.T_camera_from_bev, b.T_camera_from_bev)
        assert a.image_sizes == b.image_sizes and a.timestamp == b.timestamp
    for i in range(len(first)):
        ga, gb = first.ground_truth(i), again.ground_truth(i)
        assert [e.class_id for e in ga] == [e.class_id for e in gb]
        assert all(
            np.allclose(x.pts_bev, y.pts_bev) and x.closed == y.closed
            for x, y in zip(ga, gb, strict=True)
        )
    torch.testing.assert_close(first[1]["gt_pts"], again[1]["gt_pts"])
    # A changed table invalidates the cache: the tables are read again (and now fail).
    sample_json = root / VERSION / "sample.json"
    sample_json.write_text(sample_json.read_text() + "\n")
    with pytest.raises(FileNotFoundError):
        MapDataset(root, VERSION, cache_dir=cache, image_scale=1.0)


def test_samples_carry_the_ego_motion_as_can_bus(tiny_root, tmp_path):
    from maptr_ros.can_bus import yaw_of

    ds = MapDataset(tiny_root, VERSION, cache_dir=tmp_path / "cache")
    first, second = ds[0]["can_bus"], ds[1]["can_bus"]
    assert first.shape == (18,) and first.dtype == torch.float32
    rec0, rec1 = ds.records[0], ds.records[1]
    # The quaternion as the dataset stores it, position and yaw in degrees zeroed.
    np.testing.assert_allclose(first[3:7].numpy(), rec0.ego_rotation_wxyz, atol=1e-6)
    assert float(first[0:3].abs().max()) == 0.0 and float(first[17]) == 0.0
    assert float(first[16]) == pytest.approx(
        yaw_of(rec0.T_global_from_ego[:3, :3]) % (2 * np.pi), abs=1e-5
    )
    # The first key frame of a scene is at rest; the next one moves with the ego poses.
    assert float(first[13:16].abs().max()) == 0.0
    dt = (rec1.timestamp - rec0.timestamp) * 1e-6
    step = rec1.T_global_from_ego[:3, 3] - rec0.T_global_from_ego[:3, 3]
    speed = np.linalg.norm(step) / dt
    assert float(second[13:16].norm()) == pytest.approx(speed, rel=1e-4)
    batch = collate([ds[0], ds[1]])
    assert batch["can_bus"].shape == (2, 18)
