"""MapTRv2's dense targets: BEV and PV segmentation and depth, and the dataset delivering them."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
import torch
from nuscenes_tiny import VERSION, write_dataset

from maptr_ros.classes import NUM_CLASSES, MapClass
from maptr_ros.data.augment import AugmentConfig
from maptr_ros.data.dataset import MapDataset, collate
from maptr_ros.data.dense_targets import (
    DenseTargetConfig,
    bev_line_width,
    bev_segmentation,
    depth_targets,
    pv_segmentation,
)
from maptr_ros.data.synth.config import SynthConfig
from maptr_ros.data.synth.writer import generate_dataset, plan_scene
from maptr_ros.elements import MapElement
from maptr_ros.frames import PC_RANGE, invert_transform, normalize_bev
from maptr_ros.model.config import get_config
from maptr_ros.model.gkt import bev_cell_centres

NO_AUG = AugmentConfig(photometric=False, gridmask=False)
SYNTH = SynthConfig(scenes=1, seed=1, scene_seconds=1.0, image_scale=0.2, night_fraction=0.0)
NANO = get_config("nano")
#: A finer feature grid than nano's 6 x 10 over the same 192 x 320 input: stride 8 pixels.
FINE = DenseTargetConfig(bev_size=(80, 40), feature_size=(24, 40), input_size=(192, 320))


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory: pytest.TempPathFactory):
    return generate_dataset(tmp_path_factory.mktemp("synth") / "ds", SYNTH, progress=False)


def _dataset(root, tmp_path, dense: DenseTargetConfig | None, **kwargs) -> MapDataset:
    return MapDataset(
        root,
        SYNTH.version,
        image_size=NANO.image_size,
        cache_dir=tmp_path,
        dense_targets=dense,
        augment=kwargs.pop("augment", NO_AUG),
        **kwargs,
    )


# --------------------------------------------------------------------------------------------
# BEV


def test_bev_raster_cells_are_the_elements_cells_of_the_network_grid():
    bev_h, bev_w = 80, 40  # nano: 0.75 m cells
    line = MapElement(int(MapClass.BOUNDARY), np.array([[-10.3, -25.2], [3.1, 0.4], [12.2, 21.7]]))
    seg = bev_segmentation([line], bev_h, bev_w)
    assert seg.shape == (NUM_CLASSES, bev_h, bev_w) and seg.dtype == np.uint8
    assert seg[MapClass.DIVIDER].sum() == 0 and seg[MapClass.PED_CROSSING].sum() == 0
    band = seg[MapClass.BOUNDARY]
    # The element is steeper than 45 degrees: in every row it crosses, the cell it passes at
    # the row's centre (row from the rear, column from the left, from the normalised
    # coordinates, as the network indexes its grid) is set, and at most one more.
    norm = normalize_bev(line.pts_bev)
    rows = np.arange(int(norm[0, 1] * bev_h) + 1, int(norm[-1, 1] * bev_h))
    x_norm = np.interp((rows + 0.5) / bev_h, norm[:, 1], norm[:, 0])
    x_cells = x_norm * bev_w
    cols = x_cells.astype(int)
    clear = np.abs(x_cells - np.round(x_cells)) > 0.1  # not on a cell border
    assert band[rows[clear], cols[clear]].all()
    # On a border, OpenCV's fixed-point line (1/8 pixel) may take either neighbour.
    near = np.round(x_cells[~clear]).astype(int)
    assert (band[rows[~clear], near - 1] | band[rows[~clear], near]).all()
    assert band[rows].sum(axis=1).max() <= 2 and band.sum() <= len(rows) + 4
    # Every set cell q = row * W + col has its centre, on the network's own grid, next to
    # the element.
    centres, _ = bev_cell_centres(bev_h, bev_w, PC_RANGE)
    q = np.flatnonzero(band.ravel())
    t = np.linspace(0.0, 1.0, 400)[:, None]
    pts = np.concatenate(
        [a + t * (b - a) for a, b in zip(line.pts_bev, line.pts_bev[1:], strict=False)]
    )
    dist = np.min(np.linalg.norm(centres.numpy()[q][:, None] - pts[None], axis=2), axis=1)
    assert dist.max() < 0.75
    # A raster with row 0 at the front would not hold the element.
    assert not band[bev_h - 1 - rows, cols].all()


def test_crossings_are_outlines_and_lines_are_about_a_metre_wide():
    ring = np.array([[2.0, 5.0], [10.0, 5.0], [10.0, 9.0], [2.0, 9.0], [2.0, 5.0]])
    crossing = MapElement(int(MapClass.PED_CROSSING), ring, closed=True)
    assert bev_line_width(200, 100) == 3 and bev_line_width(80, 40) == 1
    assert bev_line_width(400, 200) == 7  # 0.15 m cells: 1.05 m
    seg = bev_segmentation([crossing], 200, 100)  # MapTRv2's 0.3 m grid
    band = seg[MapClass.PED_CROSSING]
    row = int((7.0 + 30.0) / 0.3)  # y = 7 m: the crossing's middle
    hit = np.flatnonzero(band[row])
    left, right = hit[hit < 60], hit[hit >= 60]  # the sides at x = 2 m and x = 10 m
    assert len(left) == len(right) == 3  # 0.9 m
    assert left[1] == int((2.0 + 15.0) / 0.3) and right[1] == int((10.0 + 15.0) / 0.3)
    assert band[row, int((6.0 + 15.0) / 0.3)] == 0  # inside the ring: not filled
    assert band[int((5.0 + 30.0) / 0.3), int((6.0 + 15.0) / 0.3)] == 1  # on its lower edge
    with pytest.raises(ValueError, match="odd"):
        bev_segmentation([crossing], 200, 100, width_px=2)


# --------------------------------------------------------------------------------------------
# PV and depth on one synthetic scene


def _paint_centres(config: SynthConfig, index: int) -> tuple[np.ndarray, np.ndarray]:
    """Centres ``(S, 2)`` of the divider paint strips of scene ``index`` and 1 m beside them,
    global map metres."""
    plan = plan_scene(config, index)
    strips = [p.outline for d in plan.world.dividers for p in d.paint]
    centres = np.array([o.mean(axis=0) for o in strips])
    axes = np.array([o[len(o) // 2 - 1] - o[0] for o in strips])
    side = np.stack([-axes[:, 1], axes[:, 0]], 1) / np.linalg.norm(axes, axis=1)[:, None]
    return centres + plan.offset, centres + side + plan.offset


def _pixels(lidar2img: np.ndarray, T_global_from_bev: np.ndarray, xy_global: np.ndarray):
    """Pixels ``(N, 2)``, depth ``(N,)`` of ground points (global z = 0) and their BEV xy."""
    glob = np.concatenate([xy_global, np.zeros((len(xy_global), 1))], 1)
    bev = glob @ invert_transform(T_global_from_bev)[:3, :3].T
    bev += invert_transform(T_global_from_bev)[:3, 3]
    p = bev @ lidar2img[:3, :3].T + lidar2img[:3, 3]
    return p[:, :2] / p[:, 2:3], p[:, 2], bev[:, :2]


def test_painted_divider_pixels_fall_on_pv_target_cells(synth_root, tmp_path):
    ds = _dataset(synth_root, tmp_path, FINE)
    centres, beside = _paint_centres(SYNTH, 0)
    hits, total, paint_v, asphalt_v = 0, 0, [], []
    for index in range(len(ds)):
        s, rec = ds[index], ds.records[index]
        pv = s["gt_pv_seg"][:, MapClass.DIVIDER].numpy()
        lidar2img = s["lidar2img"].double().numpy()
        for cam in range(len(lidar2img)):
            img = cv2.imread(rec.image_paths[cam], cv2.IMREAD_GRAYSCALE).astype(float)
            uv, depth, bev = _pixels(lidar2img[cam], rec.T_global_from_bev, centres)
            uv_b, depth_b, _ = _pixels(lidar2img[cam], rec.T_global_from_bev, beside)
            inside = (np.abs(bev[:, 0]) < 14.0) & (np.abs(bev[:, 1]) < 29.0)
            seen = (
                inside
                & (depth > 3.0)
                & (depth < 15.0)
                & (depth_b > 3.0)
                & np.all((uv >= 0) & (uv < [320, 180]), axis=1)
                & np.all((uv_b >= 0) & (uv_b < [320, 180]), axis=1)
            )
            for (u, v), (ub, vb) in zip(
                np.round(uv[seen]).astype(int), np.round(uv_b[seen]), strict=True
            ):
                paint_v.append(img[v, u])
                asphalt_v.append(img[int(vb), int(ub)])
                hits += int(pv[cam, v // 8, u // 8])
                total += 1
    assert total >= 20
    # The pixels are paint (bright against the asphalt a metre beside) ...
    assert np.median(np.array(paint_v) - np.array(asphalt_v)) > 30
    # ... and their feature cells (8 px) are marked as dividers.
    assert hits / total > 0.95, (hits, total)
    # Not everything is marked.
    assert 0.005 < float(s["gt_pv_seg"].float().mean()) < 0.2


def test_depth_of_ground_points_is_the_analytic_ground_depth(synth_root, tmp_path):
    ds = _dataset(synth_root, tmp_path, None)
    rec = ds.records[0]
    pts = ds.reader.lidar_points(rec)
    glob = pts @ rec.T_global_from_bev[:3, :3].T + rec.T_global_from_bev[:3, 3]
    ground = pts[np.abs(glob[:, 2]) < 1e-3]
    lidar2img = ds[0]["lidar2img"].double().numpy()
    depth = depth_targets(ground, lidar2img, FINE.feature_size, FINE.input_size, (180, 320))
    assert depth.shape == (6, 24, 40) and depth.dtype == np.float32
    # The ground depth at every pixel corner: the ray through it meets global z = 0. A point
    # counts in the pixel it rounds to, so a cell holds the ground between its pixels' corners.
    v, u = np.mgrid[-0.5:180.0:1.0, -0.5:320.0:1.0]  # (181, 321) corners
    R, t = rec.T_global_from_bev[:3, :3], rec.T_global_from_bev[:3, 3]
    checked = 0
    for cam in range(6):
        T_bev_from_img = np.linalg.inv(lidar2img[cam])
        ray = np.stack([u, v, np.ones_like(u)], -1) @ T_bev_from_img[:3, :3].T  # per depth
        z0 = (R @ T_bev_from_img[:3, 3] + t)[2]  # the camera's height above the ground
        dz = ray @ R[2]  # global z change per metre of depth
        with np.errstate(divide="ignore", invalid="ignore"):
            d_ground = np.where(dz < 0, -z0 / dz, np.inf)
        for r, c in zip(*np.nonzero(depth[cam]), strict=True):
            block = d_ground[r * 8 : r * 8 + 9, c * 8 : c * 8 + 9]
            lo, hi = block.min(), block.max()
            assert lo * 0.999 - 1e-3 <= depth[cam, r, c] <= hi * 1.001 + 1e-3
            checked += 1
    assert checked > 200


def test_lidar_sweep_has_points_on_the_ground_and_on_buildings(synth_root, tmp_path):
    from shapely import STRtree, points
    from shapely.geometry import Polygon

    ds = _dataset(synth_root, tmp_path, None)
    plan = plan_scene(SYNTH, 0)
    for index, pose in enumerate(plan.poses):
        rec = ds.records[index]
        raw = np.fromfile(rec.lidar_path, dtype=np.float32).reshape(-1, 5)
        assert 10_000 < len(raw) <= 32 * SYNTH.lidar_azimuths
        assert set(np.unique(raw[:, 4]).astype(int)) <= set(range(32))
        xyz = raw[:, :3].astype(np.float64)
        glob = xyz @ rec.T_global_from_bev[:3, :3].T + rec.T_global_from_bev[:3, 3]
        glob[:, :2] -= plan.offset  # the scene's own frame
        rng = np.linalg.norm(xyz, axis=1)
        assert rng.min() >= 1.0 - 1e-4 and rng.max() <= 70.0 + 1e-3
        on_ground = np.abs(glob[:, 2]) < 1e-3
        assert on_ground.mean() > 0.5
        # Every other point lies on the surface of a prism of that instant.
        world = plan.world
        prisms = world.props.statics + world.props.vehicle_prisms(world.network, pose.t, pose.xy)
        tree = STRtree([Polygon(p.footprint) for p in prisms])
        rest = glob[~on_ground]
        pt, pr = tree.query(points(rest[:, :2]), predicate="dwithin", distance=1e-3)
        z0 = np.array([p.z0 for p in prisms])[pr]
        z1 = np.array([p.z1 for p in prisms])[pr]
        ok = np.zeros(len(rest), dtype=bool)
        ok[pt[(rest[pt, 2] >= z0 - 1e-3) & (rest[pt, 2] <= z1 + 1e-3)]] = True
        assert ok.all(), (~ok).sum()
        kinds = np.array([p.kind for p in prisms])[pr]
        on_buildings = np.unique(pt[kinds == "building"])
        assert len(on_buildings) > 500


# --------------------------------------------------------------------------------------------
# The dataset


def test_dataset_delivers_the_targets_and_collate_stacks_them(synth_root, tmp_path):
    plain = _dataset(synth_root, tmp_path, None)[0]
    assert not {"gt_bev_seg", "gt_pv_seg", "gt_depth"} & set(plain)
    ds = _dataset(synth_root, tmp_path, DenseTargetConfig.for_network(NANO))
    s = ds[0]
    assert s["gt_bev_seg"].shape == (NUM_CLASSES, 80, 40) and s["gt_bev_seg"].dtype == torch.uint8
    assert s["gt_pv_seg"].shape == (6, NUM_CLASSES, 6, 10) and s["gt_pv_seg"].dtype == torch.uint8
    assert s["gt_depth"].shape == (6, 6, 10) and s["gt_depth"].dtype == torch.float32
    assert int(s["gt_bev_seg"].sum()) > 50 and int(s["gt_pv_seg"].sum()) > 10
    valid = s["gt_depth"][s["gt_depth"] > 0]
    assert len(valid) > 100 and float(valid.min()) >= 1.0 and float(valid.max()) < 35.0
    assert torch.equal(s["images"], plain["images"])  # the inputs are unchanged
    expected = bev_segmentation(s["gt_elements"], 80, 40)
    assert np.array_equal(s["gt_bev_seg"].numpy(), expected)
    batch = collate([s, ds[1]])
    assert batch["gt_bev_seg"].shape == (2, NUM_CLASSES, 80, 40)
    assert batch["gt_pv_seg"].shape == (2, 6, NUM_CLASSES, 6, 10)
    assert batch["gt_depth"].shape == (2, 6, 6, 10)
    no_depth = _dataset(synth_root, tmp_path, dataclasses.replace(FINE, depth=False))[0]
    assert "gt_depth" not in no_depth and "gt_pv_seg" in no_depth


def test_missing_cameras_get_zero_targets(synth_root, tmp_path):
    aug = AugmentConfig(photometric=False, gridmask=False, camera_dropout=0.5)
    ds = _dataset(synth_root, tmp_path, FINE, train=True, augment=aug)
    ds.reseed(3)
    s = ds[0]
    mask = s["camera_mask"]
    assert not bool(mask.all()) and bool(mask.any())
    assert int(s["gt_pv_seg"][~mask].abs().sum()) == 0
    assert float(s["gt_depth"][~mask].abs().sum()) == 0.0
    assert int(s["gt_pv_seg"][mask].sum()) > 0 and float(s["gt_depth"][mask].sum()) > 0


def test_targets_follow_the_images_not_the_extrinsic_noise(synth_root, tmp_path):
    clean = _dataset(synth_root, tmp_path, FINE)[0]
    aug = AugmentConfig(photometric=False, gridmask=False, extrinsic_noise_rotation=0.05)
    ds = _dataset(synth_root, tmp_path, FINE, train=True, augment=aug)
    ds.reseed(0)
    noisy = ds[0]
    assert not torch.allclose(noisy["lidar2img"], clean["lidar2img"])
    for key in ("gt_pv_seg", "gt_depth"):
        assert torch.equal(noisy[key], clean[key])


def test_input_size_must_match_the_images(synth_root, tmp_path):
    wrong = DenseTargetConfig(bev_size=(80, 40), feature_size=(4, 6), input_size=(128, 192))
    with pytest.raises(ValueError, match="input_size"):
        _dataset(synth_root, tmp_path, wrong)[0]
    with pytest.raises(ValueError, match="multiple"):
        pv_segmentation([], np.eye(4)[None], (5, 10), (192, 320))


def test_nuscenes_layout_sweep_gives_the_depth_of_its_points(tmp_path):
    """A LIDAR_TOP sweep in the nuScenes layout is read through the records (and their cache)
    and lands in the depth target at its camera depth."""
    sweep = np.array([[0.0, 10.0, -1.84, 5.0, 3.0], [0.5, 20.0, -1.84, 5.0, 4.0]])
    root = write_dataset(tmp_path / "tiny", num_samples=1, lidar_points=sweep)
    config = DenseTargetConfig.for_network(NANO, bev_seg=False, pv_seg=False)
    ds = MapDataset(root, VERSION, cache_dir=tmp_path / "cache", dense_targets=config)
    again = MapDataset(root, VERSION, cache_dir=tmp_path / "cache", dense_targets=config)
    assert again.records[0].lidar_path == ds.records[0].lidar_path
    assert np.allclose(ds.reader.lidar_points(ds.records[0]), sweep[:, :3], atol=1e-5)
    s = again[0]
    rec = again.records[0]
    depth = s["gt_depth"].numpy()
    for x, y, z in sweep[:, :3]:
        cam_pt = rec.T_camera_from_bev[0] @ np.array([x, y, z, 1.0])
        uv = s["lidar2img"][0].double().numpy() @ np.array([x, y, z, 1.0])
        u, v = np.round(uv[:2] / uv[2]).astype(int)
        assert depth[0, v // 32, u // 32] == pytest.approx(cam_pt[2], abs=1e-4)
    assert np.count_nonzero(depth) == 2  # both in CAM_FRONT only (the others see neither)


def test_ground_is_given_once():
    line = MapElement(int(MapClass.DIVIDER), np.array([[0.0, 5.0], [0.0, 20.0]]))
    with pytest.raises(ValueError, match="not both"):
        pv_segmentation([line], np.eye(4)[None], (6, 10), (192, 320), None, -1.8, np.eye(4))


def test_picture_of_the_targets(synth_root, tmp_path):
    from maptr_ros.data.dense_preview import depth_colors, render_dense_targets

    ds = _dataset(synth_root, tmp_path, DenseTargetConfig.for_network(NANO))
    picture = render_dense_targets(ds, 0)
    assert picture.dtype == np.uint8 and picture.shape[2] == 3
    assert picture.shape[0] == 2 * (22 + 2 * 225)  # two titled 2 x 3 mosaics of 400 x 225
    assert picture.shape[1] > 1200  # the BEV beside them
    near, far = depth_colors(np.array([1.0, 35.0]), (1.0, 35.0))
    assert near[0] > near[2] and far[2] > far[0]  # near red, far blue
