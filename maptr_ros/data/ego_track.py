"""The ego's trajectory in a nuScenes-format dataset: every camera frame's ego pose.

nuScenes stores an ego pose for every ``sample_data``: the key frames (2 Hz) and the sweeps
between them (cameras at 12 Hz). ``ego_track`` collects those of the cameras and of the
key-frame LiDAR (the pose the key frames are stamped with) for a set of scenes, one per
timestamp, in time order, with the quaternion exactly as the table stores it (nuScenes
stores either sign; the ``can_bus`` input of the network sees the stored one).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES, LIDAR_NAME
from maptr_ros.data.nuscenes import open_tables
from maptr_ros.frames import transform_from_pose


@dataclass(frozen=True)
class EgoPose:
    """One ego pose.

    Attributes:
        timestamp: microseconds.
        T_global_from_ego: ``(4, 4)`` ``base_link`` in the global (map) frame.
        rotation_wxyz: ``(4,)`` the stored quaternion (w, x, y, z).
    """

    timestamp: int
    T_global_from_ego: np.ndarray
    rotation_wxyz: np.ndarray


def _channel_tokens(nusc: object, first_sd_token: str) -> Iterable[str]:
    """Every ``sample_data`` token of one sensor in a scene, from the first key frame's
    (sweeps before it too: the chain ends at the scene's ends)."""
    token = first_sd_token
    while True:
        previous = nusc.get("sample_data", token)["prev"]  # type: ignore[attr-defined]
        if not previous:
            break
        token = previous
    while token:
        yield token
        token = nusc.get("sample_data", token)["next"]  # type: ignore[attr-defined]


def ego_track(
    dataroot: str | Path,
    version: str,
    scene_names: Iterable[str],
    cameras: Sequence[str] = CAMERA_NAMES,
) -> list[EgoPose]:
    """The ego poses of every camera ``sample_data`` (key frames and sweeps) and of every
    key-frame LiDAR ``sample_data`` of the named scenes, one per timestamp, in time order."""
    nusc = open_tables(dataroot, version)
    wanted = set(scene_names)
    poses: dict[int, EgoPose] = {}

    def add(sd: dict) -> None:
        pose = nusc.get("ego_pose", sd["ego_pose_token"])
        timestamp = int(sd["timestamp"])
        if timestamp not in poses:
            rotation = np.asarray(pose["rotation"], dtype=np.float64)
            T = transform_from_pose(pose["translation"], rotation)
            poses[timestamp] = EgoPose(timestamp, T, rotation)

    for scene in nusc.scene:
        if scene["name"] not in wanted:
            continue
        token = scene["first_sample_token"]
        while token:  # first the key frames' own poses (the LiDAR's), then the cameras'
            sample = nusc.get("sample", token)
            add(nusc.get("sample_data", sample["data"][LIDAR_NAME]))
            token = sample["next"]
        first = nusc.get("sample", scene["first_sample_token"])
        for camera in cameras:
            if camera in first["data"]:
                for token in _channel_tokens(nusc, first["data"][camera]):
                    add(nusc.get("sample_data", token))
    return [poses[t] for t in sorted(poses)]
