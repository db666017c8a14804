"""Rig files: a camera rig's cameras (names, image size, intrinsics, mountings) and the BEV
frame, relative to base_link.

A rig (or calibration) file is YAML (read with ``yaml.safe_load``)::

    frame_id: base_link            # the frame every pose below is expressed in
    bev_frame:                     # optional: where the network's BEV grid sits
      name: LIDAR_TOP              # optional, how checkpoints and logs call it
      translation: [0.94, 0.0, 1.84]
      rotation: [w, x, y, z]
    cameras:                       # 1 to N pinhole cameras, in the network's camera order
      CAM_FRONT:
        translation: [1.70, 0.016, 1.51]   # camera optical frame to frame_id, metres
        rotation: [w, x, y, z]             # quaternion, camera optical frame to frame_id
        frame_id: CAM_FRONT                # optional: the frame_id its images carry
        intrinsics: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]   # optional, pixels
        width: 1600                        # optional, with intrinsics
        height: 900

Without ``bev_frame`` the BEV grid is ``maptr_ros.camera.bev_frame.BASE_LINK_BEV`` (on
``frame_id``'s origin, x right, y forward). ``maptr-synth --rig`` and ``maptr-train --rig``
use the file's BEV frame (the data's and the model's frame); the node and the bag tools
always use the one the model's checkpoint records. ``load_rig`` reads a file as the rig of
a model or a synthetic dataset: every camera then needs its intrinsics and image size.

The node takes intrinsics from ``CameraInfo`` and uses the file's only where a camera has
not sent one. With a file, the node takes the extrinsics from it, not from TF; an image
whose header ``frame_id`` is neither empty nor the camera's ``frame_id`` (default: the
camera's name) is a warning (once), and the image is used: the topic says which camera it
is. ``config/nuscenes_rig.yaml`` holds the nuScenes rig of ``maptr_ros.camera.nuscenes_rig``, the
fallback for frames TF does not have.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import yaml

from maptr_ros.camera.bev_frame import BASE_LINK_BEV
from maptr_ros.camera.nuscenes_rig import NUSCENES_CAMERAS, NUSCENES_LIDAR, SensorCalibration
from maptr_ros.errors import MaptrError
from maptr_ros.frames import invert_transform


class CalibrationError(MaptrError, ValueError):
    """A calibration file is missing, unreadable or inconsistent."""


@dataclass(frozen=True)
class RigCalibration:
    """Extrinsics of a camera rig and of the BEV frame, all relative to ``frame_id``."""

    frame_id: str
    bev: SensorCalibration
    cameras: dict[str, SensorCalibration]
    camera_frame_ids: dict[str, str] = field(default_factory=dict)

    def camera_frame_id(self, camera: str) -> str:
        """The ``frame_id`` a camera's images carry (default: the camera's name)."""
        return self.camera_frame_ids.get(camera, camera)

    @property
    def T_base_from_bev(self) -> np.ndarray:
        """4x4 transform from the BEV frame to ``frame_id``."""
        return self.bev.T_base_from_sensor

    def T_camera_from_bev(self, camera: str) -> np.ndarray:
        """4x4 transform from the BEV frame to a camera's optical frame."""
        try:
            cam = self.cameras[camera]
        except KeyError:
            msg = f"camera {camera!r} is not in the calibration ({', '.join(self.cameras)})"
            raise CalibrationError(msg) from None
        return invert_transform(cam.T_base_from_sensor) @ self.T_base_from_bev

    @property
    def camera_names(self) -> tuple[str, ...]:
        """The cameras in file order (the network's camera order for a model's rig)."""
        return tuple(self.cameras)

    def with_bev(self, bev: SensorCalibration) -> RigCalibration:
        """The rig with another BEV frame (a model's, ``maptr_ros.camera.bev_frame``)."""
        return replace(self, bev=bev)


def nuscenes_rig() -> RigCalibration:
    """The nuScenes rig of ``maptr_ros.camera.nuscenes_rig`` (the node's default calibration)."""
    return RigCalibration("base_link", replace(NUSCENES_LIDAR, name="bev"), dict(NUSCENES_CAMERAS))


def _vector(value: object, size: int, where: str) -> tuple[float, ...]:
    arr = np.asarray(value, dtype=np.float64) if isinstance(value, list) else None
    if arr is None or arr.shape != (size,) or not np.all(np.isfinite(arr)):
        msg = f"{where}: expected a list of {size} finite numbers, got {value!r}"
        raise CalibrationError(msg)
    return tuple(float(v) for v in arr)


def _size(value: object, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        msg = f"{where}: expected a positive whole number of pixels, got {value!r}"
        raise CalibrationError(msg)
    return value


def _pose(name: str, entry: object, where: str) -> SensorCalibration:
    if not isinstance(entry, dict):
        msg = f"{where}: expected a mapping with translation and rotation"
        raise CalibrationError(msg)
    translation = _vector(entry.get("translation"), 3, f"{where}.translation")
    rotation = _vector(entry.get("rotation"), 4, f"{where}.rotation")
    if abs(np.linalg.norm(rotation) - 1.0) > 1e-3:
        msg = f"{where}.rotation: quaternion (w, x, y, z) must have unit norm, got {rotation}"
        raise CalibrationError(msg)
    intrinsics = None
    if entry.get("intrinsics") is not None:
        k = np.asarray(entry["intrinsics"], dtype=np.float64)
        if k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
            msg = f"{where}.intrinsics: expected a 3x3 camera matrix with positive focal lengths"
            raise CalibrationError(msg)
        intrinsics = tuple(tuple(float(v) for v in row) for row in k)
    width = _size(entry.get("width", 1600), f"{where}.width")
    height = _size(entry.get("height", 900), f"{where}.height")
    return SensorCalibration(name, translation, rotation, intrinsics, width, height)  # type: ignore[arg-type]


def load_calibration(path: str | Path) -> RigCalibration:
    """Read a calibration YAML file; raises CalibrationError naming the file and the problem."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        msg = f"calibration file {path} does not exist"
        raise CalibrationError(msg) from None
    except (OSError, yaml.YAMLError) as exc:
        msg = f"calibration file {path} cannot be read: {exc}"
        raise CalibrationError(msg) from None
    return _parse(data, f"calibration file {path}")


def _parse(data: object, where: str) -> RigCalibration:
    """A rig from a file's data; CalibrationError naming ``where`` and the problem."""
    if not isinstance(data, dict) or not isinstance(data.get("cameras"), dict):
        msg = f"{where}: expected a mapping with a 'cameras' section"
        raise CalibrationError(msg)
    try:
        bev_entry = data.get("bev_frame")
        if bev_entry is None:
            bev = BASE_LINK_BEV
        else:
            name = bev_entry.get("name", "bev") if isinstance(bev_entry, dict) else "bev"
            bev = _pose(str(name), bev_entry, "bev_frame")
        cameras = {
            str(name): _pose(str(name), entry, f"cameras.{name}")
            for name, entry in data["cameras"].items()
        }
    except CalibrationError as exc:
        msg = f"{where}: {exc}"
        raise CalibrationError(msg) from None
    if not cameras:
        msg = f"{where}: no cameras"
        raise CalibrationError(msg)
    if any(not name.strip() or "/" in name for name in cameras):
        msg = f"{where}: camera names must be non-empty and free of '/'"
        raise CalibrationError(msg)
    frame_ids = {
        str(name): str(entry["frame_id"])
        for name, entry in data["cameras"].items()
        if isinstance(entry, dict) and entry.get("frame_id")
    }
    return RigCalibration(str(data.get("frame_id", "base_link")), bev, cameras, frame_ids)


def load_rig(path: str | Path) -> RigCalibration:
    """Read a rig file (``load_calibration``) as the rig of a model or a synthetic dataset:
    CalibrationError unless every camera has its intrinsics and image size."""
    rig = load_calibration(path)
    lacking = [name for name, cam in rig.cameras.items() if cam.intrinsics is None]
    if lacking:
        msg = f"rig file {path}: cameras {', '.join(lacking)} have no intrinsics (3x3, pixels)"
        raise CalibrationError(msg)
    return rig


def save_calibration(path: str | Path, rig: RigCalibration) -> None:
    """Write a calibration YAML file that ``load_calibration`` reads back unchanged."""
    Path(path).write_text(calibration_yaml(rig))


def calibration_yaml(rig: RigCalibration) -> str:
    """The text of a calibration file of ``rig`` (``save_calibration``)."""
    return _HEADER + yaml.safe_dump(rig_record(rig), sort_keys=False, default_flow_style=None)


def rig_record(rig: RigCalibration) -> dict:
    """The rig as plain data (what a file holds; checkpoints store it under ``rig``)."""

    def entry(sensor: SensorCalibration) -> dict:
        out: dict = {
            "translation": list(sensor.translation),
            "rotation": list(sensor.rotation_wxyz),
        }
        if sensor.intrinsics is not None:
            out["intrinsics"] = [list(row) for row in sensor.intrinsics]
            out["width"] = sensor.width
            out["height"] = sensor.height
        return out

    bev = entry(rig.bev)
    if rig.bev.name != "bev":
        bev = {"name": rig.bev.name, **bev}
    data = {
        "frame_id": rig.frame_id,
        "bev_frame": bev,
        "cameras": {
            name: {
                **entry(cam),
                **(
                    {"frame_id": rig.camera_frame_ids[name]}
                    if name in rig.camera_frame_ids
                    else {}
                ),
            }
            for name, cam in rig.cameras.items()
        },
    }
    return data


def rig_from_record(data: object, where: str = "checkpoint") -> RigCalibration:
    """A rig from ``rig_record``'s data (``where`` names it in errors)."""
    return _parse(data, where)


_HEADER = (
    "# maptr_ros rig calibration: sensor to frame_id poses (maptr_ros/camera/rig_calibration.py)\n"
)


def default_calibration_path() -> Path:
    """The shipped nuScenes rig file (in the source tree or the installed share folder)."""
    here = Path(__file__).resolve().parent
    candidates = [here.parents[1] / "config" / "nuscenes_rig.yaml"]
    try:
        from ament_index_python.packages import get_package_share_directory

        share = Path(get_package_share_directory("maptr_ros"))
        candidates.append(share / "config" / "nuscenes_rig.yaml")
    except Exception:  # no ROS install here: the source tree is the only place
        pass
    for candidate in candidates:
        if candidate.exists():
            return candidate
    return candidates[0]
