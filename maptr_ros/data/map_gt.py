"""Ground-truth map elements from the nuScenes map expansion, as the reference extracts them.

For one sample, a patch of the map the size of the perception range (60 m along the BEV y axis,
30 m along x), centred on the LiDAR origin and turned by the LiDAR's yaw, is cut out and
brought into the BEV frame (``maptr_ros.frames``). Then, per class:

* ``divider``: the ``road_divider`` and ``lane_divider`` lines inside the patch; multi-lines
  are split into their parts.
* ``ped_crossing``: the union of the ``ped_crossing`` polygons; every exterior ring is made
  clockwise and every hole counter-clockwise, then clipped with a box 0.2 m larger than the
  range (so rings stay closed) and merged with ``linemerge``.
* ``boundary``: the rings of the union of the ``road_segment`` and ``lane`` polygons, oriented
  the same way, clipped with a box 0.2 m smaller than the range (the parts along the patch
  edge drop out, leaving open polylines) and merged with ``linemerge``; and the lines of the
  ``boundary_line`` layer (road borders and curbs of a Lanelet2 map, which are lines, not
  polygon outlines; not a nuScenes layer, empty there), each clipped with the same box and
  merged the same way.

Only the yaw of the LiDAR pose is used, as in the reference; roll and pitch are ignored, so
the elements lie in a levelled copy of the BEV frame. The projections (``lidar2img``) use the
full LiDAR frame, which on the nuScenes rig is tilted by about 1 degree: to draw elements on
the images, lift them onto the ground with ``ground_points``. Geometries are read once per map
(``MapLayers``) and queried with an STR tree.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import LinearRing, LineString, MultiLineString, Polygon, box

from maptr_ros.classes import MapClass
from maptr_ros.data.errors import DatasetFileError
from maptr_ros.elements import MapElement
from maptr_ros.frames import PC_RANGE
from maptr_ros.geometry import is_closed

DIVIDER_LAYERS: tuple[str, ...] = ("road_divider", "lane_divider")
PED_CROSSING_LAYERS: tuple[str, ...] = ("ped_crossing",)
BOUNDARY_LAYERS: tuple[str, ...] = ("road_segment", "lane")
#: Boundaries that are lines as they are (``maptr_ros.data.lanelet2_gt``), not in nuScenes.
BOUNDARY_LINE_LAYERS: tuple[str, ...] = ("boundary_line",)
#: How much the ped-crossing clip box grows and the boundary clip box shrinks, metres.
CLIP_MARGIN: float = 0.2


@dataclass(frozen=True)
class LayerGeometry:
    """The geometries of one map layer in the global map frame, with a spatial index."""

    geoms: np.ndarray  # (K,) shapely geometries, in record order
    tree: shapely.STRtree = field(repr=False)

    @classmethod
    def from_geoms(cls, geoms: Sequence[shapely.Geometry]) -> LayerGeometry:
        """Index a list of geometries."""
        arr = np.empty(len(geoms), dtype=object)
        arr[:] = list(geoms)
        return cls(arr, shapely.STRtree(arr))

    def query(self, patch: Polygon) -> np.ndarray:
        """The geometries that intersect ``patch``, in record order."""
        idx = np.sort(self.tree.query(patch, predicate="intersects"))
        return self.geoms[idx]


@dataclass(frozen=True)
class MapLayers:
    """The layers of one map location that the ground truth is made of."""

    location: str
    layers: dict[str, LayerGeometry]

    @classmethod
    def from_map_api(cls, map_api: object) -> MapLayers:
        """Read the layers from a ``nuscenes.map_expansion.map_api.NuScenesMap``.

        Lines without nodes and invalid polygons are skipped, as in the reference.
        """
        layers: dict[str, LayerGeometry] = {}
        for name in (*DIVIDER_LAYERS, *BOUNDARY_LINE_LAYERS):
            records = getattr(map_api, name, [])  # the devkit's maps have no boundary_line
            lines = [map_api.extract_line(rec["line_token"]) for rec in records]
            layers[name] = LayerGeometry.from_geoms([g for g in lines if not g.is_empty])
        for name in (*PED_CROSSING_LAYERS, *BOUNDARY_LAYERS):
            polys = [
                map_api.extract_polygon(rec["polygon_token"]) for rec in getattr(map_api, name)
            ]
            layers[name] = LayerGeometry.from_geoms([g for g in polys if g.is_valid])
        return cls(str(map_api.map_name), layers)

    @classmethod
    def load(cls, dataroot: str | Path, location: str) -> MapLayers:
        """Load ``<dataroot>/maps/expansion/<location>.json``.

        The official locations are read with ``nuscenes-devkit``'s ``NuScenesMap``; the devkit
        refuses other names, so those are read by ``JsonMap`` (same file layout).
        """
        from nuscenes.map_expansion.map_api import NuScenesMap, locations

        path = Path(dataroot) / "maps" / "expansion" / f"{location}.json"
        if not path.is_file():
            msg = f"map expansion file not found: {path}"
            raise DatasetFileError(msg)
        if location in locations:
            return cls.from_map_api(NuScenesMap(dataroot=str(dataroot), map_name=location))
        return cls.from_map_api(JsonMap(path))


class JsonMap:
    """A minimal reader of a map expansion JSON file for map names the devkit does not know.

    Offers the part of ``NuScenesMap``'s interface ``MapLayers.from_map_api`` uses: the layer
    record lists, ``extract_line`` and ``extract_polygon``.
    """

    def __init__(self, path: str | Path) -> None:
        with Path(path).open() as f:
            obj = json.load(f)
        self.map_name = Path(path).stem
        self._xy = {n["token"]: (n["x"], n["y"]) for n in obj["node"]}
        self._lines = {r["token"]: r for r in obj["line"]}
        self._polygons = {r["token"]: r for r in obj["polygon"]}
        layers = (*DIVIDER_LAYERS, *PED_CROSSING_LAYERS, *BOUNDARY_LAYERS, *BOUNDARY_LINE_LAYERS)
        for name in layers:
            setattr(self, name, obj.get(name, []))

    def extract_line(self, line_token: str) -> LineString:
        """The line of a ``line`` record, global map frame (empty below two nodes)."""
        pts = [self._xy[t] for t in self._lines[line_token]["node_tokens"]]
        return LineString(pts) if len(pts) >= 2 else LineString()

    def extract_polygon(self, polygon_token: str) -> Polygon:
        """The polygon (with its holes) of a ``polygon`` record, global map frame."""
        rec = self._polygons[polygon_token]
        holes = [[self._xy[t] for t in h["node_tokens"]] for h in rec["holes"]]
        shell = [self._xy[t] for t in rec["exterior_node_tokens"]]
        return Polygon(shell, [h for h in holes if h])


def bev_yaw(T_global_from_bev: np.ndarray) -> float:
    """Yaw (radians) of the BEV frame's x axis in the global frame."""
    return float(np.arctan2(T_global_from_bev[1, 0], T_global_from_bev[0, 0]))


def ground_points(
    pts_bev: np.ndarray, T_global_from_bev: np.ndarray, ground_z: float = 0.0
) -> np.ndarray:
    """Element vertices ``(N, 2)`` lifted onto the ground, as points ``(N, 3)`` of the BEV frame.

    The vertices are taken in the levelled frame the ground truth is extracted in (LiDAR
    origin and yaw), placed on the global plane ``z = ground_z`` (nuScenes ego poses have
    z = 0 on the road), and expressed in the full, possibly tilted, LiDAR frame.
    """
    yaw = bev_yaw(T_global_from_bev)
    c, s = np.cos(yaw), np.sin(yaw)
    pts = np.asarray(pts_bev, dtype=np.float64)[:, :2]
    xy = pts @ np.array([[c, s], [-s, c]]) + T_global_from_bev[:2, 3]
    glob = np.concatenate([xy, np.full((len(pts), 1), ground_z), np.ones((len(pts), 1))], 1)
    T_bev_from_global = np.linalg.inv(T_global_from_bev)
    return (glob @ T_bev_from_global.T)[:, :3]


def _to_bev(geoms: np.ndarray, origin_xy: np.ndarray, yaw: float) -> np.ndarray:
    """Rotate global geometries by ``-yaw`` about ``origin_xy`` and move that point to 0."""
    c, s = np.cos(yaw), np.sin(yaw)
    rot_t = np.array([[c, -s], [s, c]])  # transposed R(-yaw), for row vectors

    def fn(xy: np.ndarray) -> np.ndarray:
        return (xy - origin_xy) @ rot_t

    return shapely.transform(geoms, fn)


def _clip_box(pc_range: Sequence[float], margin: float) -> Polygon:
    return box(
        pc_range[0] - margin, pc_range[1] - margin, pc_range[3] + margin, pc_range[4] + margin
    )


def _lines(geom: shapely.Geometry) -> list[LineString]:
    """The non-degenerate line parts of a geometry (points from touching corners dropped)."""
    parts = shapely.get_parts(geom)
    out = []
    for part in parts:
        if isinstance(part, MultiLineString | shapely.GeometryCollection):
            out.extend(_lines(part))
        elif isinstance(part, LineString) and part.length > 0:
            out.append(part)
    return out


def _polygons(geoms: np.ndarray) -> list[Polygon]:
    parts = shapely.get_parts(geoms)
    return [p for p in parts if isinstance(p, Polygon) and not p.is_empty]


def _oriented_rings(union: shapely.Geometry) -> list[LinearRing]:
    """Exterior rings clockwise, holes counter-clockwise (the reference's orientation)."""
    rings: list[LinearRing] = []
    polys = _polygons(np.asarray([union], dtype=object))
    for poly in polys:
        ext = poly.exterior
        rings.append(LinearRing(list(ext.coords)[::-1]) if ext.is_ccw else ext)
    for poly in polys:
        for hole in poly.interiors:
            rings.append(hole if hole.is_ccw else LinearRing(list(hole.coords)[::-1]))
    return rings


def contours(polys: Sequence[Polygon], clip: Polygon) -> list[LineString]:
    """Oriented rings of the union of ``polys``, clipped by ``clip``, merged into lines."""
    if not polys:
        return []
    union = shapely.union_all(np.asarray(polys, dtype=object))
    out: list[LineString] = []
    for ring in _oriented_rings(union):
        out.extend(clipped_lines(ring, clip))
    return out


def _element(class_id: MapClass, line: LineString) -> MapElement:
    pts = np.asarray(line.coords, dtype=np.float64)[:, :2]
    return MapElement(class_id=int(class_id), pts_bev=pts, closed=is_closed(pts))


def extract_map_elements(
    layers: MapLayers, T_global_from_bev: np.ndarray, pc_range: Sequence[float] = PC_RANGE
) -> list[MapElement]:
    """The ground-truth map elements of one sample, raw vertices in metres in the BEV frame.

    Args:
        layers: the map of the sample's location.
        T_global_from_bev: ``(4, 4)`` LiDAR pose in the global map frame.
        pc_range: the perception range; the patch is its x and y extent.

    Returns:
        Dividers (road dividers, then lane dividers), ped crossings, then boundaries. Closed
        elements repeat their first vertex as their last and have ``closed=True``.
    """
    origin = np.asarray(T_global_from_bev[:2, 3], dtype=np.float64)
    yaw = bev_yaw(T_global_from_bev)
    patch_local = _clip_box(pc_range, 0.0)
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s], [s, c]])  # R(yaw): BEV axes to global axes
    patch_global = shapely.transform(patch_local, lambda xy: xy @ rot.T + origin)

    def local(name: str) -> np.ndarray:
        found = layers.layers[name].query(patch_global)
        return shapely.intersection(_to_bev(found, origin, yaw), patch_local)

    elements: list[MapElement] = []
    for name in DIVIDER_LAYERS:
        for geom in local(name):
            elements.extend(_element(MapClass.DIVIDER, ln) for ln in _lines(geom))

    peds = _polygons(np.concatenate([local(n) for n in PED_CROSSING_LAYERS]))
    for ln in contours(peds, _clip_box(pc_range, CLIP_MARGIN)):
        elements.append(_element(MapClass.PED_CROSSING, ln))

    inner_box = _clip_box(pc_range, -CLIP_MARGIN)
    roads = _polygons(np.concatenate([local(n) for n in BOUNDARY_LAYERS]))
    for ln in contours(roads, inner_box):
        elements.append(_element(MapClass.BOUNDARY, ln))
    for name in (n for n in BOUNDARY_LINE_LAYERS if n in layers.layers):  # optional layers
        for geom in local(name):
            elements.extend(
                _element(MapClass.BOUNDARY, ln) for ln in clipped_lines(geom, inner_box)
            )
    return elements


def clipped_lines(line: shapely.Geometry, clip: Polygon) -> list[LineString]:
    """A line clipped by ``clip``, its pieces merged where they meet (as ``contours`` does)."""
    clipped = line.intersection(clip)
    if isinstance(clipped, MultiLineString):
        clipped = shapely.line_merge(clipped)
    return _lines(clipped)
