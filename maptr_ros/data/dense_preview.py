"""A picture of one sample's dense targets: the six cameras with the PV segmentation and depth
targets drawn on their feature cells, beside the BEV segmentation target.

``python -m maptr_ros.data.dense_preview --out docs/images/dense_targets.png`` generates a
small synthetic scene and draws one of its samples on the grids of a network config
(``tiny``, the reference's 15 x 25 features and 0.3 m BEV cells, by default);
``--dataroot`` draws a sample of an existing dataset instead.

Two camera mosaics: on the first, every cell of the PV target is tinted and outlined in its
class's colour; on the second, every feature cell with a depth target is tinted by its depth
(turbo colour map over the target's depth range: near red, through yellow and green, to far
blue; cells without a LiDAR point keep the image). The BEV target is drawn with forward up
(its row 0, the rear, at the bottom), one block per cell, with the ground-truth vectors as
thin dark lines.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from maptr_ros.camera.preprocess import resize_image
from maptr_ros.data.augment import AugmentConfig
from maptr_ros.data.dataset import MapDataset
from maptr_ros.data.dense_targets import DenseTargetConfig
from maptr_ros.data.synth.config import SynthConfig
from maptr_ros.data.synth.writer import generate_dataset
from maptr_ros.elements import MapElement
from maptr_ros.frames import PC_RANGE
from maptr_ros.model.config import get_config
from maptr_ros.visualization import camera_mosaic, class_color, save_png, side_by_side

_TILE_WIDTH = 400


def depth_colors(depth: np.ndarray, d_range: tuple[float, float]) -> np.ndarray:
    """RGB colours ``(..., 3)`` uint8 of depths (turbo: near red, far blue)."""
    lo, hi = d_range
    level = np.clip((hi - np.asarray(depth, dtype=np.float64)) / (hi - lo), 0.0, 1.0)
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_TURBO)
    return lut[np.round(level * 255).astype(int), 0, ::-1]


def _cells(strides: tuple[int, int], scale: float, r: int, c: int) -> tuple[int, ...]:
    """Pixel box ``(x0, y0, x1, y1)`` (exclusive ends) of feature cell ``(r, c)`` in a
    picture scaled by ``scale``."""
    sy, sx = strides[0] * scale, strides[1] * scale
    return round(c * sx), round(r * sy), round((c + 1) * sx), round((r + 1) * sy)


def draw_pv_target(
    image: np.ndarray, pv: np.ndarray, strides: tuple[int, int], scale: float
) -> np.ndarray:
    """``image`` ``(h, w, 3)`` RGB (as the network sees it, before padding) scaled by
    ``scale``, with the cells of its PV target ``(C, Hf, Wf)`` tinted and outlined in their
    class's colour (later classes over earlier ones)."""
    h, w = image.shape[:2]
    out = resize_image(image, (round(w * scale), round(h * scale))).astype(np.float64)
    boxes = []
    for k in range(pv.shape[0]):
        color = np.array(class_color(k), dtype=np.float64)
        for r, c in zip(*np.nonzero(pv[k]), strict=True):
            x0, y0, x1, y1 = _cells(strides, scale, r, c)
            out[y0:y1, x0:x1] = 0.5 * out[y0:y1, x0:x1] + 0.5 * color
            boxes.append(((x0, y0), (x1 - 1, y1 - 1), class_color(k)))
    out = np.clip(out, 0, 255).astype(np.uint8)
    for p0, p1, color in boxes:
        cv2.rectangle(out, p0, p1, color, 1)
    return out


def draw_depth_target(
    image: np.ndarray,
    depth: np.ndarray,
    strides: tuple[int, int],
    d_range: tuple[float, float],
    scale: float,
) -> np.ndarray:
    """``image`` scaled by ``scale`` with every cell of its depth target ``(Hf, Wf)`` that
    holds a depth tinted by it (``depth_colors``); cells without a point keep the image."""
    h, w = image.shape[:2]
    out = resize_image(image, (round(w * scale), round(h * scale))).astype(np.float64)
    colors = depth_colors(depth, d_range)
    for r, c in zip(*np.nonzero(depth), strict=True):
        x0, y0, x1, y1 = _cells(strides, scale, r, c)
        out[y0:y1, x0:x1] = 0.35 * out[y0:y1, x0:x1] + 0.65 * colors[r, c]
    return np.clip(out, 0, 255).astype(np.uint8)


def _title(
    picture: np.ndarray, text: str, d_range: tuple[float, float] | None = None
) -> np.ndarray:
    """``picture`` under a white title bar; with ``d_range``, a depth colour bar in it."""
    bar = np.full((22, picture.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    if d_range is not None:
        x0, width = picture.shape[1] - 330, 240
        ramp = depth_colors(np.linspace(*d_range, width), d_range)
        bar[5:17, x0 : x0 + width] = ramp[None]
        for value, x in ((d_range[0], x0 - 34), (d_range[1], x0 + width + 6)):
            cv2.putText(
                bar, f"{value:g} m", (x, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, 16
            )
    return np.concatenate([bar, picture], 0)


def draw_bev_target(
    seg: np.ndarray,
    elements: Sequence[MapElement] = (),
    pc_range: Sequence[float] = PC_RANGE,
    px_per_cell: int = 8,
) -> np.ndarray:
    """The BEV target ``(C, bev_h, bev_w)`` as an RGB picture, forward up, ``px_per_cell``
    pixels per cell, with ``elements`` (BEV metres) drawn over it as thin dark lines."""
    n_cls, bev_h, bev_w = seg.shape
    img = np.full((bev_h, bev_w, 3), 255, np.uint8)
    for k in range(n_cls):
        img[seg[k] > 0] = class_color(k)
    img = np.repeat(np.repeat(img[::-1], px_per_cell, 0), px_per_cell, 1)  # row 0 at the bottom
    x0, y0, _, x1, y1, _ = pc_range
    fx, fy = bev_w * px_per_cell / (x1 - x0), bev_h * px_per_cell / (y1 - y0)
    for e in elements:
        pts = np.asarray(e.pts_bev, dtype=np.float64)[:, :2]
        px = np.stack([(pts[:, 0] - x0) * fx, (y1 - pts[:, 1]) * fy], 1)
        cv2.polylines(img, [np.round(px * 8).astype(np.int32)], False, (40, 40, 40), 1, 16, 3)
    ego = np.array([[0.0, 2.0], [-0.9, -1.0], [0.9, -1.0]])
    ego_px = np.stack([(ego[:, 0] - x0) * fx, (y1 - ego[:, 1]) * fy], 1)
    cv2.fillPoly(img, [np.round(ego_px * 8).astype(np.int32)], (90, 90, 90), cv2.LINE_AA, 3)
    return img


def render_dense_targets(dataset: MapDataset, index: int) -> np.ndarray:
    """The picture (module docstring) of sample ``index`` of a dataset built with
    ``dense_targets``."""
    config = dataset.dense_targets
    if config is None:
        msg = "the dataset was built without dense_targets"
        raise ValueError(msg)
    sample = dataset[index]
    rec = dataset.records[index]
    (hf, wf), (h_in, w_in) = config.feature_size, config.input_size
    strides = (h_in // hf, w_in // wf)
    pv_tiles, depth_tiles = [], []
    for cam, path in enumerate(rec.image_paths):
        full = rec.image_sizes[cam]
        size = dataset.network_size(full)
        image = dataset.cache.load(path, size, source_size=full)  # as the dataset reads it
        scale = _TILE_WIDTH / image.shape[1]
        if "gt_pv_seg" in sample:
            pv_tiles.append(
                draw_pv_target(image, sample["gt_pv_seg"][cam].numpy(), strides, scale)
            )
        if "gt_depth" in sample:
            depth = sample["gt_depth"][cam].numpy()
            depth_tiles.append(draw_depth_target(image, depth, strides, config.depth_range, scale))
    parts = []
    if pv_tiles:
        mosaic = camera_mosaic(pv_tiles, rec.camera_names, _TILE_WIDTH)
        parts.append(_title(mosaic, "PV segmentation target (feature cells, by class)"))
    if depth_tiles:
        mosaic = camera_mosaic(depth_tiles, rec.camera_names, _TILE_WIDTH)
        parts.append(
            _title(mosaic, "depth target (nearest LiDAR point per cell)", config.depth_range)
        )
    cameras = np.concatenate(parts, 0) if parts else None
    if "gt_bev_seg" not in sample:
        if cameras is None:
            msg = "the dataset's dense_targets ask for no target"
            raise ValueError(msg)
        return cameras
    bev_h = config.bev_size[0]
    height = cameras.shape[0] if cameras is not None else 4 * bev_h
    seg = sample["gt_bev_seg"].numpy()
    bev = draw_bev_target(seg, sample["gt_elements"], dataset.pc_range, max(1, height // bev_h))
    bev = _title(bev, "BEV target")
    return bev if cameras is None else side_by_side(cameras, bev)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m maptr_ros.data.dense_preview",
        description="Draw one sample's dense targets (PV segmentation, depth, BEV "
        "segmentation) over its cameras.",
    )
    parser.add_argument("--out", required=True, help="PNG to write")
    parser.add_argument("--config", default="tiny", help="network config whose grids to use")
    parser.add_argument("--dataroot", help="an existing dataset (default: generate one scene)")
    parser.add_argument("--version", default="v1.0-synth", help="table folder of --dataroot")
    parser.add_argument("--index", type=int, default=1, help="which sample")
    parser.add_argument("--seed", type=int, default=1, help="seed of the generated scene")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Write the picture; returns the exit status."""
    args = _parser().parse_args(argv)
    net = get_config(args.config)
    with tempfile.TemporaryDirectory() as tmp:
        root = args.dataroot
        if root is None:
            synth = SynthConfig(scenes=1, seed=args.seed, scene_seconds=2.0, night_fraction=0.0)
            root = generate_dataset(Path(tmp) / "synth", synth, progress=False)
        dataset = MapDataset(
            root,
            args.version,
            image_size=net.image_size,
            resize_filter=net.resize_filter,
            camera_names=net.camera_names,
            pc_range=net.pc_range,
            augment=AugmentConfig(photometric=False, gridmask=False),
            use_cache=False,
            dense_targets=DenseTargetConfig.for_network(net),
        )
        save_png(args.out, render_dense_targets(dataset, args.index), colors=128)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
