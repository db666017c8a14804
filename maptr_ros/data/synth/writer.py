"""Write a whole synthetic dataset in the nuScenes layout.

Layout under ``out``::

    <version>/*.json                 the 13 tables
    <version>/splits.json            {"train": [scene names], "val": [...]}
    <version>/synth_truth/*.json     the generator's map truth per scene
    maps/<token>.png                 coarse drivable-area picture per location
    maps/expansion/<location>.json   map expansion of each of the four locations
    samples/<CHANNEL>/*.jpg|*.pcd.bin
"""

from __future__ import annotations

import json
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from maptr_ros.camera.nuscenes_rig import LIDAR_NAME
from maptr_ros.camera.preprocess import resize_image
from maptr_ros.data.synth.camera_renderer import SceneRenderer
from maptr_ros.data.synth.config import LOCATIONS, SynthConfig, drives_on_left
from maptr_ros.data.synth.lidar import LidarPattern, LidarScanner
from maptr_ros.data.synth.lighting import scene_lighting
from maptr_ros.data.synth.mapexp import MapBuilder, make_token
from maptr_ros.data.synth.sensors import (
    CameraModel,
    lidar_calibration,
    rescaled_camera,
    rig_cameras,
    scene_cameras,
)
from maptr_ros.data.synth.tables import (
    TABLES,
    SceneTables,
    static_tables,
    timestamp_us,
    write_tables,
)
from maptr_ros.data.synth.trajectory import MARGIN_AHEAD, MARGIN_BEHIND, EgoPose, drive
from maptr_ros.data.synth.truth import save_truth, truth_path
from maptr_ros.data.synth.world import World, build_world
from maptr_ros.frames import matrix_to_quaternion, transform_from_pose

#: Spacing of the scenes' worlds inside a location's map, metres.
SLOT = 2500.0
_SLOTS_PER_ROW = 16
_LOCATION_WEIGHTS = (0.4, 0.2, 0.2, 0.2)
_ANNOTATION_RANGE = 60.0


@dataclass(frozen=True)
class SceneResult:
    """What one scene contributes to the dataset-wide files."""

    tables: dict[str, list[dict]]
    location: str
    map_layers: dict
    map_extent: np.ndarray
    surface: object  # shapely geometry, scene frame
    offset: np.ndarray


def scene_name(index: int) -> str:
    """Name of scene ``index``."""
    return f"synth-{index:04d}"


def scene_plan(config: SynthConfig) -> list[tuple[str, np.ndarray]]:
    """Location and map offset of every scene (a pure function of the seed)."""
    rng = np.random.default_rng([config.seed, 1_000_003])
    locs = rng.choice(len(LOCATIONS), size=config.scenes, p=_LOCATION_WEIGHTS)
    used = dict.fromkeys(LOCATIONS, 0)
    out = []
    for li in locs:
        loc = LOCATIONS[int(li)]
        slot = used[loc]
        used[loc] += 1
        offset = np.array(
            [SLOT * (1 + slot % _SLOTS_PER_ROW), SLOT * (1 + slot // _SLOTS_PER_ROW)]
        )
        out.append((loc, offset))
    return out


@dataclass
class ScenePlan:
    """Everything random about a scene, drawn in a fixed order from its own generator."""

    index: int
    location: str
    offset: np.ndarray
    world: World
    poses: list[EgoPose]
    cameras: dict[str, CameraModel]
    night: bool
    rng: np.random.Generator


def plan_scene(config: SynthConfig, index: int) -> ScenePlan:
    """World, drive, rig and light of scene ``index`` (the same for the same seed).

    ``world`` and ``poses`` are in the scene's own frame; add ``offset`` for the map frame.
    """
    location, offset = scene_plan(config)[index]
    rng = np.random.default_rng([config.seed, index])
    route_length = MARGIN_BEHIND + 15.0 + 12.0 * config.scene_seconds + MARGIN_AHEAD
    world = build_world(rng, route_length, drives_on_left(location))
    _, poses = drive(world.network, rng, config.scene_seconds, config.keyframe_hz)
    cameras = scene_cameras(rng, config.image_scale, config.rig)
    night = bool(rng.random() < config.night_fraction)
    return ScenePlan(index, location, offset, world, poses, cameras, night, rng)


def _write_images(
    out: Path, st: SceneTables, images: dict, cameras: dict, ts: int, quality: int
) -> dict:
    files = {}
    for ch, camera in cameras.items():
        rel = f"samples/{ch}/{st.logfile}__{ch}__{ts}.jpg"
        ok, buf = cv2.imencode(".jpg", images[ch][..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
        if not ok:
            msg = f"JPEG encoding failed for {rel}"
            raise RuntimeError(msg)
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        (out / rel).write_bytes(buf.tobytes())
        files[ch] = (rel, camera.width, camera.height)
    return files


def _annotate(st: SceneTables, sample_tok: str, world: World, pose: EgoPose) -> None:
    """Boxes of the vehicles near the ego (those the renderer draws)."""
    net = world.network
    for vi, veh in enumerate(world.props.vehicles):
        at = veh.pose(net, pose.t)
        if at is None or not veh.clear_of_ego(at[0], pose.xy):
            continue
        if np.linalg.norm(at[0] - pose.xy) > _ANNOTATION_RANGE:
            continue
        size = (veh.width, veh.length, veh.height)
        st.add_box(sample_tok, vi, at[0], at[1], size, veh.speed != 0.0, veh.parked)


def make_scene(
    out: Path, config: SynthConfig, index: int, on_sample: Callable[[], None] | None = None
) -> SceneResult:
    """Generate, render and write the files of one scene; return its records."""
    plan = plan_scene(config, index)
    world = plan.world
    light = scene_lighting(plan.rng, plan.night)
    render_scale = config.render_scale or config.image_scale
    render_cameras = plan.cameras
    if render_scale != config.image_scale:
        full = rig_cameras(config.rig)
        render_cameras = {
            n: rescaled_camera(
                c, config.image_scale, render_scale, (full[n].width, full[n].height)
            )
            for n, c in plan.cameras.items()
        }
    texture_scale = config.texture_scale(render_scale)
    renderer = SceneRenderer(world, render_cameras, light, plan.rng, texture_scale)
    key = f"synth/{config.seed}"
    name = scene_name(index)
    st = SceneTables(key, index, name, plan.location, plan.offset)
    lidar_mount = lidar_calibration(config.rig)
    st.add_calibration(plan.cameras, *lidar_mount)
    T_ego_from_lidar = transform_from_pose(*lidar_mount)
    scanner = LidarScanner(world.props.statics, LidarPattern(azimuths=config.lidar_azimuths))
    for k, pose in enumerate(plan.poses):
        ts = timestamp_us(index, pose.t)
        images = renderer.render(pose)
        if render_scale != config.image_scale:  # a camera of the written size: area average
            images = {
                n: resize_image(im, (plan.cameras[n].width, plan.cameras[n].height), "area")
                for n, im in images.items()
            }
        files = _write_images(out, st, images, plan.cameras, ts, config.jpeg_quality)
        points = scanner.scan(
            pose.T_global_from_ego() @ T_ego_from_lidar,
            world.props.vehicle_prisms(world.network, pose.t, pose.xy),
        )
        rel = f"samples/{LIDAR_NAME}/{st.logfile}__{LIDAR_NAME}__{ts}.pcd.bin"
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        (out / rel).write_bytes(points.tobytes())
        files[LIDAR_NAME] = (rel, 0, 0)
        rotation = [float(v) for v in matrix_to_quaternion(pose.T_global_from_ego()[:3, :3])]
        sample_tok = st.add_sample(k, pose.t, pose.xy, rotation, files)
        _annotate(st, sample_tok, world, pose)
        if on_sample is not None:
            on_sample()
    net = world.network
    desc = f"synthetic {plan.location}: {len(net.roads)} roads, {len(net.junctions)} junctions"
    st.finish(desc + (", night" if plan.night else ", day"))
    builder = MapBuilder(plan.location)
    builder.add_world(world, plan.offset, f"{key}/{index}")
    save_truth(truth_path(out, config.version, name), world.truth(), plan.offset)
    return SceneResult(
        st.rec, plan.location, builder.layers, builder.extent, world.surface, plan.offset
    )


def _scene_job(args: tuple) -> SceneResult:
    return make_scene(*args)


def generate_dataset(
    out: str | Path, config: SynthConfig, workers: int = 1, progress: bool = True
) -> Path:
    """Write a synthetic nuScenes-format dataset to ``out``; returns ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results: list[SceneResult] = []
    total = config.scenes * config.samples_per_scene
    with tqdm(total=total, desc="synth samples", unit="sample", disable=not progress) as bar:
        if workers <= 1:
            for i in range(config.scenes):
                results.append(make_scene(out, config, i, lambda: bar.update(1)))
        else:
            jobs = [(out, config, i) for i in range(config.scenes)]
            with ProcessPoolExecutor(workers) as pool:
                for res in pool.map(_scene_job, jobs):
                    results.append(res)
                    bar.update(config.samples_per_scene)
    _write_dataset_files(out, config, results)
    return out


def _write_dataset_files(out: Path, config: SynthConfig, results: list[SceneResult]) -> None:
    key = f"synth/{config.seed}"
    tables: dict[str, list[dict]] = {t: [] for t in TABLES}
    tables.update(static_tables(key, config.camera_names))
    for res in results:
        for name, recs in res.tables.items():
            tables[name].extend(recs)
    for loc in LOCATIONS:
        builder = MapBuilder(loc)
        mine = [r for r in results if r.location == loc]
        for r in mine:
            for layer, recs in r.map_layers.items():
                if isinstance(recs, list):
                    builder.layers[layer].extend(recs)
                else:
                    builder.layers[layer].update(recs)
            builder.extent = np.maximum(builder.extent, r.map_extent)
        builder.write(out)
        map_tok = make_token(key, "map", loc)
        filename = f"maps/{map_tok}.png"
        builder.write_basemap(out / filename, [(r.surface, r.offset) for r in mine])
        tables["map"].append(
            {
                "token": map_tok,
                "category": "semantic_prior",
                "filename": filename,
                "log_tokens": [rec["token"] for r in mine for rec in r.tables["log"]],
            }
        )
    write_tables(out / config.version, tables)
    names = [scene_name(i) for i in range(config.scenes)]
    n_val = min(max(config.val_scenes, 0), config.scenes)
    splits = {"train": names[: config.scenes - n_val], "val": names[config.scenes - n_val :]}
    with open(out / config.version / "splits.json", "w") as f:
        json.dump(splits, f, indent=1)
