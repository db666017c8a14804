"""The 13 nuScenes tables of a synthetic dataset (``<dataroot>/<version>/*.json``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES, LIDAR_NAME
from maptr_ros.data.synth.mapexp import make_token
from maptr_ros.data.synth.sensors import CameraModel

TABLES: tuple[str, ...] = (
    "attribute",
    "calibrated_sensor",
    "category",
    "ego_pose",
    "instance",
    "log",
    "map",
    "sample",
    "sample_annotation",
    "sample_data",
    "scene",
    "sensor",
    "visibility",
)
CATEGORIES: tuple[tuple[str, str], ...] = (
    ("vehicle.car", "Vehicle designed primarily for personal use."),
    ("vehicle.truck", "Vehicles primarily designed to haul cargo."),
    ("vehicle.bus.rigid", "Rigid bus."),
)
ATTRIBUTES: tuple[str, ...] = ("vehicle.moving", "vehicle.stopped", "vehicle.parked")
VISIBILITY: tuple[tuple[str, str], ...] = (
    ("1", "v0-40"),
    ("2", "v40-60"),
    ("3", "v60-80"),
    ("4", "v80-100"),
)
#: First key frame time of scene 0, microseconds (mid 2018, like the nuScenes logs).
T0_US = 1_532_400_000_000_000


def timestamp_us(scene_index: int, t: float) -> int:
    """Timestamp (microseconds) of time ``t`` seconds into scene ``scene_index``."""
    return T0_US + scene_index * 100_000_000 + round(t * 1e6)


def yaw_quaternion(yaw: float) -> list[float]:
    """Quaternion (w, x, y, z) of a rotation about z."""
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def static_tables(key: str, camera_names: tuple[str, ...] = CAMERA_NAMES) -> dict[str, list[dict]]:
    """``category``, ``attribute``, ``visibility`` and ``sensor`` records (one sensor per
    camera channel and the ``LIDAR_TOP``)."""
    return {
        "category": [
            {"token": make_token(key, "category", n), "name": n, "description": d}
            for n, d in CATEGORIES
        ],
        "attribute": [
            {"token": make_token(key, "attribute", n), "name": n, "description": n}
            for n in ATTRIBUTES
        ],
        "visibility": [
            {"token": t, "level": lv, "description": f"visibility of whole object is {lv}"}
            for t, lv in VISIBILITY
        ],
        "sensor": [
            {
                "token": make_token(key, "sensor", ch),
                "channel": ch,
                "modality": "camera" if ch != LIDAR_NAME else "lidar",
            }
            for ch in (*camera_names, LIDAR_NAME)
        ],
    }


class SceneTables:
    """Records of one scene: log, scene, samples, sample data, poses, calibration, boxes."""

    def __init__(self, key: str, index: int, name: str, location: str, offset: np.ndarray) -> None:
        self.key, self.index, self.name, self.location = key, index, name, location
        self.offset = np.asarray(offset, dtype=np.float64)
        self.rec: dict[str, list[dict]] = {t: [] for t in TABLES}
        self.log_token = self.tok("log")
        date = "2018-08-01"
        self.logfile = f"n015-{date}-12-00-00+0800-synth{index:04d}"
        self.rec["log"].append(
            {
                "token": self.log_token,
                "logfile": self.logfile,
                "vehicle": "n015",
                "date_captured": date,
                "location": location,
            }
        )
        self.calib: dict[str, str] = {}
        self._last_sd: dict[str, dict] = {}
        self._ann: dict[int, dict] = {}  # vehicle index -> last annotation record
        self._inst: dict[int, dict] = {}

    def tok(self, *parts: object) -> str:
        """A deterministic token of this scene."""
        return make_token(self.key, self.index, *parts)

    def add_calibration(
        self, cameras: dict[str, CameraModel], lidar_t: np.ndarray, lidar_q: np.ndarray
    ) -> None:
        """One ``calibrated_sensor`` record per sensor (cameras with written-image intrinsics)."""
        for ch in (*cameras, LIDAR_NAME):
            tok = self.tok("calibrated_sensor", ch)
            self.calib[ch] = tok
            if ch == LIDAR_NAME:
                t, q, k = lidar_t, lidar_q, []
            else:
                cam = cameras[ch]
                t, q, k = cam.translation, cam.rotation_wxyz, cam.K.tolist()
            self.rec["calibrated_sensor"].append(
                {
                    "token": tok,
                    "sensor_token": make_token(self.key, "sensor", ch),
                    "translation": [float(v) for v in t],
                    "rotation": [float(v) for v in q],
                    "camera_intrinsic": k,
                }
            )

    def add_sample(
        self,
        k: int,
        t: float,
        xy: np.ndarray,
        rotation_wxyz: list[float],
        files: dict[str, tuple[str, int, int]],
    ) -> str:
        """A key frame: ``sample``, one ego pose and ``sample_data`` per sensor.

        ``files`` maps channel -> (relative filename, width, height); 0 x 0 for the LiDAR.
        """
        ts = timestamp_us(self.index, t)
        tok = self.tok("sample", k)
        prev = self.rec["sample"][-1] if self.rec["sample"] else None
        self.rec["sample"].append(
            {
                "token": tok,
                "timestamp": ts,
                "prev": prev["token"] if prev else "",
                "next": "",
                "scene_token": self.tok("scene"),
            }
        )
        if prev:
            prev["next"] = tok
        for ch, (filename, width, height) in files.items():
            pose_tok = self.tok("ego_pose", k, ch)
            self.rec["ego_pose"].append(
                {
                    "token": pose_tok,
                    "timestamp": ts,
                    "rotation": rotation_wxyz,
                    "translation": [
                        float(xy[0] + self.offset[0]),
                        float(xy[1] + self.offset[1]),
                        0.0,
                    ],
                }
            )
            sd_tok = self.tok("sample_data", k, ch)
            last = self._last_sd.get(ch)
            rec = {
                "token": sd_tok,
                "sample_token": tok,
                "ego_pose_token": pose_tok,
                "calibrated_sensor_token": self.calib[ch],
                "timestamp": ts,
                "fileformat": "pcd" if ch == LIDAR_NAME else "jpg",
                "is_key_frame": True,
                "height": height,
                "width": width,
                "filename": filename,
                "prev": last["token"] if last else "",
                "next": "",
            }
            if last:
                last["next"] = sd_tok
            self._last_sd[ch] = rec
            self.rec["sample_data"].append(rec)
        return tok

    def add_box(
        self,
        sample_token: str,
        vehicle: int,
        center: np.ndarray,
        yaw: float,
        size_wlh: tuple[float, float, float],
        moving: bool,
        parked: bool,
    ) -> None:
        """A ``sample_annotation`` of a vehicle (its ``instance`` is made on first sight)."""
        length = size_wlh[1]
        cat = (
            "vehicle.car"
            if length < 6
            else ("vehicle.bus.rigid" if length > 10 else "vehicle.truck")
        )
        attr = "vehicle.parked" if parked else ("vehicle.moving" if moving else "vehicle.stopped")
        tok = self.tok("sample_annotation", sample_token, vehicle)
        inst = self._inst.get(vehicle)
        if inst is None:
            inst = {
                "token": self.tok("instance", vehicle),
                "category_token": make_token(self.key, "category", cat),
                "nbr_annotations": 0,
                "first_annotation_token": tok,
                "last_annotation_token": tok,
            }
            self._inst[vehicle] = inst
            self.rec["instance"].append(inst)
        prev = self._ann.get(vehicle)
        rec = {
            "token": tok,
            "sample_token": sample_token,
            "instance_token": inst["token"],
            "visibility_token": "4",
            "attribute_tokens": [make_token(self.key, "attribute", attr)],
            "translation": [
                float(center[0] + self.offset[0]),
                float(center[1] + self.offset[1]),
                size_wlh[2] / 2,
            ],
            "size": [float(v) for v in size_wlh],
            "rotation": yaw_quaternion(yaw),
            "prev": prev["token"] if prev else "",
            "next": "",
            "num_lidar_pts": 0,
            "num_radar_pts": 0,
        }
        if prev:
            prev["next"] = tok
        inst["nbr_annotations"] += 1
        inst["last_annotation_token"] = tok
        self._ann[vehicle] = rec
        self.rec["sample_annotation"].append(rec)

    def finish(self, description: str) -> None:
        """The ``scene`` record, once all samples are in."""
        samples = self.rec["sample"]
        self.rec["scene"].append(
            {
                "token": self.tok("scene"),
                "log_token": self.log_token,
                "nbr_samples": len(samples),
                "first_sample_token": samples[0]["token"],
                "last_sample_token": samples[-1]["token"],
                "name": self.name,
                "description": description,
            }
        )


def write_tables(table_root: Path, tables: dict[str, list[dict]]) -> None:
    """Write every table as ``<table_root>/<name>.json``."""
    table_root.mkdir(parents=True, exist_ok=True)
    for name in TABLES:
        with open(table_root / f"{name}.json", "w") as f:
            json.dump(tables.get(name, []), f, indent=0)
