"""The reference's ``can_bus`` vector (18,): ego pose and motion, as MapTR's BEV queries see it.

Layout (BEVFormer / MapTR, from the nuScenes CAN bus ``pose`` messages and ``ego_pose``):

====== ============================================================================
[0:3]  ego-to-global translation, metres (zeroed at a scene's first frame)
[3:7]  ego-to-global rotation quaternion (w, x, y, z)
[7:10] acceleration in the ego frame, m/s^2, gravity included (what an IMU reports)
[10:13] rotation rate in the ego frame, rad/s
[13:16] velocity in the ego frame, m/s
[16]   yaw of the ego in the global frame, radians in [0, 2 pi)
[17]   the same yaw in degrees (zeroed at a scene's first frame)
====== ============================================================================

The single-frame networks (nano, tiny) always see a "first frame": ``[0:3]`` and ``[17]``
are zero, so their outputs depend on the ego's orientation in the global frame and on its
motion, not on its position. On a robot the "global" frame is whatever fixed frame the
poses come from (``map`` or ``odom``): the orientation input is then as arbitrary as that
frame's heading, which the official models never saw varied in a way that matters much
(nuScenes maps are east-north-up).

``EgoMotion`` estimates velocity, acceleration and rotation rate from successive poses by
finite differences, for sources (TF) that carry no IMU or odometry twist.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from maptr_ros.frames import matrix_to_quaternion

#: Length of the vector.
CAN_BUS_SIZE = 18
#: Standard gravity, m/s^2: the z acceleration of a vehicle at rest, as an IMU measures it.
GRAVITY = 9.80665


def yaw_of(rotation: np.ndarray) -> float:
    """Yaw (rotation about global z) of a rotation matrix ``(3, 3)``, radians in (-pi, pi]."""
    return float(np.arctan2(rotation[1, 0], rotation[0, 0]))


def can_bus_vector(
    T_global_from_ego: np.ndarray,
    velocity_ego: np.ndarray | None = None,
    accel_ego: np.ndarray | None = None,
    rotation_rate_ego: np.ndarray | None = None,
    first_frame: bool = True,
    rotation_wxyz: np.ndarray | None = None,
) -> np.ndarray:
    """The 18-vector of one frame.

    Args:
        T_global_from_ego: ``(4, 4)`` ego (``base_link``) pose in the global frame.
        velocity_ego: ``(3,)`` m/s in the ego frame; None = at rest.
        accel_ego: ``(3,)`` m/s^2 in the ego frame, gravity included; None = at rest
            (``(0, 0, GRAVITY)`` rotated into the ego frame).
        rotation_rate_ego: ``(3,)`` rad/s in the ego frame; None = zero.
        first_frame: zero ``[0:3]`` and ``[17]`` as the reference does when there is no
            previous BEV (always, for single-frame models).
        rotation_wxyz: the pose's quaternion as its source gives it. A quaternion and its
            negative are the same rotation but not the same network input: nuScenes stores
            either sign, so pass the source's own where there is one (else w >= 0).

    Returns:
        ``(18,)`` float64.
    """
    pose = np.asarray(T_global_from_ego, dtype=np.float64)
    rotation = pose[:3, :3]
    out = np.zeros(CAN_BUS_SIZE, dtype=np.float64)
    out[0:3] = pose[:3, 3]
    out[3:7] = matrix_to_quaternion(rotation) if rotation_wxyz is None else rotation_wxyz
    if accel_ego is None:
        accel_ego = rotation.T @ np.array([0.0, 0.0, GRAVITY])
    out[7:10] = accel_ego
    if rotation_rate_ego is not None:
        out[10:13] = rotation_rate_ego
    if velocity_ego is not None:
        out[13:16] = velocity_ego
    yaw_deg = np.degrees(yaw_of(rotation)) % 360.0
    out[16] = np.radians(yaw_deg)
    out[17] = yaw_deg
    if first_frame:
        out[0:3] = 0.0
        out[17] = 0.0
    return out


def fallback_can_bus() -> np.ndarray:
    """The vector used when no ego pose is known: at rest, heading 0 (identity pose)."""
    return can_bus_vector(np.eye(4))


@dataclass
class EgoMotion:
    """Velocity, acceleration and rotation rate from successive ego poses (finite differences).

    Feed every pose (``update``) in time order; ``can_bus`` returns the vector of the last one.
    The first pose has no motion (at rest, gravity only); the second gives velocity and
    rotation rate; from the third on, acceleration too. A gap longer than ``max_gap_s`` or a
    stamp that goes backwards restarts the estimate (a new drive, a bag played again).

    Args:
        max_gap_s: longest gap between poses that still counts as one motion.
    """

    max_gap_s: float = 1.0
    _stamp: float | None = None
    _pose: np.ndarray | None = None
    _velocity_global: np.ndarray | None = None
    _rotation_wxyz: np.ndarray | None = None
    velocity_ego: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_ego: np.ndarray | None = None
    rotation_rate_ego: np.ndarray = field(default_factory=lambda: np.zeros(3))
    #: Number of poses since the last restart.
    poses: int = 0

    def reset(self) -> None:
        """Forget the motion (the next pose is a first one)."""
        self._stamp = self._pose = self._velocity_global = None
        self.velocity_ego = np.zeros(3)
        self.accel_ego = None
        self.rotation_rate_ego = np.zeros(3)
        self.poses = 0

    def update(
        self,
        stamp_s: float,
        T_global_from_ego: np.ndarray,
        rotation_wxyz: np.ndarray | None = None,
    ) -> None:
        """Add the pose at ``stamp_s`` seconds (with its source's quaternion, if it has one:
        see ``can_bus_vector``); equal stamps are ignored."""
        pose = np.asarray(T_global_from_ego, dtype=np.float64)
        self._rotation_wxyz = None if rotation_wxyz is None else np.asarray(rotation_wxyz, float)
        if self._stamp is not None:
            dt = stamp_s - self._stamp
            if dt == 0.0:
                return
            if dt < 0.0 or dt > self.max_gap_s:
                self.reset()
        if self._stamp is None or self._pose is None:
            self._stamp, self._pose, self.poses = stamp_s, pose, 1
            return
        dt = stamp_s - self._stamp
        rotation = pose[:3, :3]
        velocity_global = (pose[:3, 3] - self._pose[:3, 3]) / dt
        # Rotation rate: the axis-angle of the relative rotation over dt, in the ego frame.
        relative = self._pose[:3, :3].T @ rotation
        self.rotation_rate_ego = _rotation_vector(relative) / dt
        self.velocity_ego = rotation.T @ velocity_global
        if self._velocity_global is not None:
            accel_global = (velocity_global - self._velocity_global) / dt
            self.accel_ego = rotation.T @ (accel_global + np.array([0.0, 0.0, GRAVITY]))
        self._stamp, self._pose, self._velocity_global = stamp_s, pose, velocity_global
        self.poses += 1

    def can_bus(self, first_frame: bool = True) -> np.ndarray:
        """The 18-vector of the last pose; ValueError before any pose."""
        if self._pose is None:
            msg = "no ego pose yet"
            raise ValueError(msg)
        return can_bus_vector(
            self._pose,
            self.velocity_ego,
            self.accel_ego,
            self.rotation_rate_ego,
            first_frame,
            self._rotation_wxyz,
        )


def can_bus_of_track(
    stamps_s: list[float],
    poses: list[np.ndarray],
    rotations_wxyz: list[np.ndarray | None] | None = None,
    max_gap_s: float = 1.0,
) -> np.ndarray:
    """The vector of the last of successive poses of one drive (``EgoMotion`` over them):
    one pose gives the pose at rest, two add velocity and rotation rate, three acceleration.
    """
    motion = EgoMotion(max_gap_s=max_gap_s)
    rotations = rotations_wxyz or [None] * len(poses)
    for stamp, pose, rotation in zip(stamps_s, poses, rotations, strict=True):
        motion.update(stamp, pose, rotation)
    return motion.can_bus(first_frame=True)


def _rotation_vector(rotation: np.ndarray) -> np.ndarray:
    """Axis times angle ``(3,)`` of a rotation matrix."""
    cos = np.clip((np.trace(rotation) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos))
    skew = np.array(
        [
            rotation[2, 1] - rotation[1, 2],
            rotation[0, 2] - rotation[2, 0],
            rotation[1, 0] - rotation[0, 1],
        ]
    )
    if angle < 1e-9:
        return skew / 2.0
    return skew * (angle / (2.0 * np.sin(angle)))
