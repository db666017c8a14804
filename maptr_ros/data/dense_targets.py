"""Dense training targets of MapTRv2's auxiliary losses: BEV and perspective-view segmentation of
the map classes, and depth from LiDAR points. Pure numpy and OpenCV.

Grids (every size ``(rows, columns)``, as ``maptr_ros.model.config`` writes ``input_size`` and
``feature_size``):

* BEV: ``bev_h x bev_w`` cells over the perception range, the network's BEV grid
  (``maptr_ros.model.gkt.bev_cell_centres``): row ``r`` covers BEV y in ``[y_min + r * dy,
  y_min + (r + 1) * dy)`` (row 0 at the rear), column ``c`` covers x in ``[x_min + c * dx, ...)``
  (column 0 on the left), flat cell index ``q = r * bev_w + c``. Pictures of it must be flipped
  upside down to show forward as up.
* Image features: ``Hf x Wf`` cells per camera over the padded network input of ``H x W``
  pixels, stride ``H / Hf`` x ``W / Wf`` (32, or 16 for ``small``): pixel ``(u, v)`` (integer
  pixel centres, as ``lidar2img`` gives them) lies in cell ``(round(v) // stride_h,
  round(u) // stride_w)``. ``valid_size`` is the part of the input holding the scaled image
  (the rest is zero padding at the bottom and right).

``lidar2img`` ``(N_cam, 4, 4)`` maps BEV points to pixels of the padded input
(``maptr_ros.frames``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from maptr_ros.camera.nuscenes_rig import GROUND_Z_BEV
from maptr_ros.classes import NUM_CLASSES
from maptr_ros.data.map_gt import ground_points
from maptr_ros.elements import MapElement
from maptr_ros.frames import PC_RANGE, project_polyline
from maptr_ros.geometry import polyline_length, resample_polyline
from maptr_ros.model.aux_heads import DEPTH_BINS

#: Width of the BEV segmentation lines, metres (MapTRv2 means 3 cells of 0.3 m; OpenCV draws
#: its ``thickness=3`` 5 cells wide, see ``_cv2_thickness``).
BEV_LINE_WIDTH_M: float = 1.0
#: Spacing of the points a PV target element is resampled to before projection, metres.
PV_SPACING_M: float = 0.5
#: Points closer to a camera than this (depth along its axis, metres) are cut off.
NEAR_DEPTH_M: float = 0.1
#: Depth range of the depth targets, metres (MapTRv2's ``dbound``: 1 <= d < 35 m).
DEPTH_RANGE_M: tuple[float, float] = (DEPTH_BINS[0], DEPTH_BINS[1])
_SHIFT = 3  # sub-pixel bits of the cv2 drawing calls
_FIX = float(1 << _SHIFT)
_LIMIT = 1e5  # pixel coordinates are clipped to +-this before fixed-point conversion


def bev_line_width(bev_h: int, bev_w: int, pc_range: Sequence[float] = PC_RANGE) -> int:
    """The odd number of BEV cells closest to ``BEV_LINE_WIDTH_M`` (1 m) across, at least 1:
    3 on MapTRv2's 0.3 m cells, 1 on nano's 0.75 m and small's 1.5 m cells."""
    cell = min((pc_range[4] - pc_range[1]) / bev_h, (pc_range[3] - pc_range[0]) / bev_w)
    return max(1, 2 * round((BEV_LINE_WIDTH_M / cell - 1.0) / 2.0) + 1)


def _cv2_thickness(width: int) -> int:
    """The ``cv2`` thickness that draws lines ``width`` pixels across (odd widths).

    OpenCV draws a thickness ``t >= 2`` as ``2 * ceil(t / 2) + 1`` pixels across an
    axis-parallel line (2 -> 3, 3 -> 5, 4 -> 5), so MapTRv2's ``thickness=3`` on 0.3 m cells
    draws lines 5 cells (1.5 m) wide, not 0.9 m.
    """
    if width < 1 or width % 2 == 0:
        msg = f"line width must be an odd number of pixels, got {width}"
        raise ValueError(msg)
    return 1 if width == 1 else width - 1


def _draw(canvas: np.ndarray, pts_px: np.ndarray, width: int) -> None:
    """Draw a polyline of continuous pixel coordinates ``(K, 2)`` (integers are pixel centres)
    with value 1, ``width`` pixels across (odd), sub-pixel exact, clipped to the canvas.

    One pixel wide, it is OpenCV's 8-connected line: in each row (or column, along the
    line's steeper axis) the pixel whose centre is nearest to the line.
    """
    px = np.round(np.clip(pts_px, -_LIMIT, _LIMIT) * _FIX).astype(np.int32)
    cv2.polylines(canvas, [px], False, 1, _cv2_thickness(width), cv2.LINE_8, _SHIFT)


def bev_segmentation(
    elements: Sequence[MapElement],
    bev_h: int,
    bev_w: int,
    pc_range: Sequence[float] = PC_RANGE,
    width_px: int | None = None,
    num_classes: int = NUM_CLASSES,
) -> np.ndarray:
    """The BEV segmentation target ``(num_classes, bev_h, bev_w)`` uint8, 1 on map elements.

    Each element is drawn into its class's channel as a polyline through its raw vertices
    (BEV metres): open elements as lines, closed ones (crossings, closed boundaries) as their
    outline, as MapTRv2 rasterises its rings; nothing is filled. Rows run along y with row 0
    at the rear (``y_min``), columns along x from the left, as the network's BEV grid (module
    docstring); parts outside the range are clipped.

    Args:
        elements: ground-truth elements, metres, BEV frame.
        bev_h, bev_w: the BEV grid (the network's ``bev_h``, ``bev_w``).
        pc_range: the perception range the grid covers.
        width_px: line width in cells, odd; None: the odd width closest to 1 m
            (``bev_line_width``: 3 cells of 0.3 m, 1 of nano's 0.75 m). MapTRv2 asks OpenCV
            for thickness 3 on 0.3 m cells, which draws 5 cells, 1.5 m (``_cv2_thickness``).
        num_classes: channels (class ids index them).
    """
    out = np.zeros((num_classes, bev_h, bev_w), dtype=np.uint8)
    width = width_px or bev_line_width(bev_h, bev_w, pc_range)
    lo = np.array(pc_range[:2], dtype=np.float64)
    cell = (np.array(pc_range[3:5], dtype=np.float64) - lo) / (bev_w, bev_h)
    for e in elements:
        pts = np.asarray(e.pts_bev, dtype=np.float64)[:, :2]
        if len(pts) < 2:
            continue
        canvas = out[e.class_id]  # a view: cv2 draws into the channel
        _draw(canvas, (pts - lo) / cell - 0.5, width)  # (col, row), centres integer
    return out


def _on_ground(
    pts: np.ndarray, ground_z: float | None, T_global_from_bev: np.ndarray | None
) -> np.ndarray:
    """Element points ``(K, 2)`` lifted to ``(K, 3)`` on the ground (see ``pv_segmentation``)."""
    if T_global_from_bev is not None:
        if ground_z is not None:
            msg = "give the ground as ground_z or as T_global_from_bev, not both"
            raise ValueError(msg)
        return ground_points(pts, T_global_from_bev)
    z = GROUND_Z_BEV if ground_z is None else ground_z
    return np.concatenate([pts, np.full((len(pts), 1), z)], axis=1)


def _feature_strides(
    feature_size: tuple[int, int], input_size: tuple[int, int]
) -> tuple[int, int]:
    """``(stride_h, stride_w)`` pixels per feature cell; the sizes must divide."""
    (hf, wf), (h, w) = feature_size, input_size
    if hf <= 0 or wf <= 0 or h % hf or w % wf:
        msg = (
            f"input_size {tuple(input_size)} is not a whole multiple of feature_size "
            f"{tuple(feature_size)}"
        )
        raise ValueError(msg)
    return h // hf, w // wf


def _valid_sizes(
    valid_size: tuple[int, int] | Sequence[tuple[int, int]] | None,
    input_size: tuple[int, int],
    num_cameras: int,
) -> np.ndarray:
    """``(N_cam, 2)`` image pixels ``(h, w)`` per camera: one size for all, one per camera, or
    None for the whole input."""
    sizes = np.asarray(input_size if valid_size is None else valid_size, dtype=np.int64)
    return np.broadcast_to(sizes.reshape(-1, 2), (num_cameras, 2))


def pv_segmentation(
    elements: Sequence[MapElement],
    lidar2img: np.ndarray,
    feature_size: tuple[int, int],
    input_size: tuple[int, int],
    valid_size: tuple[int, int] | Sequence[tuple[int, int]] | None = None,
    ground_z: float | None = None,
    T_global_from_bev: np.ndarray | None = None,
    num_classes: int = NUM_CLASSES,
) -> np.ndarray:
    """The perspective-view segmentation target ``(N_cam, num_classes, Hf, Wf)`` uint8.

    Each element is resampled along its length every ``PV_SPACING_M`` (MapTRv2: 200 points
    per element), put on the ground, projected into every camera, cut at ``NEAR_DEPTH_M``
    in front of it (MapTRv2 drops points with depth <= 0 and joins the rest, which can draw
    chords across the image; here each part in front of the camera is drawn on its own,
    ending on the near plane), and drawn one cell thick at feature resolution.

    The ground: with ``T_global_from_bev`` (the sample's LiDAR pose) the elements, which are
    extracted in the levelled LiDAR frame, are put on the global plane z = 0
    (``maptr_ros.data.map_gt.ground_points``): where ``maptr-synth`` renders the ground and
    where nuScenes ego poses put the road, following the LiDAR's tilt. Without it they lie
    on the plane z = ``ground_z`` of the BEV frame (None: ``GROUND_Z_BEV``, -1.84 m, the
    ``LIDAR_TOP`` mounting height of nuScenes and of ``maptr-synth``; MapTRv2 uses -1.6 m).

    Args:
        elements: ground-truth elements, metres, BEV (levelled LiDAR) frame.
        lidar2img: ``(N_cam, 4, 4)`` BEV points to pixels of the padded input.
        feature_size: ``(Hf, Wf)`` image feature cells (the network's ``feature_size``).
        input_size: ``(H, W)`` padded input pixels (the network's ``input_size``).
        valid_size: ``(h, w)`` pixels of the input that hold the image, for every camera or
            one per camera (None: all); feature cells wholly in the padding stay 0.
        ground_z: the ground's height in the BEV frame, metres (only without a pose).
        T_global_from_bev: ``(4, 4)`` the sample's LiDAR pose, for the exact ground.
        num_classes: channels (class ids index them).
    """
    lidar2img = np.asarray(lidar2img, dtype=np.float64).reshape(-1, 4, 4)
    strides = _feature_strides(feature_size, input_size)
    out = np.zeros((len(lidar2img), num_classes, *feature_size), dtype=np.uint8)
    lines = [np.asarray(e.pts_bev, dtype=np.float64)[:, :2] for e in elements]
    keep = [i for i, pts in enumerate(lines) if len(pts) >= 2]
    if not keep:
        return out
    dense = [
        resample_polyline(
            lines[i], max(2, int(np.ceil(polyline_length(lines[i]) / PV_SPACING_M)) + 1)
        )
        for i in keep
    ]
    lifted = _on_ground(np.concatenate(dense), ground_z, T_global_from_bev)  # one lift for all
    parts = np.split(lifted, np.cumsum([len(d) for d in dense])[:-1])
    # Pixel (u, v) lies in cell floor((u + 0.5) / s): in cell units, cell centres integer.
    to_cell = 1.0 / np.array([strides[1], strides[0]], dtype=np.float64)
    for cam, proj in enumerate(lidar2img):
        for i, pts3 in zip(keep, parts, strict=True):
            for run in project_polyline(proj, pts3, NEAR_DEPTH_M):
                _draw(out[cam, elements[i].class_id], (run + 0.5) * to_cell - 0.5, 1)
    sizes = _valid_sizes(valid_size, input_size, len(lidar2img))
    for cam, (h, w) in enumerate(sizes):  # cells wholly in the padding show nothing
        out[cam, :, -(-h // strides[0]) :] = 0
        out[cam, :, :, -(-w // strides[1]) :] = 0
    return out


def depth_targets(
    points_bev: np.ndarray,
    lidar2img: np.ndarray,
    feature_size: tuple[int, int],
    input_size: tuple[int, int],
    valid_size: tuple[int, int] | Sequence[tuple[int, int]] | None = None,
    d_min: float = DEPTH_RANGE_M[0],
    d_max: float = DEPTH_RANGE_M[1],
) -> np.ndarray:
    """The depth target ``(N_cam, Hf, Wf)`` float32, metres along each camera's axis, 0 where
    no point falls.

    As MapTRv2 builds it: every point is projected into every camera, kept where its depth
    ``d`` satisfies ``d_min <= d < d_max`` and its pixel (rounded) lies in the image
    (``valid_size``; the padding shows nothing), and each feature cell takes the smallest
    depth among its points (the nearest surface; MapTRv2 takes the nearest point per pixel,
    then the smallest non-zero depth per stride x stride block, which is the same).

    Args:
        points_bev: ``(P, 3)`` LiDAR points in the BEV (LiDAR) frame, metres.
        lidar2img: ``(N_cam, 4, 4)`` BEV points to pixels of the padded input.
        feature_size: ``(Hf, Wf)`` image feature cells.
        input_size: ``(H, W)`` padded input pixels.
        valid_size: ``(h, w)`` pixels of the input that hold the image, for every camera or
            one per camera (None: all).
        d_min, d_max: the depth range kept, metres (MapTRv2: 1 and 35).
    """
    lidar2img = np.asarray(lidar2img, dtype=np.float64).reshape(-1, 4, 4)
    n_cam = len(lidar2img)
    strides = _feature_strides(feature_size, input_size)
    hf, wf = feature_size
    sizes = _valid_sizes(valid_size, input_size, n_cam)
    pts = np.asarray(points_bev, dtype=np.float64).reshape(-1, 3)
    rot = lidar2img[:, :3, :3].transpose(2, 0, 1).reshape(3, n_cam * 3)
    p = (pts @ rot).reshape(len(pts), n_cam, 3) + lidar2img[:, :3, 3]  # (P, N_cam, 3)
    depth = p[..., 2]
    ok = (depth >= d_min) & (depth < d_max)
    pt, cam = np.nonzero(ok)
    d = depth[pt, cam]
    u = np.round(p[pt, cam, 0] / d).astype(np.int64)
    v = np.round(p[pt, cam, 1] / d).astype(np.int64)
    inside = (u >= 0) & (u < sizes[cam, 1]) & (v >= 0) & (v < sizes[cam, 0])
    cam, u, v, d = cam[inside], u[inside], v[inside], d[inside]
    cell = (cam * hf + v // strides[0]) * wf + u // strides[1]
    flat = np.full(n_cam * hf * wf, np.inf)
    np.minimum.at(flat, cell, d)
    flat[np.isinf(flat)] = 0.0
    return flat.reshape(n_cam, hf, wf).astype(np.float32)


class NetworkGrids(Protocol):
    """What ``DenseTargetConfig.for_network`` reads of a network config
    (``maptr_ros.model.config.MapTRConfig`` has it)."""

    @property
    def bev_h(self) -> int: ...
    @property
    def bev_w(self) -> int: ...
    @property
    def feature_size(self) -> tuple[int, int]: ...
    @property
    def input_size(self) -> tuple[int, int]: ...


@dataclass(frozen=True)
class DenseTargetConfig:
    """Which dense targets ``MapDataset`` adds to its samples, and on which grids.

    Attributes:
        bev_size: ``(bev_h, bev_w)`` the network's BEV grid.
        feature_size: ``(Hf, Wf)`` the network's image feature map.
        input_size: ``(H, W)`` the network's padded input (the dataset's images must pad to it).
        bev_seg: add ``gt_bev_seg`` (``bev_segmentation``).
        pv_seg: add ``gt_pv_seg`` (``pv_segmentation``).
        depth: add ``gt_depth`` (``depth_targets``, from the sample's ``LIDAR_TOP`` points).
        bev_width_px: BEV line width in cells, odd (None: the odd width closest to 1 m).
        depth_range: ``(d_min, d_max)`` metres.
    """

    bev_size: tuple[int, int]
    feature_size: tuple[int, int]
    input_size: tuple[int, int]
    bev_seg: bool = True
    pv_seg: bool = True
    depth: bool = True
    bev_width_px: int | None = None
    depth_range: tuple[float, float] = DEPTH_RANGE_M

    @classmethod
    def for_network(
        cls,
        config: NetworkGrids,
        bev_seg: bool = True,
        pv_seg: bool = True,
        depth: bool = True,
        bev_width_px: int | None = None,
        depth_range: tuple[float, float] = DEPTH_RANGE_M,
    ) -> DenseTargetConfig:
        """The targets on a network config's grids (``bev_h``, ``bev_w``, ``feature_size``,
        ``input_size``); the other arguments as the attributes."""
        return cls(
            bev_size=(config.bev_h, config.bev_w),
            feature_size=tuple(config.feature_size),
            input_size=tuple(config.input_size),
            bev_seg=bev_seg,
            pv_seg=pv_seg,
            depth=depth,
            bev_width_px=bev_width_px,
            depth_range=depth_range,
        )


def sample_targets(
    config: DenseTargetConfig,
    elements: Sequence[MapElement],
    lidar2img: np.ndarray,
    camera_mask: np.ndarray,
    valid_sizes: Sequence[tuple[int, int]],
    T_global_from_bev: np.ndarray,
    points_bev: np.ndarray | None = None,
    pc_range: Sequence[float] = PC_RANGE,
) -> dict[str, np.ndarray]:
    """The dense targets of one sample that ``config`` asks for.

    Args:
        config: which targets, on which grids.
        elements: the sample's ground truth, metres, BEV frame.
        lidar2img: ``(N_cam, 4, 4)`` the true projections of the sample's images.
        camera_mask: ``(N_cam,)`` bool; the targets of cameras marked False are zero.
        valid_sizes: ``(h, w)`` per camera, the image's pixels in the padded input.
        T_global_from_bev: ``(4, 4)`` the LiDAR pose (puts the PV elements on the ground).
        points_bev: ``(P, 3)`` LiDAR points, BEV frame (needed for ``config.depth``).
        pc_range: the perception range of the BEV grid.

    Returns:
        ``gt_bev_seg`` ``(C, bev_h, bev_w)`` uint8, ``gt_pv_seg`` ``(N_cam, C, Hf, Wf)`` uint8
        and ``gt_depth`` ``(N_cam, Hf, Wf)`` float32 metres, as asked for.
    """
    out: dict[str, np.ndarray] = {}
    if config.bev_seg:
        out["gt_bev_seg"] = bev_segmentation(
            elements, *config.bev_size, pc_range, config.bev_width_px
        )
    hidden = ~np.asarray(camera_mask, dtype=bool)
    if config.pv_seg:
        pv = pv_segmentation(
            elements,
            lidar2img,
            config.feature_size,
            config.input_size,
            valid_sizes,
            T_global_from_bev=T_global_from_bev,
        )
        pv[hidden] = 0
        out["gt_pv_seg"] = pv
    if config.depth:
        if points_bev is None:
            msg = "depth targets need the sample's LiDAR points"
            raise ValueError(msg)
        depth = depth_targets(
            points_bev,
            lidar2img,
            config.feature_size,
            config.input_size,
            valid_sizes,
            *config.depth_range,
        )
        depth[hidden] = 0.0
        out["gt_depth"] = depth
    return out
