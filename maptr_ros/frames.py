"""Coordinate frames: the one place that defines them and converts between them.

Frames used in this package:

* ``bev``: the frame the network predicts in. It is the reference implementation's LiDAR
  frame: origin at the ``LIDAR_TOP`` sensor, x to the right of the vehicle, y forward, z up,
  metres. The perception range is ``PC_RANGE``; the network works in normalised BEV
  coordinates ``xn = (x - x_min) / (x_max - x_min)``, ``yn = (y - y_min) / (y_max - y_min)``.
* ``base_link`` (ROS REP-103, nuScenes ``ego``): origin on the vehicle, x forward, y left,
  z up, metres. The BEV frame hangs on it through the LiDAR calibration
  (``T_base_from_bev``); with the nuScenes rig's ``LIDAR_TOP`` this is a yaw of about -90
  degrees and an offset of 0.94 m forward, 1.84 m up.
* ``camera``: OpenCV optical frame, x right, y down, z along the optical axis.
* ``image``: pixels of the (scaled, padded) network input image; ``lidar2img`` matrices map
  BEV points to them (the one rule: ``maptr_ros.camera.preprocess.lidar2img_matrix``).

Transforms are 4x4 homogeneous matrices named ``T_<to>_from_<from>``, so that
``p_to = T_to_from_from @ p_from`` and names chain: ``T_a_from_c = T_a_from_b @ T_b_from_c``.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np

#: Perception range in the BEV frame: (x_min, y_min, z_min, x_max, y_max, z_max), metres.
PC_RANGE: tuple[float, float, float, float, float, float] = (-15.0, -30.0, -2.0, 15.0, 30.0, 2.0)

ArrayT = TypeVar("ArrayT")


def normalize_bev(pts_bev: ArrayT, pc_range: tuple[float, ...] = PC_RANGE) -> ArrayT:
    """Map BEV points ``(..., 2)`` in metres to normalised [0, 1] coordinates.

    Works on numpy arrays and torch tensors alike.
    """
    x = (pts_bev[..., 0:1] - pc_range[0]) / (pc_range[3] - pc_range[0])  # type: ignore[index]
    y = (pts_bev[..., 1:2] - pc_range[1]) / (pc_range[4] - pc_range[1])  # type: ignore[index]
    return _concat_last(pts_bev, x, y)


def denormalize_bev(pts_norm: ArrayT, pc_range: tuple[float, ...] = PC_RANGE) -> ArrayT:
    """Map normalised BEV points ``(..., 2)`` back to metres. Inverse of ``normalize_bev``."""
    x = pts_norm[..., 0:1] * (pc_range[3] - pc_range[0]) + pc_range[0]  # type: ignore[index]
    y = pts_norm[..., 1:2] * (pc_range[4] - pc_range[1]) + pc_range[1]  # type: ignore[index]
    return _concat_last(pts_norm, x, y)


def _concat_last(like: object, x: object, y: object) -> ArrayT:  # type: ignore[type-var]
    if isinstance(like, np.ndarray):
        return np.concatenate([x, y], axis=-1)  # type: ignore[return-value]
    import torch

    return torch.cat([x, y], dim=-1)  # type: ignore[return-value,list-item]


def quaternion_to_matrix(wxyz: np.ndarray | list[float] | tuple[float, ...]) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` of a quaternion given as (w, x, y, z); normalises it first."""
    w, x, y, z = np.asarray(wxyz, dtype=np.float64) / np.linalg.norm(wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion(rot: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) with w >= 0 of a rotation matrix ``(3, 3)``."""
    m = np.asarray(rot, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    quat = np.asarray(q)
    return quat if quat[0] >= 0 else -quat


def make_transform(rotation: np.ndarray, translation: np.ndarray | list[float]) -> np.ndarray:
    """4x4 homogeneous transform from a rotation ``(3, 3)`` and a translation ``(3,)``."""
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = np.asarray(translation, dtype=np.float64)
    return out


def planar_transform(x: float, y: float, yaw: float) -> np.ndarray:
    """4x4 transform of a frame on the ground plane at ``(x, y)`` metres, turned by ``yaw``
    radians about z (counter-clockwise, seen from above)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return make_transform(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), [x, y, 0.0])


def transform_from_pose(
    translation: np.ndarray | list[float], rotation_wxyz: np.ndarray | list[float]
) -> np.ndarray:
    """4x4 transform of a nuScenes-style pose (translation, quaternion w, x, y, z)."""
    return make_transform(quaternion_to_matrix(rotation_wxyz), translation)


def invert_transform(transform: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform (or a stack ``(..., 4, 4)`` of them)."""
    rot = transform[..., :3, :3]
    trans = transform[..., :3, 3:]
    out = np.zeros_like(transform)
    rot_t = np.swapaxes(rot, -1, -2)
    out[..., :3, :3] = rot_t
    out[..., :3, 3:] = -rot_t @ trans
    out[..., 3, 3] = 1.0
    return out


def apply_transform(transform: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to points ``(..., 3)``; points ``(..., 2)`` are taken at z = 0."""
    pts = np.asarray(pts, dtype=np.float64)
    if pts.shape[-1] == 2:
        pts = np.concatenate([pts, np.zeros((*pts.shape[:-1], 1))], axis=-1)
    return pts @ transform[:3, :3].T + transform[:3, 3]


def project_polyline(lidar2img: np.ndarray, pts_bev: np.ndarray, near: float) -> list[np.ndarray]:
    """The pixels of a polyline ``(N, 3)`` of BEV points seen through ``lidar2img`` ``(4, 4)``.

    The polyline is cut where it passes the camera's near plane (depth ``near``, metres): each
    part in front of it becomes one run of pixels ``(K, 2)`` (``(u, v)``, K >= 2), the cut
    segments ending exactly on the plane. Parts behind the camera give nothing.
    """
    pts = np.asarray(pts_bev, dtype=np.float64)
    p = pts @ lidar2img[:3, :3].T + lidar2img[:3, 3]  # (N, 3): u * d, v * d, depth d
    front = p[:, 2] >= near
    if not front.any():
        return []
    edges = np.diff(np.concatenate([[0], front.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)  # [start, end)

    def cut(i: int, j: int) -> np.ndarray:  # the point on the near plane between i and j
        t = (near - p[i, 2]) / (p[j, 2] - p[i, 2])
        return p[i] + t * (p[j] - p[i])

    runs = []
    for s, e in zip(starts, ends, strict=True):
        run = [p[s:e]]
        if s > 0:
            run.insert(0, cut(s - 1, s)[None])
        if e < len(p):
            run.append(cut(e - 1, e)[None])
        r = np.concatenate(run)
        if len(r) >= 2:
            runs.append(r[:, :2] / r[:, 2:3])
    return runs


def bev_points_to_base_link(pts_bev: np.ndarray, T_base_from_bev: np.ndarray) -> np.ndarray:
    """BEV points ``(..., 2)`` (metres, z = 0 in the BEV frame) to ``base_link`` ``(..., 3)``."""
    return apply_transform(T_base_from_bev, pts_bev)


def base_link_points_to_bev(pts_base: np.ndarray, T_base_from_bev: np.ndarray) -> np.ndarray:
    """``base_link`` points ``(..., 3)`` to BEV ``(..., 2)`` (drops z in the BEV frame)."""
    return apply_transform(invert_transform(T_base_from_bev), pts_base)[..., :2]
