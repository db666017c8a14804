"""The reference's can_bus vector and its estimate from successive ego poses."""

from __future__ import annotations

import numpy as np
import pytest

from maptr_ros.can_bus import (
    GRAVITY,
    EgoMotion,
    can_bus_of_track,
    can_bus_vector,
    fallback_can_bus,
)
from maptr_ros.frames import make_transform, transform_from_pose


def _yaw(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_layout_and_first_frame_zeroing() -> None:
    pose = make_transform(_yaw(np.radians(-30.0)), [100.0, 200.0, 1.0])
    full = can_bus_vector(pose, [5.0, 0.1, 0.0], [0.5, 0.0, GRAVITY], [0.0, 0.0, 0.2], False)
    np.testing.assert_allclose(full[0:3], [100.0, 200.0, 1.0])
    np.testing.assert_allclose(full[13:16], [5.0, 0.1, 0.0])
    assert full[16] == pytest.approx(np.radians(330.0)) and full[17] == pytest.approx(330.0)
    first = can_bus_vector(pose, [5.0, 0.1, 0.0], [0.5, 0.0, GRAVITY], [0.0, 0.0, 0.2])
    assert np.all(first[0:3] == 0.0) and first[17] == 0.0 and first[16] == full[16]
    # The source's quaternion sign is kept.
    q = np.array([-0.8, 0.0, 0.0, 0.6])
    assert np.array_equal(
        can_bus_vector(transform_from_pose([0, 0, 0], q), rotation_wxyz=q)[3:7], q
    )
    at_rest = fallback_can_bus()
    np.testing.assert_allclose(at_rest[3:7], [1, 0, 0, 0])
    np.testing.assert_allclose(at_rest[7:10], [0, 0, GRAVITY])


def test_motion_on_a_circle() -> None:
    """A car on a circle of 50 m radius at 10 m/s: speed 10 forward, yaw rate 0.2 rad/s,
    centripetal acceleration 2 m/s^2 to the left (+y), gravity up."""
    radius, speed, dt = 50.0, 10.0, 0.05
    rate = speed / radius
    motion = EgoMotion()
    for i in range(4):
        theta = rate * dt * i
        position = [radius * np.sin(theta), radius * (1 - np.cos(theta)), 0.0]
        motion.update(i * dt, make_transform(_yaw(theta), position))
    vec = motion.can_bus()
    np.testing.assert_allclose(vec[13:16], [speed, 0.0, 0.0], atol=0.06)
    np.testing.assert_allclose(vec[10:13], [0.0, 0.0, rate], atol=1e-6)
    np.testing.assert_allclose(vec[7:10], [0.0, speed * rate, GRAVITY], atol=0.1)


def test_gaps_and_backwards_stamps_restart() -> None:
    motion = EgoMotion(max_gap_s=1.0)
    motion.update(0.0, np.eye(4))
    motion.update(0.5, make_transform(np.eye(3), [2.0, 0, 0]))
    assert motion.velocity_ego[0] == pytest.approx(4.0)
    motion.update(5.0, make_transform(np.eye(3), [50.0, 0, 0]))  # a gap: a new drive
    assert motion.poses == 1 and np.all(motion.velocity_ego == 0)
    motion.update(4.0, np.eye(4))  # backwards (a bag played again)
    assert motion.poses == 1
    with pytest.raises(ValueError, match="no ego pose"):
        EgoMotion().can_bus()


def test_track_of_key_frames() -> None:
    poses = [make_transform(np.eye(3), [x, 0.0, 0.0]) for x in (0.0, 2.0, 5.0)]
    vec = can_bus_of_track([0.0, 0.5, 1.0], poses)
    assert vec[13] == pytest.approx(6.0) and vec[7] == pytest.approx(4.0)
    assert np.all(vec[0:3] == 0.0)
