"""The generator's own map truth of each scene, saved beside the tables.

``<dataroot>/<version>/synth_truth/<scene name>.json`` holds, in global metres (the same
frame as the map expansion and ``ego_pose``): the dividers (layer and vertices), the
pedestrian-crossing polygons and the road-surface polygons (the union of the ``road_segment``
and ``lane`` layers). Tests compare the ground truth read back through ``nuscenes-devkit``
with it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from maptr_ros.data.synth.world import WorldTruth

TRUTH_DIR = "synth_truth"


def _poly_json(p: Polygon, offset: np.ndarray) -> dict:
    return {
        "exterior": (np.asarray(p.exterior.coords) + offset).tolist(),
        "holes": [(np.asarray(r.coords) + offset).tolist() for r in p.interiors],
    }


def _poly(d: dict) -> Polygon:
    return Polygon(d["exterior"], d["holes"])


def truth_to_json(truth: WorldTruth, offset: np.ndarray) -> dict:
    """A JSON-able dict of a world's truth moved by ``offset`` into the map frame."""
    offset = np.asarray(offset, dtype=np.float64)
    parts = list(getattr(truth.surface, "geoms", [truth.surface]))
    return {
        "dividers": [
            {"layer": layer, "coords": (np.asarray(ln.coords) + offset).tolist()}
            for layer, ln in truth.dividers
        ],
        "ped_crossings": [_poly_json(p, offset) for p in truth.ped_crossings],
        "surface": [_poly_json(p, offset) for p in parts],
    }


def save_truth(path: Path, truth: WorldTruth, offset: np.ndarray) -> None:
    """Write a scene's truth file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        json.dump(truth_to_json(truth, offset), f, separators=(",", ":"))


def truth_path(dataroot: str | Path, version: str, scene_name: str) -> Path:
    """Where a scene's truth file lies."""
    return Path(dataroot) / version / TRUTH_DIR / f"{scene_name}.json"


def load_scene_truth(dataroot: str | Path, version: str, scene_name: str) -> WorldTruth:
    """The generator's map truth of a scene, in global metres.

    Raises:
        FileNotFoundError: the dataset has no truth file for that scene.
    """
    path = truth_path(dataroot, version, scene_name)
    if not path.exists():
        msg = f"no synthetic truth for scene {scene_name!r} at {path}"
        raise FileNotFoundError(msg)
    with open(path) as f:
        d = json.load(f)
    return WorldTruth(
        dividers=[(x["layer"], LineString(x["coords"])) for x in d["dividers"]],
        ped_crossings=[_poly(x) for x in d["ped_crossings"]],
        surface=shapely.union_all([_poly(x) for x in d["surface"]]),
    )
