"""Reading a Lanelet2 map (OSM XML) into plain arrays in the metric map frame.

The map is read with the ``lanelet2`` package. Its points are stored as latitude and
longitude; the metric map frame is either the UTM projection about an origin
(``lanelet2.projection.UtmProjector``, given as ``--origin LAT,LON``) or, for Autoware's
maps, the ``local_x`` / ``local_y`` tags every point carries. An origin wins over the tags;
a map with neither has no metric frame and is refused (``Lanelet2MapError``).

What comes out is what the ground truth needs (``maptr_ros.data.lanelet2_gt``): every line
string with its tags and vertices, every lanelet with its tags, the ids of its bounds and its
outline, every area with its tags and rings; vertices ``(K, 2)`` in metres, map frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from maptr_ros.data.errors import DatasetError

#: The point tags of Autoware's maps that hold metric map coordinates.
LOCAL_TAGS: tuple[str, str] = ("local_x", "local_y")


class Lanelet2MapError(DatasetError):
    """A Lanelet2 map is missing, unreadable or has no metric frame."""


@dataclass(frozen=True)
class MapLine:
    """A line string: its id, tags (``type``, ``subtype``, ...) and vertices ``(K, 2)``."""

    id: int
    tags: dict[str, str]
    xy: np.ndarray


@dataclass(frozen=True)
class MapLanelet:
    """A lanelet: tags, the ids of its left and right bounds, its outline ``(K, 2)`` (left
    bound, then the right bound backwards; closed)."""

    id: int
    tags: dict[str, str]
    left: int
    right: int
    outline: np.ndarray


@dataclass(frozen=True)
class MapArea:
    """An area: tags, outer ring ``(K, 2)`` and inner rings (holes), closed."""

    id: int
    tags: dict[str, str]
    outer: np.ndarray
    holes: tuple[np.ndarray, ...]


@dataclass(frozen=True)
class Lanelet2Map:
    """The primitives of a Lanelet2 map in the metric map frame.

    Attributes:
        name: the file's stem.
        frame: how the metric frame was made (``utm LAT,LON`` or ``local_x/local_y``).
    """

    name: str
    frame: str
    lines: tuple[MapLine, ...]
    lanelets: tuple[MapLanelet, ...]
    areas: tuple[MapArea, ...]


def parse_origin(text: str) -> tuple[float, float]:
    """``(lat, lon)`` of an ``LAT,LON`` argument; Lanelet2MapError for anything else."""
    parts = text.replace(" ", "").split(",")
    try:
        lat, lon = (float(p) for p in parts)
    except ValueError:
        msg = f"--origin expects LAT,LON in degrees, got {text!r}"
        raise Lanelet2MapError(msg) from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        msg = f"--origin {text!r} is not a latitude, longitude pair"
        raise Lanelet2MapError(msg)
    return lat, lon


def _tags(primitive: Any) -> dict[str, str]:
    return {str(k): str(v) for k, v in primitive.attributes.items()}


def load_lanelet2_map(path: str | Path, origin: tuple[float, float] | None = None) -> Lanelet2Map:
    """Read a Lanelet2 OSM file; see the module docstring for the metric frame.

    Raises:
        Lanelet2MapError: no such file, a file ``lanelet2`` cannot read, a map without
            primitives, or a map with neither an origin nor ``local_x``/``local_y`` tags.
    """
    import lanelet2.io
    from lanelet2.projection import MercatorProjector, UtmProjector

    path = Path(path)
    if not path.is_file():
        msg = f"Lanelet2 map {path} does not exist"
        raise Lanelet2MapError(msg)
    lat, lon = origin if origin is not None else (0.0, 0.0)
    # Without an origin the projection goes unused (the tags are read): Mercator takes any place.
    projector = UtmProjector if origin is not None else MercatorProjector
    try:
        lmap, errors = lanelet2.io.loadRobust(str(path), projector(lanelet2.io.Origin(lat, lon)))
    except Exception as exc:  # lanelet2 raises its own C++ exception types
        msg = f"Lanelet2 map {path} cannot be read: {exc}"
        raise Lanelet2MapError(msg) from None
    if len(lmap.pointLayer) == 0:
        why = f": {errors[0]}" if errors else ""
        msg = f"Lanelet2 map {path} holds no points{why}"
        raise Lanelet2MapError(msg)
    if origin is not None:
        frame = f"utm {lat:.8f},{lon:.8f}"

        def xy(points: Any) -> np.ndarray:
            return np.array([(p.x, p.y) for p in points], dtype=np.float64).reshape(-1, 2)
    else:
        untagged = sum(
            1 for p in lmap.pointLayer if not all(t in p.attributes for t in LOCAL_TAGS)
        )
        if untagged:
            msg = (
                f"Lanelet2 map {path} has no projection origin: {untagged} of its "
                f"{len(lmap.pointLayer)} points lack local_x/local_y tags; give --origin LAT,LON"
            )
            raise Lanelet2MapError(msg)
        frame = "local_x/local_y"

        def xy(points: Any) -> np.ndarray:
            out = [
                (float(p.attributes["local_x"]), float(p.attributes["local_y"])) for p in points
            ]
            return np.array(out, dtype=np.float64).reshape(-1, 2)

    lines = tuple(MapLine(ls.id, _tags(ls), xy(ls)) for ls in lmap.lineStringLayer)
    lanelets = []
    for ll in lmap.laneletLayer:
        left, right = xy(ll.leftBound), xy(ll.rightBound)
        outline = np.concatenate([left, right[::-1], left[:1]])
        lanelets.append(MapLanelet(ll.id, _tags(ll), ll.leftBound.id, ll.rightBound.id, outline))
    areas = tuple(
        MapArea(
            ar.id,
            _tags(ar),
            _closed(xy(ar.outerBoundPolygon())),
            tuple(_closed(xy(h)) for h in ar.innerBoundPolygons()),
        )
        for ar in lmap.areaLayer
    )
    return Lanelet2Map(path.stem, frame, lines, tuple(lanelets), areas)


def _closed(ring: np.ndarray) -> np.ndarray:
    if len(ring) and not np.array_equal(ring[0], ring[-1]):
        return np.concatenate([ring, ring[:1]])
    return ring
