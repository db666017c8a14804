"""The nuScenes map expansion (``maps/expansion/<location>.json``) of synthetic worlds.

Records follow the real format (map version 1.3): ``node`` (x, y), ``line`` (node tokens),
``polygon`` (exterior node tokens and holes), and the semantic layers that refer to them:
``drivable_area``, ``road_segment``, ``lane``, ``ped_crossing``, ``walkway``,
``road_divider``, ``lane_divider``. Layers the generator has nothing for are empty.
"""

from __future__ import annotations

import hashlib
import json
from itertools import pairwise
from pathlib import Path

import cv2
import numpy as np
import shapely
from shapely.geometry import Polygon

from maptr_ros.data.synth.polyline import Centerline
from maptr_ros.data.synth.world import World

MAP_VERSION = "1.3"
LIST_LAYERS: tuple[str, ...] = (
    "polygon",
    "line",
    "node",
    "drivable_area",
    "road_segment",
    "road_block",
    "lane",
    "ped_crossing",
    "walkway",
    "stop_line",
    "carpark_area",
    "road_divider",
    "lane_divider",
    "traffic_light",
    "lane_connector",
)
DICT_LAYERS: tuple[str, ...] = ("arcline_path_3", "connectivity")


def make_token(*parts: object) -> str:
    """A 32-hex-digit token, a pure function of its parts (deterministic datasets)."""
    return hashlib.md5("/".join(str(p) for p in parts).encode()).hexdigest()


def _arclines(
    line: Centerline, off: float, s0: float, s1: float, backwards: bool, offset: np.ndarray
) -> list[dict]:
    """A lane centre as ``arcline_path_3`` records: straight pieces of about 2 m."""
    s = np.linspace(s0, s1, max(2, int(np.ceil((s1 - s0) / 2.0)) + 1))
    if backwards:
        s = s[::-1]
    pts = line.point_at(s, np.full_like(s, off)) + offset
    out = []
    for a, b in pairwise(pts):
        d = b - a
        yaw = float(np.arctan2(d[1], d[0]))
        out.append(
            {
                "start_pose": [float(a[0]), float(a[1]), yaw],
                "end_pose": [float(b[0]), float(b[1]), yaw],
                "shape": "LSR",
                "radius": 999.0,
                "segment_length": [0.0, float(np.hypot(*d)), 0.0],
            }
        )
    return out


class MapBuilder:
    """Collects the map records of one location, world after world."""

    def __init__(self, location: str) -> None:
        self.location = location
        self.layers: dict[str, list | dict] = {k: [] for k in LIST_LAYERS}
        self.layers.update({k: {} for k in DICT_LAYERS})
        self.extent = np.zeros(2)
        self._key = ""
        self._count = 0

    def _token(self, kind: str) -> str:
        self._count += 1
        return make_token(self._key, kind, self._count)

    def _nodes(self, coords: np.ndarray, offset: np.ndarray) -> list[str]:
        tokens = []
        for x, y in np.asarray(coords)[:, :2] + offset:
            tok = self._token("node")
            self.layers["node"].append({"token": tok, "x": float(x), "y": float(y)})
            tokens.append(tok)
        return tokens

    def _line(self, coords: np.ndarray, offset: np.ndarray) -> tuple[str, list[str]]:
        nodes = self._nodes(coords, offset)
        tok = self._token("line")
        self.layers["line"].append({"token": tok, "node_tokens": nodes})
        return tok, nodes

    def _polygon(self, poly: Polygon, offset: np.ndarray) -> str:
        poly = shapely.geometry.polygon.orient(poly, 1.0)
        tok = self._token("polygon")
        self.layers["polygon"].append(
            {
                "token": tok,
                "exterior_node_tokens": self._nodes(np.asarray(poly.exterior.coords)[:-1], offset),
                "holes": [
                    {"node_tokens": self._nodes(np.asarray(r.coords)[:-1], offset)}
                    for r in poly.interiors
                ],
            }
        )
        return tok

    def add_world(self, world: World, offset: np.ndarray, key: str) -> None:
        """Add a world's records, its geometry moved by ``offset`` (global metres)."""
        self._key, self._count = key, 0
        offset = np.asarray(offset, dtype=np.float64)
        L = self.layers
        parts = list(getattr(world.surface, "geoms", [world.surface]))
        da_tok = self._token("drivable_area")
        L["drivable_area"].append(
            {"token": da_tok, "polygon_tokens": [self._polygon(p, offset) for p in parts]}
        )
        road_seg: dict[int, str] = {}
        for r, poly in zip(world.network.roads, world.road_polygons, strict=True):
            tok = self._token("road_segment")
            road_seg[r.index] = tok
            L["road_segment"].append(
                {
                    "token": tok,
                    "polygon_token": self._polygon(poly, offset),
                    "is_intersection": False,
                    "drivable_area_token": da_tok,
                }
            )
        for poly in world.junction_polygons:
            L["road_segment"].append(
                {
                    "token": self._token("road_segment"),
                    "polygon_token": self._polygon(poly, offset),
                    "is_intersection": True,
                    "drivable_area_token": da_tok,
                }
            )
        for lane in world.lanes:
            road = world.network.roads[lane.road]
            s0 = max(0.0, road.start_trim - 0.5)
            s1 = min(road.line.length, road.line.length - road.end_trim + 0.5)
            ends = [
                np.stack([road.line.point_at(s, lane.inner), road.line.point_at(s, lane.outer)])
                for s in (s0, s1)
            ]
            backwards = (lane.outer > 0) != world.network.drive_left
            if backwards:
                ends = [e[::-1] for e in ends[::-1]]
            lane_tok = self._token("lane")
            mid = (lane.inner + lane.outer) / 2
            L["arcline_path_3"][lane_tok] = _arclines(road.line, mid, s0, s1, backwards, offset)
            L["connectivity"][lane_tok] = {"incoming": [], "outgoing": []}
            L["lane"].append(
                {
                    "token": lane_tok,
                    "polygon_token": self._polygon(lane.polygon, offset),
                    "lane_type": "CAR",
                    "from_edge_line_token": self._line(ends[0], offset)[0],
                    "to_edge_line_token": self._line(ends[1], offset)[0],
                    "left_lane_divider_segments": [],
                    "right_lane_divider_segments": [],
                }
            )
        for c in world.crossings:
            L["ped_crossing"].append(
                {
                    "token": self._token("ped_crossing"),
                    "polygon_token": self._polygon(c.polygon, offset),
                    "road_segment_token": road_seg[c.road],
                }
            )
        walk = world.sidewalk.difference(world.surface)
        for p in getattr(walk, "geoms", [walk]):
            if isinstance(p, Polygon) and p.area > 1.0:
                L["walkway"].append(
                    {
                        "token": self._token("walkway"),
                        "polygon_token": self._polygon(p.simplify(0.05), offset),
                    }
                )
        for d in world.dividers:
            line_tok, nodes = self._line(d.line, offset)
            if d.layer == "road_divider":
                L["road_divider"].append(
                    {
                        "token": self._token("road_divider"),
                        "line_token": line_tok,
                        "road_segment_token": "",
                    }
                )
            else:
                L["lane_divider"].append(
                    {
                        "token": self._token("lane_divider"),
                        "line_token": line_tok,
                        "lane_divider_segments": [
                            {"node_token": n, "segment_type": d.segment_type} for n in nodes
                        ],
                    }
                )
        lo, hi = np.asarray(world.sidewalk.bounds[:2]), np.asarray(world.sidewalk.bounds[2:])
        self.extent = np.maximum(self.extent, hi + offset)
        if np.any(lo + offset < 0):
            msg = f"world placed at {offset.tolist()} reaches negative map coordinates"
            raise ValueError(msg)

    def write(self, dataroot: Path, canvas_min: float = 3000.0) -> None:
        """Write ``maps/expansion/<location>.json``."""
        canvas = np.maximum(np.ceil(self.extent + 500.0), canvas_min)
        obj = {
            "version": MAP_VERSION,
            "canvas_edge": [float(canvas[0]), float(canvas[1])],
            **self.layers,
        }
        path = dataroot / "maps" / "expansion" / f"{self.location}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "w") as f:
            json.dump(obj, f, separators=(",", ":"))

    def write_basemap(
        self,
        path: Path,
        surfaces: list[tuple[shapely.Geometry, np.ndarray]],
        metres_per_px: float = 5.0,
    ) -> None:
        """A coarse drivable-area picture standing in for the semantic prior PNG."""
        canvas = np.maximum(np.ceil(self.extent + 500.0), 3000.0)
        w, h = (int(canvas[0] / metres_per_px), int(canvas[1] / metres_per_px))
        img = np.zeros((h, w), np.uint8)
        for surface, offset in surfaces:
            for p in getattr(surface, "geoms", [surface]):
                xy = (np.asarray(p.exterior.coords) + offset) / metres_per_px
                pts = np.stack([xy[:, 0], h - xy[:, 1]], 1).round().astype(np.int32)
                cv2.fillPoly(img, [pts], 255)
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), img)
