"""Pictures of map elements: BEV drawing, projection onto images, mosaics, PNG output."""

from __future__ import annotations

import cv2
import numpy as np

from maptr_ros.camera.nuscenes_rig import (
    CAMERA_NAMES,
    NUSCENES_CAMERAS,
    NUSCENES_LIDAR,
    T_camera_from_bev,
)
from maptr_ros.camera.preprocess import lidar2img_matrix
from maptr_ros.classes import MapClass
from maptr_ros.elements import MapElement
from maptr_ros.visualization import (
    GROUND_Z_BEV,
    camera_mosaic,
    class_color,
    draw_bev,
    draw_elements_on_image,
    ground_points_bev,
    plot_bev,
    save_png,
    side_by_side,
)


def _line(x: float, cls: MapClass = MapClass.DIVIDER, score: float = 1.0) -> MapElement:
    return MapElement(int(cls), np.array([[x, -25.0], [x, 25.0]]), score=score)


def test_draw_bev_puts_elements_where_they_are():
    img = draw_bev(pred=[_line(5.0)], px_per_m=10)
    assert img.shape == (600, 300, 3)
    # x = 5 m is column (5 + 15) * 10 = 200; the divider colour is there, not at x = -5 m.
    assert (
        np.abs(img[300, 199:202].astype(int) - class_color(MapClass.DIVIDER)).sum(axis=1).min()
        < 30
    )
    assert (img[300, 100] > 200).all()
    # Below the score threshold nothing is drawn.
    faint = draw_bev(pred=[_line(5.0, score=0.1)], px_per_m=10, score_threshold=0.5)
    assert (faint[300, 195:205] > 200).all()


def test_ground_points_follow_the_lidar_mounting():
    pts = np.array([[0.0, 10.0], [3.0, -4.0]])
    flat = ground_points_bev(pts)
    np.testing.assert_allclose(flat[:, 2], GROUND_Z_BEV)
    T_ego_from_bev = NUSCENES_LIDAR.T_base_from_sensor
    exact = ground_points_bev(pts, T_ego_from_bev)
    ego = exact @ T_ego_from_bev[:3, :3].T + T_ego_from_bev[:3, 3]
    np.testing.assert_allclose(ego[:, 2], 0.0, atol=1e-9)


def test_elements_are_drawn_where_the_camera_sees_them():
    cam = NUSCENES_CAMERAS["CAM_FRONT"]
    T = T_camera_from_bev(cam, NUSCENES_LIDAR)
    l2i = lidar2img_matrix(cam.camera_matrix, T, (1600, 900), (800, 450))
    image = np.zeros((450, 800, 3), np.uint8)
    # A crossing line 10 m ahead of the LiDAR, across the road.
    across = MapElement(int(MapClass.PED_CROSSING), np.array([[-4.0, 10.0], [4.0, 10.0]]))
    out = draw_elements_on_image(
        image, [across], l2i, NUSCENES_LIDAR.T_base_from_sensor, thickness=3
    )
    p = l2i @ np.array(
        [*ground_points_bev(np.array([[0.0, 10.0]]), NUSCENES_LIDAR.T_base_from_sensor)[0], 1.0]
    )
    u, v = p[0] / p[2], p[1] / p[2]
    assert out[round(v), round(u)].any()
    rows = np.nonzero(out.any(axis=2).any(axis=1))[0]
    assert abs(rows.mean() - v) < 3
    assert image.sum() == 0  # the input is left alone
    # Behind the camera: nothing drawn; crossing the image plane: only the part in front.
    behind = MapElement(int(MapClass.DIVIDER), np.array([[-1.0, -10.0], [1.0, -12.0]]))
    assert draw_elements_on_image(image, [behind], l2i).sum() == 0
    through = MapElement(int(MapClass.DIVIDER), np.array([[1.0, -20.0], [1.0, 20.0]]))
    drawn = draw_elements_on_image(image, [through], l2i).any(axis=2)
    assert drawn.any() and not drawn[: int(cam.camera_matrix[1, 2] * 0.5) - 5].any()


def test_mosaic_and_png(tmp_path):
    images = {n: np.full((90, 160, 3), i * 40, np.uint8) for i, n in enumerate(CAMERA_NAMES)}
    mosaic = camera_mosaic(images, tile_width=160, labels=False)
    assert mosaic.shape == (180, 480, 3)
    assert mosaic[45, 240, 0] == 0  # CAM_FRONT (index 0) in the middle of the top row
    assert mosaic[135, 240, 0] == 3 * 40  # CAM_BACK in the middle of the bottom row
    both = side_by_side(mosaic, draw_bev(pred=[_line(0.0)]))
    assert both.shape[0] == 180 and both.shape[1] > 480
    path = tmp_path / "m.png"
    save_png(path, both, colors=64)
    back = cv2.imread(str(path))[..., ::-1]
    assert back.shape == both.shape
    assert np.abs(back.astype(int) - both).mean() < 8


def test_plot_bev_draws_gt_and_predictions():
    import matplotlib

    matplotlib.use("Agg")
    ax = plot_bev(pred=[_line(1.0), _line(2.0, score=0.2)], gt=[_line(1.2)], score_threshold=0.5)
    # GT line, one prediction line and its end points (the low-score one is left out).
    assert len(ax.lines) == 3 + 1  # + the ego marker
