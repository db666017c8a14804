"""Pictures of map elements: BEV plots, elements projected onto camera images, camera mosaics.

All functions take elements in metres in the BEV frame (``maptr_ros.frames``: x right, y
forward) and return or draw RGB uint8 images; nothing here writes files except ``save_png``.
Map elements lie on the ground, which is about ``GROUND_Z_BEV`` below the LiDAR origin; pass
``T_ego_from_bev`` to put them exactly on the ego's ground plane instead.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from itertools import pairwise
from pathlib import Path

import cv2
import numpy as np

from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES, GROUND_Z_BEV
from maptr_ros.classes import CLASS_COLORS, CLASS_NAMES
from maptr_ros.elements import MapElement
from maptr_ros.frames import PC_RANGE, project_polyline

#: Six-camera layout: front row left to right, back row as nuScenes shows it.
MOSAIC_LAYOUT: tuple[tuple[str, ...], ...] = (
    ("CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT"),
    ("CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT"),
)
_NEAR = 0.5  # metres in front of a camera below which lines are cut


def class_color(class_id: int, scale: float = 255.0) -> tuple[int, int, int]:
    """RGB colour of a class, 0-255 integers."""
    return tuple(round(c * scale) for c in CLASS_COLORS[class_id])  # type: ignore[return-value]


def _visible(elements: Sequence[MapElement] | None, score_threshold: float) -> list[MapElement]:
    return [e for e in (elements or []) if e.score >= score_threshold and len(e.pts_bev) >= 2]


# ---------------------------------------------------------------------------------------------
# BEV


def draw_bev(
    pred: Sequence[MapElement] | None = None,
    gt: Sequence[MapElement] | None = None,
    pc_range: Sequence[float] = PC_RANGE,
    px_per_m: float = 8.0,
    score_threshold: float = 0.0,
    show_scores: bool = False,
    background: tuple[int, int, int] = (255, 255, 255),
) -> np.ndarray:
    """A BEV picture ``(H, W, 3)`` RGB uint8: y forward is up, x right is right.

    Ground truth is drawn as wide light lines under the predictions (class colours, thin),
    the ego as a small grey triangle at the origin.
    """
    x0, y0, _, x1, y1, _ = pc_range
    w, h = round((x1 - x0) * px_per_m), round((y1 - y0) * px_per_m)
    img = np.empty((h, w, 3), np.uint8)
    img[:] = background

    def to_px(pts: np.ndarray) -> np.ndarray:
        u = (pts[:, 0] - x0) * px_per_m
        v = (y1 - pts[:, 1]) * px_per_m
        return np.round(np.stack([u, v], 1) * 8).astype(np.int32)

    grid = (235, 235, 235)
    for gx in np.arange(np.ceil(x0 / 5) * 5, x1 + 1e-6, 5.0):
        u = round((gx - x0) * px_per_m)
        cv2.line(img, (u, 0), (u, h - 1), grid, 1)
    for gy in np.arange(np.ceil(y0 / 5) * 5, y1 + 1e-6, 5.0):
        v = round((y1 - gy) * px_per_m)
        cv2.line(img, (0, v), (w - 1, v), grid, 1)
    thick = max(1, round(px_per_m / 4))
    for e in _visible(gt, 0.0):
        light = tuple(int(255 - (255 - c) * 0.4) for c in class_color(e.class_id))
        cv2.polylines(img, [to_px(np.asarray(e.pts_bev))], False, light, thick * 3, cv2.LINE_AA, 3)
    for e in _visible(pred, score_threshold):
        pts = to_px(np.asarray(e.pts_bev))
        color = class_color(e.class_id)
        cv2.polylines(img, [pts], False, color, thick, cv2.LINE_AA, 3)
        for p in pts[[0, -1]] if not e.closed else pts[:1]:
            cv2.circle(img, (int(p[0]) >> 3, int(p[1]) >> 3), thick + 1, color, -1, cv2.LINE_AA)
        if show_scores:
            u, v = (int(pts[0, 0]) >> 3) + 3, (int(pts[0, 1]) >> 3) - 3
            cv2.putText(
                img, f"{e.score:.2f}", (u, v), cv2.FONT_HERSHEY_SIMPLEX, 0.3, color, 1, cv2.LINE_AA
            )
    ego = np.array([[0.0, 2.0], [-0.9, -1.0], [0.9, -1.0]])
    cv2.fillPoly(img, [to_px(ego)], (90, 90, 90), cv2.LINE_AA, 3)
    return img


def plot_bev(
    ax: object | None = None,
    pred: Sequence[MapElement] | None = None,
    gt: Sequence[MapElement] | None = None,
    pc_range: Sequence[float] = PC_RANGE,
    score_threshold: float = 0.0,
    show_scores: bool = False,
    title: str | None = None,
) -> object:
    """Plot elements on a matplotlib axes (a new figure's when ``ax`` is None); returns the axes.

    Ground truth is drawn dashed and light, predictions solid with class colours and, if asked,
    their scores.
    """
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(3.2, 6.0))
    for e in _visible(gt, 0.0):
        pts = np.asarray(e.pts_bev)
        ax.plot(pts[:, 0], pts[:, 1], "--", color=CLASS_COLORS[e.class_id], alpha=0.5, lw=2.5)
    for e in _visible(pred, score_threshold):
        pts = np.asarray(e.pts_bev)
        ax.plot(pts[:, 0], pts[:, 1], "-", color=CLASS_COLORS[e.class_id], lw=1.5)
        ax.plot(pts[[0, -1], 0], pts[[0, -1], 1], ".", color=CLASS_COLORS[e.class_id])
        if show_scores:
            ax.text(
                pts[0, 0], pts[0, 1], f"{e.score:.2f}", fontsize=6, color=CLASS_COLORS[e.class_id]
            )
    handles = [
        plt.Line2D([], [], color=c, label=n)
        for n, c in zip(CLASS_NAMES, CLASS_COLORS, strict=True)
    ]
    ax.legend(handles=handles, loc="upper right", fontsize=6)
    ax.plot([0.0], [0.0], marker="^", color="0.35", markersize=8)
    ax.set_xlim(pc_range[0], pc_range[3])
    ax.set_ylim(pc_range[1], pc_range[4])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, right)")
    ax.set_ylabel("y (m, forward)")
    if title:
        ax.set_title(title, fontsize=8)
    return ax


# ---------------------------------------------------------------------------------------------
# Cameras


def ground_points_bev(pts_bev: np.ndarray, T_ego_from_bev: np.ndarray | None = None) -> np.ndarray:
    """Lift BEV points ``(N, 2)`` to ``(N, 3)`` on the ground.

    With ``T_ego_from_bev`` the ground is the ego frame's z = 0 plane; without it, the plane
    z = ``GROUND_Z_BEV`` of the BEV frame.
    """
    pts = np.asarray(pts_bev, dtype=np.float64)[:, :2]
    if T_ego_from_bev is None:
        return np.concatenate([pts, np.full((len(pts), 1), GROUND_Z_BEV)], 1)
    r, t = T_ego_from_bev[2, :3], T_ego_from_bev[2, 3]
    z = -(r[0] * pts[:, 0] + r[1] * pts[:, 1] + t) / r[2]
    return np.concatenate([pts, z[:, None]], 1)


def _densify(pts: np.ndarray, step: float) -> np.ndarray:
    out = [pts[:1]]
    for a, b in pairwise(pts):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        out.append(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
    return np.concatenate(out)


def draw_elements_on_image(
    image: np.ndarray,
    elements: Sequence[MapElement],
    lidar2img: np.ndarray,
    T_ego_from_bev: np.ndarray | None = None,
    thickness: int = 2,
    score_threshold: float = 0.0,
    step: float = 0.5,
) -> np.ndarray:
    """A copy of ``image`` (RGB) with the elements drawn where they lie on the ground.

    Args:
        image: ``(H, W, 3)`` uint8 RGB.
        elements: map elements, BEV metres.
        lidar2img: ``(4, 4)`` BEV points to pixels of this image
            (``maptr_ros.camera.preprocess.lidar2img_matrix``).
        T_ego_from_bev: the LiDAR mounting, to put the elements on the ego's ground plane.
        thickness: line width, pixels.
        score_threshold: elements scoring below it are left out.
        step: elements are densified to this spacing (metres) so that they bend with the
            perspective and are cut cleanly at the camera's near plane.
    """
    out = np.ascontiguousarray(image).copy()
    for e in _visible(elements, score_threshold):
        pts = ground_points_bev(
            _densify(np.asarray(e.pts_bev, dtype=np.float64)[:, :2], step), T_ego_from_bev
        )
        color = class_color(e.class_id)
        for run in project_polyline(lidar2img, pts, _NEAR):
            px = np.round(np.clip(run, -1e5, 1e5) * 8).astype(np.int32)
            cv2.polylines(out, [px], False, color, thickness, cv2.LINE_AA, 3)
    return out


def camera_mosaic(
    images: Mapping[str, np.ndarray] | Sequence[np.ndarray | None],
    camera_names: Sequence[str] = CAMERA_NAMES,
    tile_width: int = 400,
    labels: bool = True,
) -> np.ndarray:
    """Six camera images in a 2 x 3 grid (front row, back row), each resized to ``tile_width``.

    ``images`` is a mapping from camera name, or a sequence in ``camera_names`` order; missing
    cameras (None or absent) are left black. Cameras of another rig than nuScenes' go in
    ``camera_names`` order, three to a row.
    """
    by_name = (
        dict(images)
        if isinstance(images, Mapping)
        else dict(zip(camera_names, images, strict=False))
    )
    first = next((im for im in by_name.values() if im is not None), None)
    aspect = first.shape[0] / first.shape[1] if first is not None else 9 / 16
    tile_h = round(tile_width * aspect)
    rows = []
    names = [*camera_names, *(n for n in by_name if n not in camera_names)]
    layout = MOSAIC_LAYOUT
    if not set(names) <= set(CAMERA_NAMES):
        width = min(3, len(names))
        padded = [*names, *[""] * (-len(names) % width)]  # "": a black tile, no label
        layout = tuple(tuple(padded[i : i + width]) for i in range(0, len(padded), width))
    for row in layout:
        tiles = []
        for name in row:
            im = by_name.get(name)
            tile = np.zeros((tile_h, tile_width, 3), np.uint8)
            if im is not None:
                tile = cv2.resize(im, (tile_width, tile_h), interpolation=cv2.INTER_AREA)
            if labels and name:
                cv2.putText(
                    tile, name, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA
                )
                cv2.putText(
                    tile,
                    name,
                    (6, 16),
                    cv2.FONT_HERSHEY_SIMPLEX,
                    0.45,
                    (255, 255, 255),
                    1,
                    cv2.LINE_AA,
                )
            tiles.append(tile)
        rows.append(np.concatenate(tiles, 1))
    return np.concatenate(rows, 0)


def side_by_side(left: np.ndarray, right: np.ndarray, gap: int = 4) -> np.ndarray:
    """Two RGB images next to each other, the right one scaled to the left one's height."""
    h = left.shape[0]
    w = round(right.shape[1] * h / right.shape[0])
    right = cv2.resize(right, (w, h), interpolation=cv2.INTER_AREA)
    spacer = np.full((h, gap, 3), 255, np.uint8)
    return np.concatenate([left, spacer, right], 1)


def pad_to_even(img: np.ndarray) -> np.ndarray:
    """Pad an RGB image to even sides (what the H.264 encoder's yuv420p wants), white."""
    h, w = img.shape[:2]
    ph, pw = h % 2, w % 2
    return np.pad(img, ((0, ph), (0, pw), (0, 0)), constant_values=255) if ph or pw else img


def save_png(path: str | Path, rgb: np.ndarray, colors: int | None = None) -> None:
    """Write an RGB image as PNG; ``colors`` quantises it to a palette (much smaller files)."""
    from PIL import Image

    img = Image.fromarray(np.ascontiguousarray(rgb))
    if colors:
        img = img.quantize(
            colors=colors, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE
        )
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    img.save(path, optimize=True)
