"""A hand-made, tiny dataset in the nuScenes layout, for the data tests.

One location (named ``singapore-onenorth``: the devkit knows only the official names): a
straight east-west road (global y in [-10, 10] m, x in [-200, 200] m) of two lanes, a lane
divider along y = 0, road dividers along y = +-9 m, a rectangular ped crossing at x in
[20, 24] m, y in [-8, 8] m, and an island (a hole in the road segment and the lane) at
x in [-14, -6] m, y in [-4, -2] m. One scene of ``num_samples`` key frames ``step`` metres
apart, the ego starting at the origin and heading ``yaw`` radians from east (the road stays
east-west), with the nuScenes rig (``maptr_ros.camera.nuscenes_rig``).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from maptr_ros.camera.nuscenes_rig import (
    CAMERA_NAMES,
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    NUSCENES_CAMERAS,
    NUSCENES_LIDAR,
)
from maptr_ros.frames import matrix_to_quaternion

LOCATION = "singapore-onenorth"
VERSION = "v1.0-tiny"
ROAD_HALF_WIDTH = 10.0
ROAD_X = (-200.0, 200.0)
PED_BOX = (20.0, -8.0, 24.0, 8.0)  # x0, y0, x1, y1 global
ISLAND_BOX = (-14.0, -4.0, -6.0, -2.0)


class _Nodes:
    def __init__(self) -> None:
        self.nodes: list[dict] = []

    def add(self, pts: list[tuple[float, float]]) -> list[str]:
        tokens = []
        for x, y in pts:
            token = f"node{len(self.nodes)}"
            self.nodes.append({"token": token, "x": float(x), "y": float(y)})
            tokens.append(token)
        return tokens


def _rect(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float]]:
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def write_map(dataroot: Path, location: str = LOCATION) -> None:
    """Write ``maps/expansion/<location>.json`` (map expansion v1.3 layout)."""
    nodes = _Nodes()
    polygons: list[dict] = []
    lines: list[dict] = []

    def polygon(pts: list[tuple[float, float]], holes: list | None = None) -> str:
        token = f"polygon{len(polygons)}"
        polygons.append(
            {
                "token": token,
                "exterior_node_tokens": nodes.add(pts),
                "holes": [{"node_tokens": nodes.add(h)} for h in holes or []],
            }
        )
        return token

    def line(pts: list[tuple[float, float]]) -> str:
        token = f"line{len(lines)}"
        lines.append({"token": token, "node_tokens": nodes.add(pts)})
        return token

    x0, x1 = ROAD_X
    w = ROAD_HALF_WIDTH
    road = polygon(_rect(x0, -w, x1, w), holes=[_rect(*ISLAND_BOX)])
    lanes = [
        polygon(_rect(x0, -w, x1, 0.0), holes=[_rect(*ISLAND_BOX)]),
        polygon(_rect(x0, 0.0, x1, w)),
    ]
    ped = polygon(_rect(*PED_BOX))
    xs = np.linspace(x0, x1, 41)
    lane_div = line([(x, 0.0) for x in xs])
    road_divs = [line([(x, 9.0) for x in xs]), line([(x, -9.0) for x in xs])]
    obj = {
        "version": "1.3",
        "canvas_edge": [3000.0, 3000.0],
        "polygon": polygons,
        "line": lines,
        "node": nodes.nodes,
        "drivable_area": [{"token": "da0", "polygon_tokens": [road]}],
        "road_segment": [
            {
                "token": "rs0",
                "polygon_token": road,
                "is_intersection": False,
                "drivable_area_token": "da0",
            }
        ],
        "road_block": [],
        "lane": [
            {
                "token": f"lane{i}",
                "polygon_token": tok,
                "lane_type": "CAR",
                "from_edge_line_token": "",
                "to_edge_line_token": "",
                "left_lane_divider_segments": [],
                "right_lane_divider_segments": [],
            }
            for i, tok in enumerate(lanes)
        ],
        "ped_crossing": [{"token": "ped0", "polygon_token": ped, "road_segment_token": "rs0"}],
        "walkway": [],
        "stop_line": [],
        "carpark_area": [],
        "road_divider": [
            {"token": f"rd{i}", "line_token": tok, "road_segment_token": "rs0"}
            for i, tok in enumerate(road_divs)
        ],
        "lane_divider": [{"token": "ld0", "line_token": lane_div, "lane_divider_segments": []}],
        "traffic_light": [],
        "arcline_path_3": {},
        "connectivity": {},
        "lane_connector": [],
    }
    path = dataroot / "maps" / "expansion" / f"{location}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def _yaw_quat(yaw: float) -> list[float]:
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return matrix_to_quaternion(rot).tolist()


def write_dataset(
    dataroot: Path,
    num_samples: int = 2,
    yaw: float = 0.0,
    step: float = 5.0,
    image_size: tuple[int, int] = (1600, 900),
    splits: dict[str, list[str]] | None = None,
    lidar_points: np.ndarray | None = None,
    sweeps: int = 0,
) -> Path:
    """Write the tables, the map and the images; returns ``dataroot``.

    ``lidar_points`` ``(P, 5)`` (x, y, z, intensity, ring in the LiDAR frame) is written as
    every key frame's ``LIDAR_TOP`` sweep; None writes empty sweeps. ``sweeps`` adds that
    many non-key-frame camera ``sample_data`` between two key frames (tables only, no image
    files), each camera 1 ms after the previous one, with its own ego pose on the straight
    line, its quaternion stored with w < 0 (nuScenes stores either sign).
    """
    dataroot = Path(dataroot)
    table_dir = dataroot / VERSION
    table_dir.mkdir(parents=True, exist_ok=True)
    write_map(dataroot)
    (dataroot / "maps" / "basemap.png").write_bytes(
        cv2.imencode(".png", np.zeros((4, 4), np.uint8))[1]
    )
    sensors = [*CAMERA_NAMES, NUSCENES_LIDAR.name]
    sensor_tab = [
        {
            "token": f"sensor_{n}",
            "channel": n,
            "modality": "lidar" if n == "LIDAR_TOP" else "camera",
        }
        for n in sensors
    ]
    # Intrinsics of the stored image size (the rig's are for 1600x900).
    k_scale = np.diag([image_size[0] / IMAGE_WIDTH, image_size[1] / IMAGE_HEIGHT, 1.0])
    calib_tab = []
    for n in sensors:
        cal = NUSCENES_CAMERAS.get(n, NUSCENES_LIDAR)
        calib_tab.append(
            {
                "token": f"calib_{n}",
                "sensor_token": f"sensor_{n}",
                "translation": list(cal.translation),
                "rotation": list(cal.rotation_wxyz),
                "camera_intrinsic": (k_scale @ cal.camera_matrix).tolist()
                if cal.intrinsics
                else [],
            }
        )
    rng = np.random.default_rng(0)
    ego_tab, sample_tab, sd_tab = [], [], []
    for i in range(num_samples):
        ts = 1_000_000 + i * 500_000
        pos = [i * step * np.cos(yaw), i * step * np.sin(yaw), 0.0]
        sample_tab.append(
            {
                "token": f"sample{i}",
                "timestamp": ts,
                "scene_token": "scene0",
                "prev": f"sample{i - 1}" if i > 0 else "",
                "next": f"sample{i + 1}" if i < num_samples - 1 else "",
            }
        )
        ego_tab.append(
            {"token": f"ego{i}", "timestamp": ts, "translation": pos, "rotation": _yaw_quat(yaw)}
        )
        for n in sensors:
            is_cam = n != "LIDAR_TOP"
            filename = f"samples/{n}/tiny_{n}_{i}.{'jpg' if is_cam else 'pcd.bin'}"
            (dataroot / filename).parent.mkdir(parents=True, exist_ok=True)
            if is_cam:
                img = rng.integers(
                    0, 255, (max(1, image_size[1] // 20), max(1, image_size[0] // 20), 3)
                )
                img = cv2.resize(img.astype(np.uint8), image_size, interpolation=cv2.INTER_NEAREST)
                cv2.imwrite(str(dataroot / filename), img)
            else:
                sweep = np.zeros((0, 5)) if lidar_points is None else lidar_points
                (dataroot / filename).write_bytes(np.asarray(sweep, np.float32).tobytes())
            sd_tab.append(
                {
                    "token": f"sd_{n}_{i}",
                    "sample_token": f"sample{i}",
                    "ego_pose_token": f"ego{i}",
                    "calibrated_sensor_token": f"calib_{n}",
                    "timestamp": ts,
                    "fileformat": "jpg" if is_cam else "pcd",
                    "is_key_frame": True,
                    "height": image_size[1] if is_cam else 0,
                    "width": image_size[0] if is_cam else 0,
                    "filename": filename,
                    "prev": f"sd_{n}_{i - 1}" if i > 0 else "",
                    "next": f"sd_{n}_{i + 1}" if i < num_samples - 1 else "",
                }
            )
    if sweeps:
        sd_tab = _with_sweeps(sd_tab, ego_tab, num_samples, sweeps, yaw, step)
    tables = {
        "category": [],
        "attribute": [],
        "visibility": [],
        "instance": [],
        "sample_annotation": [],
        "sensor": sensor_tab,
        "calibrated_sensor": calib_tab,
        "ego_pose": ego_tab,
        "log": [
            {
                "token": "log0",
                "logfile": "tiny",
                "vehicle": "tiny",
                "date_captured": "2026-01-01",
                "location": LOCATION,
            }
        ],
        "scene": [
            {
                "token": "scene0",
                "log_token": "log0",
                "nbr_samples": num_samples,
                "first_sample_token": "sample0",
                "last_sample_token": f"sample{num_samples - 1}",
                "name": "scene-tiny-0",
                "description": "a straight road",
            }
        ],
        "sample": sample_tab,
        "sample_data": sd_tab,
        "map": [
            {
                "token": "map0",
                "log_tokens": ["log0"],
                "category": "semantic_prior",
                "filename": "maps/basemap.png",
            }
        ],
    }
    for name, table in tables.items():
        (table_dir / f"{name}.json").write_text(json.dumps(table))
    if splits is not None:
        (table_dir / "splits.json").write_text(json.dumps(splits))
    return dataroot


def _with_sweeps(
    sd_tab: list[dict], ego_tab: list[dict], num_samples: int, sweeps: int, yaw: float, step: float
) -> list[dict]:
    """The key-frame ``sample_data`` with camera sweeps in between, chains relinked; the
    sweeps' ego poses are appended to ``ego_tab``."""
    by_channel: dict[str, list[dict]] = {}
    for sd in sd_tab:
        by_channel.setdefault(sd["calibrated_sensor_token"].removeprefix("calib_"), []).append(sd)
    out = []
    for channel, key_frames in by_channel.items():
        chain = []
        offset_us = CAMERA_NAMES.index(channel) * 1000 if channel in CAMERA_NAMES else 0
        for i, key in enumerate(key_frames):
            chain.append(key)
            if channel not in CAMERA_NAMES or i == num_samples - 1:
                continue
            for j in range(1, sweeps + 1):
                f = j / (sweeps + 1)
                ts = key["timestamp"] + int(f * 500_000) + offset_us
                distance = (i + f) * step
                pose_token = f"ego_{channel}_{i}_{j}"
                ego_tab.append(
                    {
                        "token": pose_token,
                        "timestamp": ts,
                        "translation": [distance * np.cos(yaw), distance * np.sin(yaw), 0.0],
                        "rotation": [-v for v in _yaw_quat(yaw)],
                    }
                )
                sweep = dict(key, token=f"sd_{channel}_{i}_{j}", timestamp=ts, is_key_frame=False)
                sweep.update(
                    sample_token=f"sample{i + 1}",
                    ego_pose_token=pose_token,
                    filename=f"sweeps/{channel}/tiny_{channel}_{i}_{j}.jpg",
                )
                chain.append(sweep)
        for k, sd in enumerate(chain):
            sd["prev"] = chain[k - 1]["token"] if k > 0 else ""
            sd["next"] = chain[k + 1]["token"] if k + 1 < len(chain) else ""
        out.extend(chain)
    return out
