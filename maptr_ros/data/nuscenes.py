"""Reading datasets in the nuScenes layout (v1.0-mini, v1.0-trainval or any in that layout).

``NuScenesReader`` turns every key-frame sample of a split into a ``SampleRecord``: the six
camera images, their intrinsics, the camera-from-BEV transforms (each camera at its own
timestamp, through the global frame, as the reference does), and the LiDAR and ego poses.
``NuScenesReader.map_elements`` extracts a sample's ground truth (``maptr_ros.data.map_gt``),
``NuScenesReader.lidar_points`` reads its ``LIDAR_TOP`` key-frame sweep (``read_pcd_bin``).

Splits: for the official versions (``OFFICIAL_VERSIONS``) the devkit's splits (``train``, ``val``,
``test``, ``mini_train``, ``mini_val``; on ``v1.0-mini`` ``train`` and ``val`` mean the mini
ones); for other datasets a file ``<dataroot>/<version>/splits.json`` mapping split names to
scene names (the devkit's custom-split file). ``all`` is every scene of the version.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES, LIDAR_NAME
from maptr_ros.data.errors import DatasetError, DatasetFileError
from maptr_ros.data.map_gt import MapLayers, extract_map_elements
from maptr_ros.data.records_cache import (
    RECORD_TABLES,
    cache_key,
    load_ground_truth,
    load_records,
    save_ground_truth,
    save_records,
)
from maptr_ros.data.sample_record import SampleRecord
from maptr_ros.elements import MapElement
from maptr_ros.frames import PC_RANGE, invert_transform, transform_from_pose

__all__ = ["DatasetError", "DatasetFileError", "NuScenesReader", "open_tables"]

ALL_SPLIT = "all"
#: Values per point of a nuScenes ``.pcd.bin`` file: x, y, z, intensity, ring (float32).
PCD_BIN_FIELDS: tuple[str, ...] = ("x", "y", "z", "intensity", "ring")
OFFICIAL_VERSIONS: tuple[str, ...] = ("v1.0-mini", "v1.0-trainval", "v1.0-test")


def open_tables(dataroot: str | Path, version: str, verbose: bool = False) -> Any:
    """The devkit's ``NuScenes`` of a dataset; its errors on a missing or unreadable table
    file become ``DatasetFileError`` or ``DatasetError`` naming the file."""
    from nuscenes.nuscenes import NuScenes

    try:
        return NuScenes(version=version, dataroot=str(dataroot), verbose=verbose)
    except FileNotFoundError as err:
        msg = f"missing table {err.filename or err}: not a {version} dataset in {dataroot}"
        raise DatasetFileError(msg) from None
    except (OSError, ValueError, AssertionError) as err:
        msg = f"cannot read the tables of {Path(dataroot) / version}: {err}"
        raise DatasetError(msg) from None


def read_pcd_bin(path: str | Path) -> np.ndarray:
    """The points ``(P, 5)`` float32 of a nuScenes ``.pcd.bin`` file (``PCD_BIN_FIELDS``).

    Raises DatasetError when the file is missing or its size is not a whole number of points.
    """
    try:
        raw = np.fromfile(path, dtype=np.float32)
    except OSError as err:
        msg = f"cannot read LiDAR file {path}: {err.strerror or err}"
        raise DatasetError(msg) from None
    width = len(PCD_BIN_FIELDS)
    if raw.size % width:
        msg = f"LiDAR file {path} holds {raw.size} floats, not a multiple of {width}"
        raise DatasetError(msg)
    return raw.reshape(-1, width)


def _official_split_scenes(version: str, split: str) -> list[str]:
    from nuscenes.utils.splits import create_splits_scenes

    splits = create_splits_scenes()
    if version == "v1.0-mini" and split in ("train", "val"):
        split = f"mini_{split}"
    if split not in splits:
        msg = f"unknown split {split!r} for {version}; expected one of {', '.join(splits)}, all"
        raise DatasetError(msg)
    return list(splits[split])


def split_scene_names(dataroot: str | Path, version: str, split: str) -> list[str] | None:
    """Scene names of a split, or None for ``all``.

    Reads ``<dataroot>/<version>/splits.json`` when it exists, else the devkit's official
    splits for the official versions.
    """
    if split == ALL_SPLIT:
        return None
    path = Path(dataroot) / version / "splits.json"
    if path.is_file():
        with path.open() as f:
            splits = json.load(f)
        if split not in splits:
            msg = f"unknown split {split!r} in {path}; expected one of {', '.join(splits)}, all"
            raise DatasetError(msg)
        return [str(s) for s in splits[split]]
    if version in OFFICIAL_VERSIONS:
        return _official_split_scenes(version, split)
    msg = f"no split file {path}: only split 'all' is available for {version}"
    raise DatasetError(msg)


def _pose(record: dict) -> np.ndarray:
    return transform_from_pose(record["translation"], record["rotation"])


class NuScenesReader:
    """The key-frame samples of one split of a nuScenes-format dataset.

    The tables are loaded with ``nuscenes-devkit`` once, when the reader is built; the
    ``NuScenes`` object is then dropped (it is large), keeping only the records. Maps are
    loaded on first use, one per location.

    Args:
        dataroot: folder holding ``<version>/`` (the tables), ``samples/`` and ``maps/``.
        version: the table folder's name, e.g. ``v1.0-mini``.
        split: a split name (see module docstring) or ``all``.
        camera_names: which cameras to read, channels of the dataset in any order (the
            nuScenes ``CAMERA_NAMES``, or a rig's for ``maptr-synth --rig``; empty for ground
            truth only).
        verbose: print the devkit's loading messages and a progress bar.
        cache_dir: where to keep the records and the ground truth between runs
            (``maptr_ros.data.records_cache``); None reads the tables every time.
    """

    def __init__(
        self,
        dataroot: str | Path,
        version: str,
        split: str = ALL_SPLIT,
        camera_names: Sequence[str] = CAMERA_NAMES,
        verbose: bool = False,
        cache_dir: str | Path | None = None,
    ) -> None:
        self.dataroot = Path(dataroot)
        self.version = version
        self.split = split
        self.camera_names = tuple(camera_names)
        if not (self.dataroot / version).is_dir():
            msg = f"no table folder {self.dataroot / version}"
            raise DatasetError(msg)
        self._maps: dict[str, MapLayers] = {}
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.records = self._cached_records(verbose)

    def _table_files(self) -> list[Path]:
        return [self.dataroot / self.version / f"{t}.json" for t in RECORD_TABLES]

    def _cached_records(self, verbose: bool) -> list[SampleRecord]:
        if self.cache_dir is None:
            return self._load_records(verbose)
        parts = (str(self.dataroot.resolve()), self.version, self.split, self.camera_names)
        self._key = cache_key(parts, self._table_files())
        stem = self.cache_dir / f"records_{self._key}"
        records = load_records(stem)
        if records is None:
            records = self._load_records(verbose)
            if records:
                save_records(stem, records)
        return records

    def _load_records(self, verbose: bool) -> list[SampleRecord]:
        nusc = open_tables(self.dataroot, self.version, verbose)
        wanted = split_scene_names(self.dataroot, self.version, self.split)
        scenes = sorted(nusc.scene, key=lambda s: s["name"])
        if wanted is not None:
            names = set(wanted)
            scenes = [s for s in scenes if s["name"] in names]
            if not scenes:
                msg = f"split {self.split!r} has no scene in {self.dataroot / self.version}"
                raise DatasetError(msg)
        total = sum(s["nbr_samples"] for s in scenes)
        records: list[SampleRecord] = []
        with tqdm(total=total, desc="reading samples", disable=not verbose) as bar:
            for scene in scenes:
                location = nusc.get("log", scene["log_token"])["location"]
                token = scene["first_sample_token"]
                while token:
                    sample = nusc.get("sample", token)
                    records.append(self._record(nusc, sample, scene["name"], location))
                    token = sample["next"]
                    bar.update()
        return records

    def _record(self, nusc: object, sample: dict, scene_name: str, location: str) -> SampleRecord:
        lidar_sd = nusc.get("sample_data", sample["data"][LIDAR_NAME])
        T_ego_from_bev = _pose(nusc.get("calibrated_sensor", lidar_sd["calibrated_sensor_token"]))
        ego_pose = nusc.get("ego_pose", lidar_sd["ego_pose_token"])
        T_global_from_ego = _pose(ego_pose)
        T_global_from_bev = T_global_from_ego @ T_ego_from_bev
        paths, sizes, ks, ts = [], [], [], []
        for cam in self.camera_names:
            if cam not in sample["data"]:
                channels = sorted(c for c in sample["data"] if c != LIDAR_NAME)
                msg = (
                    f"sample {sample['token']} has no key frame of camera {cam} (the "
                    f"dataset's cameras: {', '.join(channels)}); give the model's rig"
                )
                raise DatasetError(msg)
            sd = nusc.get("sample_data", sample["data"][cam])
            calib = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
            T_global_from_cam = _pose(nusc.get("ego_pose", sd["ego_pose_token"])) @ _pose(calib)
            ts.append(invert_transform(T_global_from_cam) @ T_global_from_bev)
            ks.append(np.asarray(calib["camera_intrinsic"], dtype=np.float64))
            paths.append(str(self.dataroot / sd["filename"]))
            sizes.append((int(sd["width"]), int(sd["height"])))
        return SampleRecord(
            sample_token=sample["token"],
            scene_name=scene_name,
            location=location,
            timestamp=int(lidar_sd["timestamp"]),
            camera_names=self.camera_names,
            image_paths=tuple(paths),
            image_sizes=tuple(sizes),
            intrinsics=np.asarray(ks, dtype=np.float64).reshape(-1, 3, 3),
            T_camera_from_bev=np.asarray(ts, dtype=np.float64).reshape(-1, 4, 4),
            T_global_from_bev=T_global_from_bev,
            T_global_from_ego=T_global_from_ego,
            T_ego_from_bev=T_ego_from_bev,
            ego_rotation_wxyz=np.asarray(ego_pose["rotation"], dtype=np.float64),
            lidar_path=str(self.dataroot / lidar_sd["filename"]),
        )

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, index: int) -> SampleRecord:
        return self.records[index]

    def __iter__(self) -> Iterator[SampleRecord]:
        return iter(self.records)

    def lidar_points(self, record: SampleRecord) -> np.ndarray:
        """The sample's ``LIDAR_TOP`` key-frame points ``(P, 3)`` float64, x, y, z in metres in
        the LiDAR (BEV) frame, at the LiDAR's timestamp (``read_pcd_bin``)."""
        return read_pcd_bin(record.lidar_path)[:, :3].astype(np.float64)

    def map_layers(self, location: str) -> MapLayers:
        """The map of a location, loaded on first use."""
        if location not in self._maps:
            self._maps[location] = MapLayers.load(self.dataroot, location)
        return self._maps[location]

    def clear_maps(self) -> None:
        """Forget the loaded maps (they are large); they reload on the next use."""
        self._maps.clear()

    def map_elements(
        self, record: SampleRecord, pc_range: Sequence[float] = PC_RANGE
    ) -> list[MapElement]:
        """A sample's ground-truth map elements (raw vertices, metres, BEV frame)."""
        return extract_map_elements(
            self.map_layers(record.location), record.T_global_from_bev, pc_range
        )

    def ground_truth(
        self, pc_range: Sequence[float] = PC_RANGE, progress: bool = False
    ) -> dict[str, list[MapElement]]:
        """Every sample's ground-truth elements, by sample token, in reader order.

        With a ``cache_dir`` the result is kept on disk, keyed also by the range and the map
        files, and read back on the next call.
        """
        path = None
        if self.cache_dir is not None:
            locations = sorted({r.location for r in self.records})
            maps = [self.dataroot / "maps" / "expansion" / f"{loc}.json" for loc in locations]
            path = self.cache_dir / f"gt_{cache_key((self._key, tuple(pc_range)), maps)}.json"
            cached = load_ground_truth(path)
            if cached is not None and list(cached) == [r.sample_token for r in self.records]:
                return cached
        gt = {
            rec.sample_token: self.map_elements(rec, pc_range)
            for rec in tqdm(self.records, desc="extracting ground truth", disable=not progress)
        }
        if path is not None:
            save_ground_truth(path, gt)
        return gt
