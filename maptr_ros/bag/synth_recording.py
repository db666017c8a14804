"""A synthetic world as a user would record it: a Lanelet2 map and one rosbag2 bag per drive.

Per scene of a ``SynthConfig``, a bag ``<out>/<scene name>/`` (mcap) with what a car with a
localisation records: ``/tf_static`` once (``base_link`` to every camera's frame and to
``LIDAR_TOP``, the BEV frame), ``/tf`` at ``TF_HZ`` (``map`` -> ``base_link``, interpolated
between the drive's poses), and at ``IMAGE_HZ`` per camera a JPEG
``/<camera>/image_raw/compressed`` and its ``/<camera>/camera_info``. The worlds of all
scenes lie side by side in one map frame (scene ``i`` moved by ``scene_offset(i)``), written
as ``<out>/map.osm`` (``maptr_ros.data.synth.lanelet2_export``): the inputs
``maptr-bag dataset`` expects, with ``--bag <out>/<scene> --map <out>/map.osm``.

The cameras are the scene's own: the nuScenes rig, or the rig of the ``SynthConfig``
(``maptr-synth --recording-rig``), rendered with its mountings, intrinsics and resolution
and the generator's per-scene jitter; the bag's cameras then carry the rig's names and
``frame_id``s, and its ``LIDAR_TOP`` is the rig's BEV frame.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
from sensor_msgs.msg import CompressedImage
from std_msgs.msg import Header
from tf2_msgs.msg import TFMessage
from tqdm import tqdm

from maptr_ros.bag.convert import BASE_FRAME, MAP_FRAME, camera_info_msg, transform_msg
from maptr_ros.bag.errors import BagError
from maptr_ros.bag.io import BagWriter
from maptr_ros.camera.nuscenes_rig import LIDAR_NAME, SensorCalibration
from maptr_ros.camera.rig_calibration import RigCalibration, save_calibration
from maptr_ros.data.synth.camera_renderer import SceneRenderer
from maptr_ros.data.synth.config import SynthConfig
from maptr_ros.data.synth.lanelet2_export import SYNTH_ORIGINS, write_lanelet2_map
from maptr_ros.data.synth.lighting import scene_lighting
from maptr_ros.data.synth.sensors import CameraModel, lidar_calibration
from maptr_ros.data.synth.tables import timestamp_us
from maptr_ros.data.synth.trajectory import EgoPose
from maptr_ros.data.synth.writer import ScenePlan, plan_scene, scene_name
from maptr_ros.frames import matrix_to_quaternion, transform_from_pose
from maptr_ros.ros.messages import ns_to_stamp
from maptr_ros.ros.topics import CAMERA_INFO_TOPIC, COMPRESSED_TOPIC, TF_STATIC_TOPIC, TF_TOPIC

IMAGE_HZ = 10.0
TF_HZ = 50.0
MAP_FILE = "map.osm"
#: Spacing of the scenes' worlds in the map frame, metres.
SCENE_SPACING = 2500.0


def scene_offset(index: int) -> np.ndarray:
    """Where scene ``index``'s world lies in the recordings' map frame, metres."""
    return np.array([SCENE_SPACING * index, 0.0])


@dataclass(frozen=True)
class RecordedCamera:
    """A camera of the bag: its name and frame, and the scene camera that renders it."""

    name: str
    frame_id: str
    model: CameraModel


def recorded_cameras(
    cameras: dict[str, CameraModel], rig: RigCalibration | None
) -> list[RecordedCamera]:
    """The bag's cameras: the scene's (rendered from ``rig``, if any), each with the
    ``frame_id`` its images carry (the rig's, else the camera's name)."""
    frame_id = (lambda n: n) if rig is None else rig.camera_frame_id
    return [RecordedCamera(n, frame_id(n), c) for n, c in cameras.items()]


def _pose_at(poses: list[EgoPose], t: float) -> EgoPose:
    """The drive's pose at ``t`` s, linear between its poses (exact at them)."""
    times = np.array([p.t for p in poses])
    k = int(np.clip(np.searchsorted(times, t - 1e-9), 0, len(poses) - 1))
    if abs(times[k] - t) < 1e-9 or k == 0:
        return poses[k]
    a, b = poses[k - 1], poses[k]
    w = (t - a.t) / (b.t - a.t)
    dyaw = float(np.angle(np.exp(1j * (b.yaw - a.yaw))))
    return EgoPose(
        t, (1 - w) * a.xy + w * b.xy, a.yaw + w * dyaw, (1 - w) * a.pitch + w * b.pitch,
        (1 - w) * a.roll + w * b.roll,
    )  # fmt: skip


def _tf(pose: EgoPose, offset: np.ndarray, stamp_ns: int) -> TFMessage:
    T = pose.T_global_from_ego()
    T[:2, 3] += offset
    return TFMessage(transforms=[transform_msg(T, MAP_FRAME, BASE_FRAME, ns_to_stamp(stamp_ns))])


def write_scene_bag(
    path: Path, plan: ScenePlan, config: SynthConfig, bar: tqdm
) -> list[RecordedCamera]:
    """Render scene ``plan``'s drive and write it as a bag at ``path``; returns its cameras."""
    cams = recorded_cameras(plan.cameras, config.rig)
    light = scene_lighting(plan.rng, plan.night)
    texture_scale = config.texture_scale(config.image_scale)
    renderer = SceneRenderer(plan.world, plan.cameras, light, plan.rng, texture_scale)
    offset = scene_offset(plan.index)
    t0_ns = timestamp_us(plan.index, 0.0) * 1000
    step = round(TF_HZ / IMAGE_HZ)
    end = plan.poses[-1].t
    with BagWriter(path) as bag:
        stamp0 = ns_to_stamp(t0_ns)
        static = [
            transform_msg(c.model.T_ego_from_cam, BASE_FRAME, c.frame_id, stamp0) for c in cams
        ]
        T_lidar = transform_from_pose(*lidar_calibration(config.rig))
        static.append(transform_msg(T_lidar, BASE_FRAME, LIDAR_NAME, stamp0))
        bag.write(TF_STATIC_TOPIC, TFMessage(transforms=static), t0_ns)
        tick = 0
        while tick / TF_HZ <= end + 1e-9:
            t = tick / TF_HZ
            stamp_ns = t0_ns + round(t * 1e9)
            pose = _pose_at(plan.poses, t)
            bag.write(TF_TOPIC, _tf(pose, offset, stamp_ns), stamp_ns)
            if tick % step == 0:
                _write_images(bag, renderer.render(pose), cams, stamp_ns, config.jpeg_quality)
                bar.update()
            tick += 1
    return cams


def _write_images(
    bag: BagWriter, images: dict, cams: list[RecordedCamera], stamp_ns: int, quality: int
) -> None:
    for cam in cams:
        header = Header(stamp=ns_to_stamp(stamp_ns), frame_id=cam.frame_id)
        info = camera_info_msg(cam.model.K, cam.model.width, cam.model.height, header)
        bag.write(CAMERA_INFO_TOPIC.format(camera=cam.name), info, stamp_ns)
        ok, buf = cv2.imencode(".jpg", images[cam.name][..., ::-1],
                               [cv2.IMWRITE_JPEG_QUALITY, quality])  # fmt: skip
        if not ok:
            msg = f"JPEG encoding failed for camera {cam.name}"
            raise BagError(msg)
        jpeg = CompressedImage(header=header, format="jpeg", data=buf.tobytes())
        bag.write(COMPRESSED_TOPIC.format(camera=cam.name), jpeg, stamp_ns)


def recording_plan(config: SynthConfig, index: int) -> ScenePlan:
    """Scene ``index`` with its drive's poses at ``IMAGE_HZ`` (the key-frame rate of the
    ``SynthConfig`` is the bag's image rate here)."""
    return plan_scene(replace(config, keyframe_hz=IMAGE_HZ), index)


def write_recordings(out: str | Path, config: SynthConfig, progress: bool = True) -> list[Path]:
    """Write every scene of ``config`` (rendered from ``config.rig``, if any) as a bag under
    ``out``, their map as ``out/map.osm`` and the first bag's rig as ``out/rig.yaml``;
    returns the bag folders."""
    out = Path(out)
    bags = [out / scene_name(i) for i in range(config.scenes)]
    taken = [p for p in (*bags, out / MAP_FILE) if p.exists()]
    if taken:
        msg = f"{taken[0]} exists; choose a new output folder"
        raise BagError(msg)
    out.mkdir(parents=True, exist_ok=True)
    frames = config.scenes * (round(config.scene_seconds * IMAGE_HZ))
    worlds = []
    location = None
    with tqdm(total=frames, desc="synth recordings", unit="frame", disable=not progress) as bar:
        for i, path in enumerate(bags):
            plan = recording_plan(config, i)
            location = location or plan.location
            cams = write_scene_bag(path, plan, config, bar)
            worlds.append((plan.world, scene_offset(i)))
            if i == 0:
                save_calibration(out / "rig.yaml", _rig_of(cams, config.rig))
    write_lanelet2_map(out / MAP_FILE, worlds, SYNTH_ORIGINS[location or "boston-seaport"])
    return bags


def _rig_of(cams: list[RecordedCamera], rig: RigCalibration | None) -> RigCalibration:
    def sensor(name: str, T: np.ndarray, cam: CameraModel | None = None) -> SensorCalibration:
        t = tuple(float(v) for v in T[:3, 3])
        q = tuple(float(v) for v in matrix_to_quaternion(T[:3, :3]))
        if cam is None:
            return SensorCalibration(name, t, q)  # type: ignore[arg-type]
        k = tuple(tuple(float(v) for v in row) for row in cam.K)
        return SensorCalibration(name, t, q, k, cam.width, cam.height)  # type: ignore[arg-type]

    T_lidar = transform_from_pose(*lidar_calibration(rig))
    return RigCalibration(
        BASE_FRAME,
        sensor("bev", T_lidar),
        {c.name: sensor(c.name, c.model.T_ego_from_cam, c.model) for c in cams},
        {c.name: c.frame_id for c in cams},
    )
