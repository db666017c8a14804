"""Preview pictures of a nuScenes-format dataset: the ground truth drawn over the cameras.

For a few samples, the six camera images with the ground-truth elements (as the training
reads them, through ``nuscenes-devkit`` and the reference's GT rules) projected onto the
ground, next to a BEV plot of the same elements. If geometry and labels agree, every
painted line and kerb in the pictures carries its coloured vector.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES
from maptr_ros.camera.preprocess import lidar2img_matrix
from maptr_ros.data.nuscenes import ALL_SPLIT, NuScenesReader
from maptr_ros.visualization import (
    camera_mosaic,
    draw_bev,
    draw_elements_on_image,
    save_png,
    side_by_side,
)


def preview_indices(reader: NuScenesReader, count: int) -> list[int]:
    """``count`` samples spread over the dataset, from different scenes where possible."""
    n = len(reader)
    if n == 0 or count <= 0:
        return []
    by_scene: dict[str, list[int]] = {}
    for i, rec in enumerate(reader):
        by_scene.setdefault(rec.scene_name, []).append(i)
    scenes = list(by_scene.values())
    out = []
    for k in range(count):
        idx = scenes[k % len(scenes)]
        frac = (k // len(scenes) + 0.5 + 0.3 * k) % 1.0
        out.append(idx[min(len(idx) - 1, int(frac * len(idx)))])
    return sorted(set(out))


def render_preview(reader: NuScenesReader, index: int, tile_width: int = 320) -> np.ndarray:
    """The preview picture of one sample: camera mosaic with GT, and the BEV plot, RGB."""
    rec = reader[index]
    gt = reader.map_elements(rec)
    images = {}
    for i, name in enumerate(rec.camera_names):
        img = cv2.imread(rec.image_paths[i], cv2.IMREAD_COLOR)[..., ::-1]
        scale = tile_width * 2 / img.shape[1]  # draw at twice the tile size, then shrink
        small = cv2.resize(
            img,
            (round(img.shape[1] * scale), round(img.shape[0] * scale)),
            interpolation=cv2.INTER_AREA,
        )
        lidar2img = lidar2img_matrix(
            rec.intrinsics[i],
            rec.T_camera_from_bev[i],
            rec.image_sizes[i],
            (small.shape[1], small.shape[0]),
        )
        images[name] = draw_elements_on_image(
            small, gt, lidar2img, rec.T_ego_from_bev, thickness=2
        )
    mosaic = camera_mosaic(images, rec.camera_names, tile_width)
    bev = draw_bev(pred=gt, px_per_m=mosaic.shape[0] / 60.0)
    return side_by_side(mosaic, bev)


def write_previews(
    dataroot: str | Path,
    version: str,
    out_dir: str | Path,
    count: int = 3,
    tile_width: int = 320,
    colors: int | None = 160,
    camera_names: Sequence[str] = CAMERA_NAMES,
) -> list[Path]:
    """Write ``count`` preview PNGs of the cameras ``camera_names`` (a rig's, for a dataset of
    ``maptr-synth --rig``) to ``out_dir``; returns their paths."""
    reader = NuScenesReader(dataroot, version, ALL_SPLIT, camera_names)
    out_dir = Path(out_dir)
    paths = []
    for k, i in enumerate(preview_indices(reader, count)):
        path = out_dir / f"synth_preview_{k}.png"
        save_png(path, render_preview(reader, i, tile_width), colors=colors)
        paths.append(path)
    return paths
