"""``maptr-bag dataset``: a nuScenes-format training dataset from recorded bags and a Lanelet2 map.

Per bag (``maptr_ros.bag.recording``): samples at ``rate_hz``, each a reference-camera image
(the first camera) nearest a tick of the rate and one image of every other camera within
``sync_tolerance_s`` of it; the ego pose (``map_frame`` -> ``base_frame`` from ``/tf``,
interpolated, never extrapolated) at every image's own stamp and at the sample's; the
cameras' extrinsics from ``/tf_static`` (``base_frame`` -> each camera's ``frame_id``), their
intrinsics from their first ``CameraInfo``; the BEV frame is ``LIDAR_TOP`` where
``/tf_static`` has it, else the nuScenes mounting (the frame the network was trained in).

The map (``maptr_ros.data.lanelet2_map``, ``maptr_ros.data.lanelet2_gt``) becomes the
dataset's map expansion file, so the ground truth is the nuScenes extraction in every tool.
Everything is checked before anything is written, and the dataset is written to a temporary
folder beside ``out`` that is renamed into place at the end: a failure leaves nothing behind.

Layout under ``out``: ``<version>/*.json`` (the 13 tables), ``<version>/splits.json``,
``<version>/rig.yaml`` (the first bag's rig, ``maptr_ros.camera.rig_calibration``),
``maps/expansion/<location>.json``, ``samples/<camera>/*.jpg`` (JPEGs as recorded, PNGs as
recorded, raw images as JPEG). The LiDAR records carry the BEV frame and no sweep.
"""

from __future__ import annotations

import json
import os
import shutil
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np
from nuscenes.map_expansion import map_api
from tqdm import tqdm

from maptr_ros.bag.errors import BagError
from maptr_ros.bag.io import read_bag
from maptr_ros.bag.recording import (
    CameraStream,
    Recording,
    header_stamp_ns,
    scan_recording,
)
from maptr_ros.camera.nuscenes_rig import LIDAR_NAME, NUSCENES_LIDAR, SensorCalibration
from maptr_ros.camera.rig_calibration import RigCalibration, save_calibration
from maptr_ros.classes import CLASS_NAMES
from maptr_ros.data.lanelet2_gt import (
    Lanelet2Elements,
    load_class_table,
    map_layers,
    select_elements,
    write_map_expansion,
)
from maptr_ros.data.lanelet2_map import load_lanelet2_map
from maptr_ros.data.map_gt import MapLayers, extract_map_elements
from maptr_ros.data.synth.mapexp import make_token
from maptr_ros.data.synth.sensors import CameraModel
from maptr_ros.data.synth.tables import (
    TABLES,
    SceneTables,
    SensorFrame,
    static_tables,
    write_tables,
)
from maptr_ros.frames import PC_RANGE, matrix_to_quaternion
from maptr_ros.ros.images import raw_image_to_rgb
from maptr_ros.ros.tf_buffer import Transform, TransformError
from maptr_ros.stamps import nearest_stamp

#: Largest distance of a camera's image from its sample's stamp, seconds.
SYNC_TOLERANCE_S = 0.05
#: Longest scene: a recording is cut into scenes of this many seconds (nuScenes': 20 s).
SCENE_SECONDS = 20.0
#: JPEG quality of raw images written as JPEG.
JPEG_QUALITY = 95
_EXTENSIONS = {"jpeg": ".jpg", "png": ".png", "raw": ".jpg"}


@dataclass(frozen=True)
class DatasetOptions:
    """How to make the dataset (the flags of ``maptr-bag dataset``); ``channels`` renames
    cameras (bag camera name to the dataset's channel name, e.g. ``CAM_FRONT``)."""

    version: str = "v1.0-recorded"
    rate_hz: float = 2.0
    map_frame: str = "map"
    base_frame: str = "base_link"
    cameras: tuple[str, ...] = ()
    channels: dict[str, str] = field(default_factory=dict)
    val_fraction: float = 0.0
    origin: tuple[float, float] | None = None
    classes: str | Path | None = None
    sync_tolerance_s: float = SYNC_TOLERANCE_S
    scene_seconds: float = SCENE_SECONDS


@dataclass
class PlannedSample:
    """One sample: its stamp (the reference camera's), every camera's image stamp, and
    ``T_map_from_base`` at each of those stamps (``LIDAR_TOP``: at the sample's)."""

    stamp_ns: int
    camera_stamps: dict[str, int]
    poses: dict[str, Transform]


@dataclass
class BagPlan:
    """What one bag contributes: its recording, rig and samples (cut into scenes)."""

    recording: Recording
    rig: RigCalibration
    scenes: list[list[PlannedSample]]


@dataclass
class DatasetSummary:
    """What was written and what was skipped, and why."""

    out: Path
    version: str
    location: str
    map_frame: str
    scenes: list[str] = field(default_factory=list)
    val_scenes: list[str] = field(default_factory=list)
    samples: int = 0
    images: int = 0
    cameras: tuple[str, ...] = ()
    elements: Counter = field(default_factory=Counter)
    empty_samples: int = 0
    skipped: Counter = field(default_factory=Counter)
    warnings: list[str] = field(default_factory=list)

    def format(self) -> str:
        """The summary as printed lines."""
        counts = ", ".join(f"{self.elements[n]} {n}" for n in CLASS_NAMES)
        lines = [
            f"wrote {self.out / self.version}: {len(self.scenes)} scenes "
            f"({len(self.scenes) - len(self.val_scenes)} train, {len(self.val_scenes)} val), "
            f"{self.samples} samples, {self.images} images of {len(self.cameras)} cameras "
            f"({', '.join(self.cameras)})",
            f"map {self.location} ({self.map_frame}): {counts} elements in the samples"
            + (f"; {self.empty_samples} samples without any" if self.empty_samples else ""),
        ]
        if self.skipped:
            reasons = "; ".join(f"{n} {why}" for why, n in self.skipped.most_common())
            lines.append(f"skipped {sum(self.skipped.values())} sample times: {reasons}")
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def _sensor(name: str, T: np.ndarray, cam: CameraStream | None = None) -> SensorCalibration:
    """A sensor's calibration from its ``(4, 4)`` pose in the base frame (and its stream)."""
    t = tuple(float(v) for v in T[:3, 3])
    q = tuple(float(v) for v in matrix_to_quaternion(T[:3, :3]))
    if cam is None or cam.intrinsics is None:
        return SensorCalibration(name, t, q)  # type: ignore[arg-type]
    k = tuple(tuple(float(v) for v in row) for row in cam.intrinsics)
    return SensorCalibration(name, t, q, k, cam.width, cam.height)  # type: ignore[arg-type]


def _lookup(rec: Recording, target: str, source: str, stamp_ns: int | None) -> Transform:
    return rec.tf.lookup(target, source, stamp_ns)


def _rig(rec: Recording, options: DatasetOptions, warnings: list[str]) -> RigCalibration:
    """The bag's rig: extrinsics from ``/tf_static``, intrinsics from ``CameraInfo``."""
    base = options.base_frame
    cameras: dict[str, SensorCalibration] = {}
    frame_ids: dict[str, str] = {}
    for name, cam in rec.cameras.items():
        info_topic = f"/{cam.topic.strip('/').split('/')[0]}/camera_info"
        if cam.intrinsics is None:
            msg = (
                f"bag {rec.path}: camera {name} has images but no camera_info ({info_topic}); "
                "record it or leave the camera out with --cameras"
            )
            raise BagError(msg)
        frame = cam.frame_id or name
        try:
            T = _lookup(rec, base, frame, None).matrix
        except TransformError as exc:
            msg = f"bag {rec.path}: no extrinsics of camera {name} ({base} -> {frame}): {exc}"
            raise BagError(msg) from None
        if any(abs(d) > 1e-9 for d in cam.distortion):
            warnings.append(
                f"camera {name} has distortion {list(cam.distortion)[:5]}: its images are "
                "written as recorded and used as pinhole images"
            )
        cameras[name] = _sensor(name, T, cam)
        frame_ids[name] = frame
    try:
        bev = _sensor("bev", _lookup(rec, base, LIDAR_NAME, None).matrix)
    except TransformError:
        bev = SensorCalibration("bev", NUSCENES_LIDAR.translation, NUSCENES_LIDAR.rotation_wxyz)
    return RigCalibration(base, bev, cameras, frame_ids)


def _check_localisation(rec: Recording, options: DatasetOptions) -> None:
    try:
        _lookup(rec, options.map_frame, options.base_frame, None)
    except TransformError as exc:
        have = ", ".join(sorted(rec.dynamic_frames)[:6]) or "nothing"
        msg = (
            f"bag {rec.path} has no localisation: /tf does not give {options.map_frame} -> "
            f"{options.base_frame} ({exc}; its /tf has {have})"
        )
        raise BagError(msg) from None


def _plan_samples(
    rec: Recording, options: DatasetOptions, skipped: Counter
) -> list[PlannedSample]:
    """The samples of a bag at ``rate_hz`` (see the module docstring); ``skipped`` counts
    the ticks that gave none, by reason."""
    names = list(rec.cameras)
    ref = rec.cameras[names[0]]
    period = round(1e9 / options.rate_hz)
    tol = round(options.sync_tolerance_s * 1e9)
    if len(ref.stamps_ns) == 0:
        return []
    out: list[PlannedSample] = []
    reasons: Counter = Counter()
    last_ref = -1
    for tick in range(int(ref.stamps_ns[0]), int(ref.stamps_ns[-1]) + 1, period):
        i = nearest_stamp(ref.stamps_ns, tick, period // 2)
        if i is None or int(ref.stamps_ns[i]) == last_ref:
            reasons[f"no {ref.name} image near the tick"] += 1
            continue
        stamp = int(ref.stamps_ns[i])
        last_ref = stamp
        stamps = {ref.name: stamp}
        for name in names[1:]:
            cam: CameraStream = rec.cameras[name]
            j = nearest_stamp(cam.stamps_ns, stamp, tol)
            if j is None:
                reasons[f"no {name} image within {tol / 1e6:.0f} ms of {ref.name}'s"] += 1
                break
            stamps[name] = int(cam.stamps_ns[j])
        else:
            try:
                poses = {
                    key: _lookup(rec, options.map_frame, options.base_frame, t)
                    for key, t in {**stamps, LIDAR_NAME: stamp}.items()
                }
            except TransformError:
                reasons[f"no {options.map_frame} -> {options.base_frame} at the images' time"] += 1
                continue
            out.append(PlannedSample(stamp, stamps, poses))
    skipped.update(reasons)
    if not out:
        if not reasons:
            msg = f"bag {rec.path}: camera {ref.name} has no images"
        elif any("within" in r for r in reasons):
            msg = (
                f"bag {rec.path}: the cameras' image stamps never align within "
                f"{options.sync_tolerance_s * 1e3:.0f} ms ({reasons.most_common(1)[0][0]})"
            )
        else:
            msg = f"bag {rec.path}: no sample: {reasons.most_common(1)[0][0]}"
        raise BagError(msg)
    return out


def _scenes(samples: list[PlannedSample], seconds: float) -> list[list[PlannedSample]]:
    out: list[list[PlannedSample]] = []
    for s in samples:
        if not out or s.stamp_ns - out[-1][0].stamp_ns >= seconds * 1e9:
            out.append([])
        out[-1].append(s)
    return out


def _location(map_name: str) -> str:
    """The dataset's location: the map's name (suffixed where it is a nuScenes location, which
    the devkit would read as its own map)."""
    return f"{map_name}-lanelet2" if map_name in map_api.locations else map_name


def plan_dataset(
    bags: Sequence[str | Path],
    map_path: str | Path,
    options: DatasetOptions,
    progress: bool = False,
) -> tuple[list[BagPlan], Lanelet2Elements, MapLayers, DatasetSummary]:
    """Read the map and the bags and check everything; nothing is written."""
    if options.rate_hz <= 0:
        msg = f"--rate must be positive, got {options.rate_hz}"
        raise BagError(msg)
    if not 0.0 <= options.val_fraction < 1.0:
        msg = f"--val-fraction must be in [0, 1), got {options.val_fraction}"
        raise BagError(msg)
    renamed = list(options.channels.values())
    if len(set(renamed)) != len(renamed) or "" in renamed:
        msg = f"--cameras renames cameras to empty or repeated names: {options.channels}"
        raise BagError(msg)
    lmap = load_lanelet2_map(map_path, options.origin)
    elements = select_elements(lmap, load_class_table(options.classes))
    location = _location(lmap.name)
    layers = map_layers(elements, location)
    summary = DatasetSummary(Path(), options.version, location, lmap.frame)
    if not any(elements.counts.values()):
        msg = f"Lanelet2 map {map_path} has no element of any class (see the class table)"
        raise BagError(msg)
    plans = []
    for bag in bags:
        rec = scan_recording(bag, options.cameras or None, progress)
        renamed = {
            options.channels.get(n, n): replace(c, name=options.channels.get(n, n))
            for n, c in rec.cameras.items()
        }
        if len(renamed) < len(rec.cameras):
            msg = f"bag {bag}: --cameras renames a camera to the name of another"
            raise BagError(msg)
        rec.cameras = renamed
        _check_localisation(rec, options)
        rig = _rig(rec, options, summary.warnings)
        samples = _plan_samples(rec, options, summary.skipped)
        plans.append(BagPlan(rec, rig, _scenes(samples, options.scene_seconds)))
        if rec.report is not None and rec.report.problems:
            summary.warnings.append(f"bag {bag}: {'; '.join(rec.report.problems)}")
    _count_elements(plans, layers, summary)
    return plans, elements, layers, summary


def _count_elements(plans: list[BagPlan], layers: MapLayers, summary: DatasetSummary) -> None:
    """The ground truth of every sample, counted; BagError when no sample has any."""
    for plan in plans:
        T_base_from_bev = plan.rig.T_base_from_bev
        for scene in plan.scenes:
            for s in scene:
                found = extract_map_elements(
                    layers, s.poses[LIDAR_NAME].matrix @ T_base_from_bev, PC_RANGE
                )
                summary.elements.update(CLASS_NAMES[e.class_id] for e in found)
                summary.empty_samples += not found
    if not summary.elements:
        first = plans[0].scenes[0][0].poses[LIDAR_NAME].matrix[:2, 3]
        msg = (
            f"no map element near the trajectory (first pose at x {first[0]:.1f}, y "
            f"{first[1]:.1f} m in {summary.map_frame}): is the map in the frame of /tf's map "
            "(--origin, --map-frame)?"
        )
        raise BagError(msg)


def _split(names: list[str], fraction: float, warnings: list[str]) -> dict[str, list[str]]:
    n_val = 0
    if fraction > 0:
        if len(names) < 2:
            warnings.append("one scene only: the val split is empty")
        else:
            n_val = min(max(1, round(fraction * len(names))), len(names) - 1)
    return {"train": names[: len(names) - n_val], "val": names[len(names) - n_val :]}


def _write_image(stream: CameraStream, message: object, paths: list[Path]) -> None:
    if stream.image_format == "raw":
        rgb = raw_image_to_rgb(message.decode())  # type: ignore[attr-defined]
        ok, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            msg = f"JPEG encoding failed for {paths[0]}"
            raise BagError(msg)
        data = buf.tobytes()
    else:
        data = bytes(message.decode().data)  # type: ignore[attr-defined]
    for path in paths:
        path.write_bytes(data)


def _write_bag(
    root: Path, plan: BagPlan, first_index: int, key: str, summary: DatasetSummary, bar: tqdm
) -> list[SceneTables]:
    """The images and table records of one bag's scenes."""
    rec, rig = plan.recording, plan.rig
    bag_name = rec.path.name
    wanted: dict[tuple[str, int], list[Path]] = {}  # an image two samples share: two files
    tables: list[SceneTables] = []
    lidar_t, lidar_q = np.asarray(rig.bev.translation), np.asarray(rig.bev.rotation_wxyz)
    cameras = {
        name: CameraModel(
            name,
            np.asarray(c.translation),
            np.asarray(c.rotation_wxyz),
            c.camera_matrix,
            c.width,
            c.height,
        )
        for name, c in rig.cameras.items()
    }
    for offset, scene in enumerate(plan.scenes):
        index = first_index + offset
        date = datetime.fromtimestamp(scene[0].stamp_ns / 1e9, tz=timezone.utc)
        name = f"{bag_name}-{offset:03d}"
        logfile = f"{bag_name}-{date:%Y-%m-%d-%H-%M-%S}-{offset:03d}"
        st = SceneTables(key, index, name, summary.location, np.zeros(2), logfile=logfile,
                         date=f"{date:%Y-%m-%d}", vehicle="recorded")  # fmt: skip
        st.add_calibration(cameras, lidar_t, lidar_q)
        for k, s in enumerate(scene):
            frames = {}
            for cam, stamp in s.camera_stamps.items():
                ext = _EXTENSIONS[rec.cameras[cam].image_format]
                rel = f"samples/{cam}/{logfile}__{cam}__{stamp // 1000}{ext}"
                wanted.setdefault((rec.cameras[cam].topic, stamp), []).append(root / rel)
                frames[cam] = _frame(
                    rel, cameras[cam].width, cameras[cam].height, stamp, s.poses[cam]
                )
            frames[LIDAR_NAME] = _frame("", 0, 0, s.stamp_ns, s.poses[LIDAR_NAME])
            st.add_frames(k, s.stamp_ns // 1000, frames)
        st.finish(f"recorded: {rec.path.name}, {len(scene)} samples")
        tables.append(st)
        summary.scenes.append(name)
        summary.samples += len(scene)
    for folder in {p.parent for paths in wanted.values() for p in paths}:
        folder.mkdir(parents=True, exist_ok=True)
    streams = {c.topic: c for c in rec.cameras.values()}
    for message in read_bag(rec.path, topics=list(streams)):
        paths = wanted.pop((message.topic, header_stamp_ns(message.data)), None)
        if paths is None:
            continue
        _write_image(streams[message.topic], message, paths)
        summary.images += len(paths)
        bar.update(len(paths))
    if wanted:
        msg = f"bag {rec.path}: {len(wanted)} images vanished between two reads of it"
        raise BagError(msg)
    return tables


def _frame(rel: str, width: int, height: int, stamp_ns: int, pose: Transform) -> SensorFrame:
    return SensorFrame(
        rel, width, height, stamp_ns // 1000, pose.matrix[:3, 3].tolist(),
        [float(v) for v in pose.rotation_wxyz],
    )  # fmt: skip


def write_dataset(
    bags: Sequence[str | Path],
    map_path: str | Path,
    out: str | Path,
    options: DatasetOptions = DatasetOptions(),
    progress: bool = True,
) -> DatasetSummary:
    """Make the dataset (see the module docstring); returns what was written and skipped.

    Raises BagError (or a ``MaptrError`` of the map) naming the problem; nothing is left
    under ``out`` then.
    """
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        msg = f"{out} exists and is not empty; choose a new dataset root"
        raise BagError(msg)
    if not bags:
        msg = "no bag given (--bag)"
        raise BagError(msg)
    plans, elements, _, summary = plan_dataset(bags, map_path, options, progress)
    summary.out = out
    summary.cameras = tuple(plans[0].recording.cameras)
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tmp.mkdir(parents=True)
        key = f"recorded/{summary.location}"
        all_cameras = list(dict.fromkeys(c for p in plans for c in p.recording.cameras))
        tables: dict[str, list[dict]] = {t: [] for t in TABLES}
        tables.update(static_tables(key, all_cameras))
        total = sum(len(s.camera_stamps) for p in plans for sc in p.scenes for s in sc)
        with tqdm(total=total, desc="writing images", unit="image", disable=not progress) as bar:
            for plan in plans:
                for st in _write_bag(tmp, plan, len(summary.scenes), key, summary, bar):
                    for name, recs in st.rec.items():
                        tables[name].extend(recs)
        tables["map"].append(
            {
                "token": make_token(key, "map"),
                "category": "semantic_prior",
                "filename": "",
                "log_tokens": [r["token"] for r in tables["log"]],
            }
        )
        write_tables(tmp / options.version, tables)
        splits = _split(summary.scenes, options.val_fraction, summary.warnings)
        summary.val_scenes = splits["val"]
        with open(tmp / options.version / "splits.json", "w") as f:
            json.dump(splits, f, indent=1)
        save_calibration(tmp / options.version / "rig.yaml", plans[0].rig)
        write_map_expansion(tmp / "maps" / "expansion" / f"{summary.location}.json", elements)
        if out.exists():
            out.rmdir()
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return summary
