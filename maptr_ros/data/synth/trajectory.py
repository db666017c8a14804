"""The ego's drive along its route: a lane-centre path and a speed profile over time."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maptr_ros.data.synth.network import Network
from maptr_ros.data.synth.polyline import Centerline, bezier

#: Road length kept free behind the start and ahead of the end, metres.
MARGIN_BEHIND = 55.0
MARGIN_AHEAD = 60.0


@dataclass(frozen=True)
class EgoPose:
    """Ego pose on flat ground: position ``(2,)`` global metres, yaw (radians, from +x), and the
    small pitch and roll of the body on its suspension (radians)."""

    t: float
    xy: np.ndarray
    yaw: float
    pitch: float = 0.0
    roll: float = 0.0

    def T_global_from_ego(self) -> np.ndarray:
        """4x4 ego pose: R = Rz(yaw) Ry(pitch) Rx(roll), origin on the ground."""
        cy, sy = np.cos(self.yaw), np.sin(self.yaw)
        cp, sp = np.cos(self.pitch), np.sin(self.pitch)
        cr, sr = np.cos(self.roll), np.sin(self.roll)
        rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        out = np.eye(4)
        out[:3, :3] = rz @ ry @ rx
        out[:2, 3] = self.xy
        return out


def route_path(net: Network, rng: np.random.Generator) -> Centerline:
    """Centre of the ego's lane along the route, junctions joined by smooth curves."""
    side = 1 if net.drive_left else -1
    parts: list[np.ndarray] = []
    lane = int(rng.integers(0, 3))
    prev_end = prev_tan = None
    for i, r in enumerate(net.route):
        road = net.roads[r]
        lanes = road.lane_offsets(side)
        inner, outer = lanes[min(lane, len(lanes) - 1)]
        off = (inner + outer) / 2
        a = road.start_trim if i > 0 else 0.0
        b = road.line.length - road.end_trim if i < len(net.route) - 1 else road.line.length
        seg = road.line.offset_line(off, a, b)
        if prev_end is not None:
            parts.append(bezier(prev_end, prev_tan, seg[0], road.line.tangent_at(a))[1:-1])
        parts.append(seg)
        prev_end, prev_tan = seg[-1], road.line.tangent_at(b)
    return Centerline.from_points(np.concatenate(parts))


def _speed_limits(path: Centerline, cruise: float, ds: float) -> tuple[np.ndarray, np.ndarray]:
    s = np.arange(0.0, path.length, ds)
    h = np.unwrap(np.arctan2(*path.tangent_at(s).T[::-1]))
    k = np.abs(np.gradient(h, ds))
    k = np.convolve(k, np.ones(9) / 9, mode="same")
    return s, np.minimum(cruise, np.sqrt(2.2 / np.maximum(k, 1e-4)))


def drive(
    net: Network, rng: np.random.Generator, seconds: float, hz: float
) -> tuple[Centerline, list[EgoPose]]:
    """Path and key-frame poses of a drive of ``seconds`` sampled at ``hz``."""
    path = route_path(net, rng)
    first = net.roads[net.route[0]]
    s_start = MARGIN_BEHIND + float(rng.uniform(0, 15))
    s_start = min(s_start, first.line.length - first.end_trim - 8.0)
    room = path.length - MARGIN_AHEAD - s_start
    cruise = float(min(rng.uniform(3.5, 12.0), max(room, 5.0) / seconds))
    ds, dt, acc, dec = 0.5, 0.05, 1.5, 2.5
    grid, vlim = _speed_limits(path, cruise, ds)
    stop_at = None
    if first.end_junction is not None and rng.random() < 0.3:
        stop_at = first.line.length - first.end_trim - 6.0
        if stop_at <= s_start + 5.0:
            stop_at = None
    dwell = float(rng.uniform(2.0, 8.0))

    def allowed(stop: float | None) -> np.ndarray:
        v = vlim.copy()
        if stop is not None:
            v[grid >= stop] = 0.0
        for i in range(len(v) - 2, -1, -1):
            v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * dec * ds))
        return v

    v_stop, v_go = allowed(stop_at), allowed(None)
    s, v, t, stopped_for = s_start, cruise * float(rng.uniform(0.6, 1.0)), 0.0, 0.0
    s = max(s, 0.0)
    times = np.arange(0.0, seconds - 1e-9, 1.0 / hz)
    out, k, accel = [], 0, 0.0
    while k < len(times):
        if t >= times[k] - 1e-9:
            # Braking dips the nose, turning leans the body: a few tenths of a degree.
            h0, h1 = path.heading_at(max(s - 1.0, 0.0)), path.heading_at(s + 1.0)
            lateral = v * v * float(np.angle(np.exp(1j * (h1 - h0)))) / 2.0
            pitch = float(np.clip(0.0025 * accel + rng.normal(0.0, 0.0012), -0.005, 0.005))
            roll = float(np.clip(0.0015 * lateral + rng.normal(0.0, 0.0008), -0.004, 0.004))
            out.append(EgoPose(float(times[k]), path.point_at(s), path.heading_at(s), pitch, roll))
            k += 1
            continue
        prof = v_stop if stop_at is not None and stopped_for < dwell else v_go
        target = float(np.interp(s, grid, prof))
        if stop_at is not None and v < 0.05 and s > stop_at - 8.0 and target < 0.1:
            stopped_for += dt
        v_new = min(v + acc * dt, target) if target >= v else max(v - dec * 1.5 * dt, target)
        accel, v = (v_new - v) / dt, v_new
        s = min(s + v * dt, path.length)
        t += dt
    return path, out
