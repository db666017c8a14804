"""Frame conversions: round trips and the BEV / base_link relation of the nuScenes rig."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from maptr_ros.camera.nuscenes_rig import (
    CAMERA_NAMES,
    NUSCENES_CAMERAS,
    NUSCENES_LIDAR,
    T_camera_from_bev,
)
from maptr_ros.camera.preprocess import lidar2img_matrix
from maptr_ros.frames import (
    PC_RANGE,
    apply_transform,
    base_link_points_to_bev,
    bev_points_to_base_link,
    denormalize_bev,
    invert_transform,
    make_transform,
    matrix_to_quaternion,
    normalize_bev,
    project_polyline,
    quaternion_to_matrix,
    transform_from_pose,
)


def _random_quaternions(n: int, seed: int = 0) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_normalize_round_trip_numpy_and_torch():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-40, 40, (7, 20, 2))
    norm = normalize_bev(pts)
    np.testing.assert_allclose(denormalize_bev(norm), pts, atol=1e-12)
    corners = normalize_bev(np.array([[PC_RANGE[0], PC_RANGE[1]], [PC_RANGE[3], PC_RANGE[4]]]))
    np.testing.assert_allclose(corners, [[0.0, 0.0], [1.0, 1.0]])
    t = torch.from_numpy(pts)
    torch.testing.assert_close(denormalize_bev(normalize_bev(t)), t)
    torch.testing.assert_close(normalize_bev(t), torch.from_numpy(norm))


def test_quaternion_matrix_round_trip():
    for q in _random_quaternions(50):
        rot = quaternion_to_matrix(q)
        np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(rot), 1.0)
        back = matrix_to_quaternion(rot)
        assert back[0] >= 0
        np.testing.assert_allclose(back, q * np.sign(q[0]), atol=1e-9)
    # Near 180-degree rotations take the other branches.
    for axis in np.eye(3):
        q = np.array([1e-3, *axis])
        q /= np.linalg.norm(q)
        np.testing.assert_allclose(
            quaternion_to_matrix(matrix_to_quaternion(quaternion_to_matrix(q))),
            quaternion_to_matrix(q),
            atol=1e-9,
        )


def test_invert_transform_round_trip_and_stacks():
    qs = _random_quaternions(5, seed=1)
    ts = np.random.default_rng(2).normal(size=(5, 3)) * 10
    stack = np.stack([transform_from_pose(t, q) for t, q in zip(ts, qs, strict=True)])
    inv = invert_transform(stack)
    np.testing.assert_allclose(inv @ stack, np.broadcast_to(np.eye(4), stack.shape), atol=1e-9)
    np.testing.assert_allclose(inv[2], np.linalg.inv(stack[2]), atol=1e-9)
    pts = np.random.default_rng(3).normal(size=(9, 3))
    np.testing.assert_allclose(
        apply_transform(inv[0], apply_transform(stack[0], pts)), pts, atol=1e-9
    )


def test_bev_base_link_round_trip_and_axes():
    T_base_from_bev = NUSCENES_LIDAR.T_base_from_sensor
    pts = np.random.default_rng(4).uniform(-30, 30, (11, 2))
    base = bev_points_to_base_link(pts, T_base_from_bev)
    assert base.shape == (11, 3)
    np.testing.assert_allclose(base_link_points_to_bev(base, T_base_from_bev), pts, atol=1e-9)
    # BEV y (forward) is base_link x; BEV x (right) is base_link -y (REP-103: y left).
    origin = bev_points_to_base_link(np.zeros((1, 2)), T_base_from_bev)[0]
    ahead = bev_points_to_base_link(np.array([[0.0, 10.0]]), T_base_from_bev)[0] - origin
    right = bev_points_to_base_link(np.array([[10.0, 0.0]]), T_base_from_bev)[0] - origin
    np.testing.assert_allclose(ahead / 10, [1, 0, 0], atol=0.03)
    np.testing.assert_allclose(right / 10, [0, -1, 0], atol=0.03)
    np.testing.assert_allclose(origin, [0.943713, 0.0, 1.84023], atol=1e-9)


@pytest.mark.parametrize("camera", CAMERA_NAMES)
def test_projection_sees_points_in_front_of_each_camera(camera):
    cam = NUSCENES_CAMERAS[camera]
    T = T_camera_from_bev(cam, NUSCENES_LIDAR)
    # A point 8 m along the camera's optical axis, expressed in BEV, lands at the principal point.
    on_axis = apply_transform(invert_transform(T), np.array([[0.0, 0.0, 8.0]]))[0]
    p = lidar2img_matrix(cam.camera_matrix, T, (1600, 900), (320, 180)) @ np.append(on_axis, 1.0)
    k = cam.camera_matrix
    np.testing.assert_allclose(p[:2] / p[2], 0.2 * k[:2, 2], atol=1e-9)
    np.testing.assert_allclose(p[2], 8.0, atol=1e-9)


def test_make_transform_matches_pose():
    q = _random_quaternions(1, seed=5)[0]
    np.testing.assert_allclose(
        make_transform(quaternion_to_matrix(q), [1, 2, 3]), transform_from_pose([1, 2, 3], q)
    )


def test_project_polyline_cuts_at_the_near_plane():
    # A camera at the origin looking along +y of the BEV frame (x right, z up -> image down).
    k = np.array([[100.0, 0.0, 50.0], [0.0, 100.0, 40.0], [0.0, 0.0, 1.0]])
    T_cam_from_bev = np.array([[1.0, 0, 0, 0], [0, 0, -1.0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1.0]])
    lidar2img = lidar2img_matrix(k, T_cam_from_bev)
    # From 5 m behind to 10 m ahead, 1.5 m below, then back behind: one run, both ends cut.
    line = np.array([[0.0, -5.0, -1.5], [0.0, 10.0, -1.5], [2.0, -3.0, -1.5]])
    (run,) = project_polyline(lidar2img, line, near=0.5)
    assert run.shape == (3, 2)
    np.testing.assert_allclose(run[0], [50.0, 40.0 + 100.0 * 1.5 / 0.5])  # on the near plane
    np.testing.assert_allclose(run[1], [50.0, 40.0 + 100.0 * 1.5 / 10.0])
    np.testing.assert_allclose(run[-1, 1], 40.0 + 100.0 * 1.5 / 0.5)
    # A dip behind the camera splits a line into two runs; wholly behind gives none.
    dip = np.array([[-1.0, 5.0, -1.5], [0.0, -5.0, -1.5], [1.0, 5.0, -1.5]])
    assert len(project_polyline(lidar2img, dip, near=0.5)) == 2
    behind = np.array([[0.0, -5.0, -1.5], [1.0, -3.0, -1.5]])
    assert project_polyline(lidar2img, behind, near=0.5) == []
