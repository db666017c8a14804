"""The synthetic LIDAR_TOP: exact hits on the ground and on prisms, culling that loses none."""

from __future__ import annotations

import numpy as np

from maptr_ros.data.synth.config import SynthConfig
from maptr_ros.data.synth.lidar import LidarPattern, LidarScanner, _clip_rays, _groups, scan
from maptr_ros.data.synth.props import Prism
from maptr_ros.data.synth.sensors import lidar_calibration
from maptr_ros.data.synth.writer import plan_scene
from maptr_ros.frames import transform_from_pose


def test_a_box_casts_its_front_face_and_a_shadow_on_the_ground():
    pose = np.eye(4)
    pose[2, 3] = 1.84  # a level sensor 1.84 m above the ground, global = LiDAR axes
    box = np.array([[10.0, -5.0], [20.0, -5.0], [20.0, 5.0], [10.0, 5.0]])
    pts = scan([Prism(box, 0.0, 10.0, (1.0, 1.0, 1.0), "building")], pose)
    assert pts.dtype == np.float32 and pts.shape[1] == 5
    ground = np.abs(pts[:, 2] + 1.84) < 1e-4
    wall = ~ground
    assert wall.sum() > 1000
    # Every non-ground point is on the face x = 10 m, within the box's extent and height.
    np.testing.assert_allclose(pts[wall, 0], 10.0, atol=1e-4)
    assert np.abs(pts[wall, 1]).max() <= 5.0 + 1e-4
    # ... between the ground and the top beam (+10 degrees) at each point's distance.
    reach = np.hypot(pts[wall, 0], pts[wall, 1]) * np.tan(np.deg2rad(10.0))
    assert pts[wall, 2].min() >= -1.84 - 1e-4 and (pts[wall, 2] <= reach + 1e-4).all()
    assert pts[wall, 2].max() > 1.7
    # No ground point behind the box (its shadow), points up to the range elsewhere.
    behind = ground & (pts[:, 0] > 10.0) & (np.abs(pts[:, 1]) < 5.0)
    assert behind.sum() == 0
    rng = np.linalg.norm(pts[:, :3], axis=1)
    assert rng.max() <= 70.0 + 1e-4 and rng.min() >= 1.0 and rng.max() > 60.0
    # Rings: the ground within 70 m takes the beams below -1.5 degrees (0..22 of 32 from -30
    # to +10 degrees), the wall some above.
    assert set(np.unique(pts[ground, 4]).astype(int)) == set(range(23))
    assert set(np.unique(pts[wall, 4]).astype(int)) >= {24, 31}


def test_culling_finds_every_hit_of_all_rays_against_all_prisms():
    """On real scenes, the scan equals testing every ray against every prism in range."""
    config = SynthConfig(scenes=2, seed=0)
    T_ego_from_lidar = transform_from_pose(*lidar_calibration())
    pattern = LidarPattern(azimuths=128)
    for index in range(2):
        plan = plan_scene(config, index)
        props, net = plan.world.props, plan.world.network
        scanner = LidarScanner(props.statics, pattern)
        for pose in plan.poses[::20]:
            dynamic = props.vehicle_prisms(net, pose.t, pose.xy)
            T = pose.T_global_from_ego() @ T_ego_from_lidar
            pts = scanner.scan(T, dynamic)
            dirs = scanner.dirs_lidar @ T[:3, :3].T
            origin = T[:3, 3]
            t = np.where(dirs[:, 2] < 0, -origin[2] / np.minimum(dirs[:, 2], -1e-12), np.inf)
            for g in _groups(props.statics + dynamic):
                near = np.linalg.norm(g.centre - origin[:2], axis=1) - g.radius < 75.0
                for foot, z0, z1 in zip(g.foot[near], g.z0[near], g.z1[near], strict=True):
                    m = len(dirs)
                    hit = _clip_rays(
                        np.broadcast_to(foot, (m, *foot.shape)),
                        np.full(m, z0),
                        np.full(m, z1),
                        dirs,
                        origin,
                    )
                    t = np.minimum(t, hit)
            keep = (t >= pattern.min_range) & (t <= pattern.max_range)
            expected = scanner.dirs_lidar[keep] * t[keep, None]
            assert len(pts) == len(expected)
            np.testing.assert_allclose(pts[:, :3], expected, atol=1e-4)
            assert (pts[:, 3] != 6.0).mean() > 0.1  # a good share hits props
