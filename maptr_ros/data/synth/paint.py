"""Road paint of the synthetic world: the ground-truth dividers and everything else painted.

Dividers carry both their ground-truth line (what the map expansion stores) and the
polygons actually painted (dashes, double lines); crossings, stop lines, arrows, edge lines
and parking marks are paint without a ground-truth vector (crossings have their own polygon).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maptr_ros.data.synth.network import Road
from maptr_ros.data.synth.polyline import Centerline

WHITE = (235, 235, 228)
YELLOW = (222, 178, 48)
COLORS = {"white": WHITE, "yellow": YELLOW}


@dataclass(frozen=True)
class Paint:
    """One painted polygon: ``(K, 2)`` outline in global metres and its RGB colour."""

    outline: np.ndarray
    color: tuple[int, int, int]


@dataclass(frozen=True)
class Divider:
    """A ground-truth divider: its line ``(K, 2)`` and the paint that shows it.

    ``layer`` is ``road_divider`` or ``lane_divider``; ``style`` names the paint
    (``solid``, ``dashed``, ``double``) and ``segment_type`` the nuScenes-style type.
    """

    layer: str
    line: np.ndarray
    style: str
    color: str
    segment_type: str
    paint: tuple[Paint, ...]


def _line_paint(
    cl: Centerline,
    offset: float,
    s0: float,
    s1: float,
    width: float,
    style: str,
    color: tuple[int, int, int],
    dash: tuple[float, float],
    phase: float = 0.0,
) -> list[Paint]:
    if style == "double":
        gap = 0.12
        d = gap / 2 + width / 2
        return [
            Paint(cl.strip(offset + d + width / 2, offset + d - width / 2, s0, s1), color),
            Paint(cl.strip(offset - d + width / 2, offset - d - width / 2, s0, s1), color),
        ]
    if style == "solid":
        return [Paint(cl.strip(offset + width / 2, offset - width / 2, s0, s1), color)]
    on, off = dash
    out, a = [], s0 + phase % (on + off) - (on + off)
    while a < s1:
        b = a + on
        lo, hi = max(a, s0), min(b, s1)
        if hi - lo > 0.2:
            out.append(Paint(cl.strip(offset + width / 2, offset - width / 2, lo, hi), color))
        a = b + off
    return out


def _split(
    interval: tuple[float, float], holes: list[tuple[float, float]]
) -> list[tuple[float, float]]:
    """Parts of an interval outside a set of sub-intervals, longer than 0.5 m."""
    out, cur = [], interval[0]
    for a, b in sorted(holes):
        if a > cur + 0.5:
            out.append((cur, min(a, interval[1])))
        cur = max(cur, b)
    if interval[1] > cur + 0.5:
        out.append((cur, interval[1]))
    return out


def road_dividers(road: Road, rng: np.random.Generator, drive_left: bool) -> list[Divider]:
    """The road and lane dividers of one road, with their paint.

    Lines of a different kind are separate records: a dashed lane divider that turns solid
    before a junction is two dividers; the painted stretches in front of a raised median's
    nose are two road dividers (at both median edges).
    """
    cl, w = road.line, road.paint_width
    out: list[Divider] = []
    two_way = bool(road.right) and bool(road.left)
    color = COLORS[road.center_color]
    ccode = road.center_color.upper()
    # Median noses: the median starts 0.5 m + half its width after its interval starts.
    hm = road.half_median
    medians = [(a + 0.5 + hm, b - 0.5 - hm) for a, b in road.median_intervals()]
    fwd = 1 if drive_left else -1
    for s0, s1 in road.painted_intervals():
        if two_way and road.center in ("single", "double", "dashed"):
            style = {"single": "solid", "double": "double", "dashed": "dashed"}[road.center]
            count = "DOUBLE" if style == "double" else "SINGLE"
            kind = "DASHED" if style == "dashed" else "SOLID"
            paint = _line_paint(cl, 0.0, s0, s1, w, style, color, road.dash)
            line = cl.offset_line(0.0, s0, s1)
            out.append(
                Divider(
                    "road_divider",
                    line,
                    style,
                    road.center_color,
                    f"{count}_{kind}_{ccode}",
                    tuple(paint),
                )
            )
        elif two_way and road.center in ("painted_median", "raised_median"):
            parts = [(s0, s1)] if road.center == "painted_median" else _split((s0, s1), medians)
            for a, b in parts:
                for off in (hm, -hm):
                    paint = _line_paint(cl, off, a, b, w, "solid", color, road.dash)
                    line = cl.offset_line(off, a, b)
                    out.append(
                        Divider(
                            "road_divider",
                            line,
                            "solid",
                            road.center_color,
                            f"SINGLE_SOLID_{ccode}",
                            tuple(paint),
                        )
                    )
        for side in (-1, 1):
            lanes = road.lane_offsets(side)
            approach_end = side == fwd  # traffic of this half drives towards s1
            for _, outer in lanes[:-1]:
                phase = float(rng.uniform(0.0, 10.0))
                tail = 12.0 if rng.random() < 0.5 and s1 - s0 > 30.0 else 0.0
                a, b = (s0, s1 - tail) if approach_end else (s0 + tail, s1)
                paint = _line_paint(cl, outer, a, b, w, "dashed", WHITE, road.dash, phase)
                out.append(
                    Divider(
                        "lane_divider",
                        cl.offset_line(outer, a, b),
                        "dashed",
                        "white",
                        "SINGLE_DASHED_WHITE",
                        tuple(paint),
                    )
                )
                if tail:
                    a, b = (s1 - tail, s1) if approach_end else (s0, s0 + tail)
                    paint = _line_paint(cl, outer, a, b, w, "solid", WHITE, road.dash)
                    out.append(
                        Divider(
                            "lane_divider",
                            cl.offset_line(outer, a, b),
                            "solid",
                            "white",
                            "SINGLE_SOLID_WHITE",
                            tuple(paint),
                        )
                    )
            strip = road.shoulder_offsets(side)
            if strip is not None:
                paint = _line_paint(cl, strip[0], s0, s1, w, "solid", WHITE, road.dash)
                line = cl.offset_line(strip[0], s0, s1)
                out.append(
                    Divider(
                        "lane_divider", line, "solid", "white", "SINGLE_SOLID_WHITE", tuple(paint)
                    )
                )
    return out


def _local_shape(cl: Centerline, s: float, offset: float, shape: np.ndarray) -> np.ndarray:
    """Place ``shape`` (K, 2) given as (along, left) metres at arc length ``s`` and ``offset``."""
    p = cl.point_at(s, offset)
    t = cl.tangent_at(s)
    n = np.array([-t[1], t[0]])
    return p + shape[:, :1] * t + shape[:, 1:] * n


_ARROW = np.array(
    [[0.0, -0.08], [3.2, -0.08], [3.2, -0.35], [4.6, 0.0], [3.2, 0.35], [3.2, 0.08], [0.0, 0.08]]
)


def crossing_paint(road: Road, sc: float, width: float, zebra: bool) -> list[Paint]:
    """Zebra bars (along the road) or two transverse lines across the whole road."""
    cl = road.line
    lo, hi = -road.right_width + 0.25, road.left_width - 0.25
    if not zebra:
        return [
            Paint(cl.strip(hi, lo, sc - width / 2, sc - width / 2 + 0.3), WHITE),
            Paint(cl.strip(hi, lo, sc + width / 2 - 0.3, sc + width / 2), WHITE),
        ]
    bar, gap = 0.5, 0.55
    out, o = [], lo
    while o + bar <= hi:
        out.append(Paint(cl.strip(o + bar, o, sc - width / 2 + 0.2, sc + width / 2 - 0.2), WHITE))
        o += bar + gap
    return out


def other_paint(road: Road, rng: np.random.Generator, drive_left: bool) -> list[Paint]:
    """Edge lines, stop lines, lane arrows and parking-bay marks of one road."""
    cl, w = road.line, road.paint_width
    out: list[Paint] = []
    s0, s1 = road.paint_range()
    if road.edge_line != "none":
        color = COLORS[road.edge_line]
        for side, curb in ((-1, road.right_width), (1, road.left_width)):
            off = side * (curb - 0.35)
            a = s0
            for bside, b0, b1, _ in sorted(road.bays, key=lambda b: b[1]):
                if bside == side:
                    out += _line_paint(cl, off, a, b0 - 1.0, w, "solid", color, road.dash)
                    a = b1 + 1.0
            out += _line_paint(cl, off, a, s1, w, "solid", color, road.dash)
    # Lanes approaching a junction: the right half at the end (left where traffic keeps left).
    fwd = 1 if drive_left else -1
    for at_end, jn in ((True, road.end_junction), (False, road.start_junction)):
        if jn is None:
            continue
        side = fwd if at_end else -fwd
        lanes = road.lane_offsets(side)
        if not lanes:
            continue
        s_stop = s1 - 0.25 if at_end else s0 + 0.25
        inner, outer = lanes[0][0], lanes[-1][1]
        if rng.random() < 0.75:
            sw = float(rng.uniform(0.3, 0.5))
            a, b = (s_stop - sw, s_stop) if at_end else (s_stop, s_stop + sw)
            out.append(Paint(cl.strip(max(inner, outer), min(inner, outer), a, b), WHITE))
        if rng.random() < 0.45:
            for lo, hi in lanes:
                mid = (lo + hi) / 2
                s_arrow = s_stop - 10.0 if at_end else s_stop + 10.0
                shape = _ARROW if at_end else _ARROW * np.array([-1.0, 1.0])
                out.append(Paint(_local_shape(cl, s_arrow, mid, shape), WHITE))
    for side, b0, b1, depth in road.bays:
        curb = road.right_width if side < 0 else road.left_width
        n = int((b1 - b0) // 6.0)
        for k in range(n + 1):
            s = b0 + (b1 - b0) * k / max(n, 1)
            a = side * curb
            out.append(
                Paint(
                    cl.strip(
                        max(a, a + side * depth), min(a, a + side * depth), s - 0.05, s + 0.05
                    ),
                    WHITE,
                )
            )
    return out
