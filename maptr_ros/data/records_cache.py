"""A disk cache of a split's ``SampleRecord`` list and ground truth.

Loading the tables of ``v1.0-trainval`` with ``nuscenes-devkit`` takes about a minute and
several GB of memory, and extracting the ground truth of its 34k samples some minutes more;
both are the same at every run. ``NuScenesReader`` and ``MapDataset`` keep them under the cache
folder, keyed by the dataset path, version, split, cameras and the sizes and modification times
of the files they come from, so a changed dataset is read afresh. Records are stored as JSON
(strings) plus an ``.npz`` (arrays, no pickles); ground truth in the evaluator's GT JSON layout.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from maptr_ros.data.sample_record import SampleRecord
from maptr_ros.elements import MapElement
from maptr_ros.formats.reference_json import EvalFormatError, load_gt_json, save_gt_json

_STRING_FIELDS = ("sample_token", "scene_name", "location", "lidar_path")
_ARRAY_FIELDS = (
    "intrinsics",
    "T_camera_from_bev",
    "T_global_from_bev",
    "T_global_from_ego",
    "T_ego_from_bev",
    "ego_rotation_wxyz",
)
#: The table files the records are read from.
RECORD_TABLES = (
    "scene",
    "sample",
    "sample_data",
    "ego_pose",
    "calibrated_sensor",
    "sensor",
    "log",
    "splits",
)


def cache_key(parts: Iterable[object], files: Iterable[Path]) -> str:
    """A digest of some values and of the size and modification time of some files."""
    h = hashlib.sha1()
    for p in parts:
        h.update(repr(p).encode())
    for f in files:
        st = f.stat() if f.is_file() else None
        h.update(f"{f}|{st.st_size if st else -1}|{st.st_mtime_ns if st else -1}".encode())
    return h.hexdigest()[:20]


def _atomic_write(path: Path, write: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)  # type: ignore[operator]
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def save_records(stem: Path, records: Sequence[SampleRecord]) -> None:
    """Write records to ``<stem>.json`` and ``<stem>.npz``."""
    meta = {
        "records": [
            {
                **{f: getattr(r, f) for f in _STRING_FIELDS},
                "timestamp": r.timestamp,
                "camera_names": list(r.camera_names),
                "image_paths": list(r.image_paths),
                "image_sizes": [list(s) for s in r.image_sizes],
            }
            for r in records
        ]
    }
    if not records:
        msg = "no records to save"
        raise ValueError(msg)
    arrays = {f: np.stack([getattr(r, f) for r in records]) for f in _ARRAY_FIELDS}

    def write_npz(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    def write_json(tmp: str) -> None:
        Path(tmp).write_text(json.dumps(meta))

    _atomic_write(stem.with_suffix(".npz"), write_npz)
    _atomic_write(stem.with_suffix(".json"), write_json)


def load_records(stem: Path) -> list[SampleRecord] | None:
    """Records written by ``save_records``, or None if absent or unreadable."""
    try:
        meta = json.loads(stem.with_suffix(".json").read_text())
        with np.load(stem.with_suffix(".npz"), allow_pickle=False) as npz:
            arrays = {f: npz[f] for f in _ARRAY_FIELDS}
        return [
            SampleRecord(
                **{f: m[f] for f in _STRING_FIELDS},
                timestamp=int(m["timestamp"]),
                camera_names=tuple(m["camera_names"]),
                image_paths=tuple(m["image_paths"]),
                image_sizes=tuple((int(w), int(h)) for w, h in m["image_sizes"]),
                **{f: arrays[f][i] for f in _ARRAY_FIELDS},
            )
            for i, m in enumerate(meta["records"])
        ]
    except (OSError, ValueError, KeyError):  # a file written before a field existed: re-read
        return None


def save_ground_truth(path: Path, gt: dict[str, list[MapElement]]) -> None:
    """Write ground truth in the evaluator's GT JSON layout (atomically)."""
    _atomic_write(path, lambda tmp: save_gt_json(tmp, gt))


def load_ground_truth(path: Path) -> dict[str, list[MapElement]] | None:
    """Ground truth written by ``save_ground_truth``, or None if absent or unreadable."""
    if not path.is_file():
        return None
    try:
        return load_gt_json(path)
    except (OSError, ValueError, EvalFormatError):
        return None
