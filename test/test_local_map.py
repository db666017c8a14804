"""The local map (``maptr_ros.local_map``): tracked elements kept in the tracking frame."""

from __future__ import annotations

import numpy as np
import pytest

from maptr_ros.classes import MapClass
from maptr_ros.frames import planar_transform
from maptr_ros.local_map import LocalMap, LocalMapParams
from maptr_ros.tracking import ElementTracker, TrackerParams

#: ``T_base_from_bev`` of a BEV frame that is the ego frame turned so that y is forward
#: (the network's window: 30 m left-right in x, 60 m front-back in y).
T_EGO_FROM_BEV = planar_transform(0.0, 0.0, -np.pi / 2)
RULES = TrackerParams(birth_hits=1, death_misses=2, smoothing=0.0, hold_misses=1)


def window_piece(x_odom: float, y_odom: float, T_odom_from_ego: np.ndarray) -> np.ndarray:
    """``(61, 2)`` the part of the long line ``y = y_odom`` that the window (x from -30 to
    30 m ahead) shows from a vehicle at ``x_odom`` heading along x, in the ego frame (a
    point a metre: the vertices of successive pieces coincide)."""
    xs = np.linspace(x_odom - 30.0, x_odom + 30.0, 61)
    pts = np.stack([xs, np.full(61, y_odom), np.ones(61)], axis=1)
    T = np.linalg.inv(T_odom_from_ego)
    return (pts @ T[:3, :3].T + T[:3, 3])[:, :2]


def crossing(x: float, y: float) -> np.ndarray:
    return np.array([[x, y], [x + 4, y], [x + 4, y + 6], [x, y + 6]], dtype=float)


def test_a_long_line_grows_beyond_the_window_and_crossings_stay_behind() -> None:
    tracker = ElementTracker(RULES)
    local = LocalMap(LocalMapParams(radius_m=200.0), T_EGO_FROM_BEV)
    for i in range(12):  # 5 m per set along x
        T = planar_transform(5.0 * i, 0.0, 0.0)
        line = window_piece(5.0 * i, 1.75, T)
        classes, pts, closed = [MapClass.DIVIDER], [line], [False]
        if i < 3:  # a crossing seen only in the first sets, 10 m ahead then
            ring = crossing(10.0, -3.0) - np.array([5.0 * i, 0.0])
            classes, pts, closed = [*classes, MapClass.PED_CROSSING], [*pts, ring], [False, True]
        tracker.update(classes, pts, closed, T)
        local.update(tracker, T)
    entries = local.elements()
    assert [e.class_id for e in entries] == [MapClass.DIVIDER, MapClass.PED_CROSSING]
    line, ring = entries
    # the divider runs from where the window began when it entered (its second set) to where
    # the last one ends
    assert line.pts_track[:, 0].min() == pytest.approx(-25.0)
    assert line.pts_track[:, 0].max() == pytest.approx(85.0)
    np.testing.assert_allclose(line.pts_track[:, 1], 1.75, atol=1e-9)
    assert np.all(np.diff(line.pts_track[:, 0]) > 0)  # one polyline, in order
    np.testing.assert_allclose(ring.pts_track, crossing(10.0, -3.0), atol=1e-9)


def test_the_local_map_is_bounded_by_radius_and_count() -> None:
    """A drive past a crossing every 10 m: behind the radius they go, and never more than
    max_elements at once (the farthest go first)."""
    tracker = ElementTracker(RULES)
    local = LocalMap(LocalMapParams(radius_m=50.0, max_elements=4, min_hits=1), T_EGO_FROM_BEV)
    for i in range(30):
        T = planar_transform(10.0 * i, 0.0, 0.0)
        ring = crossing(10.0 * i + 20.0, 5.0) - np.array([10.0 * i, 0.0])
        tracker.update([MapClass.PED_CROSSING], [ring], [True], T)
        local.update(tracker, T)
        assert len(local.entries) <= 4
        ego = T[:2, 3]
        for entry in local.entries.values():
            assert np.linalg.norm(entry.pts_track - ego, axis=1).min() <= 50.0
    kept = sorted(float(e.pts_track[:, 0].min()) for e in local.elements())
    assert kept == [270.0, 280.0, 290.0, 300.0]  # the four nearest the vehicle, at x = 290


def test_a_track_found_again_replaces_its_old_entry() -> None:
    tracker = ElementTracker(RULES)
    local = LocalMap(LocalMapParams(), T_EGO_FROM_BEV)
    T = planar_transform(0.0, 0.0, 0.0)
    ring = crossing(5.0, 2.0)
    for seen in (True, True, False, False, True, False, True):  # lost for two sets: a new id
        tracker.update([MapClass.PED_CROSSING] if seen else [], [ring] if seen else [], None, T)
        local.update(tracker, T)
        if local.entries:
            assert len(local.entries) == 1  # never the old and the new entry at once
    assert [e.id for e in local.elements()] == [2]
