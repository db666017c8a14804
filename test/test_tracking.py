"""The element tracker (``maptr_ros.tracking``) on synthetic elements under known ego motion."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from maptr_ros.classes import MapClass
from maptr_ros.frames import planar_transform
from maptr_ros.tracking import (
    ElementTracker,
    TrackerParams,
    align_order,
    chamfer_matrix,
    gated_chamfer_matrix,
)

#: ``T_odom_from_base`` of a vehicle at (x, y) heading ``yaw``.
yaw_pose = planar_transform
#: Rules that publish each set's own elements, all with an id at once: the matching alone.
PER_SET = TrackerParams(
    birth_hits=1, death_misses=3, smoothing=0.0, hold_misses=0, publish_tentative=True
)


def line_odom(x0: float, y0: float, x1: float, y1: float, k: int = 20) -> np.ndarray:
    """``(k, 2)`` a straight line in odom."""
    t = np.linspace(0.0, 1.0, k)[:, None]
    return np.array([x0, y0]) * (1 - t) + np.array([x1, y1]) * t


def to_ego(T_odom_from_base: np.ndarray, pts_odom: np.ndarray) -> np.ndarray:
    """``pts_odom (K, 2)`` in the ego frame of ``T_odom_from_base``."""
    T = np.linalg.inv(T_odom_from_base)
    return pts_odom @ T[:2, :2].T + T[:2, 3]


# Three static elements in odom: two lane dividers 3.5 m apart, and a boundary.
WORLD = {
    "left": (MapClass.DIVIDER, line_odom(-10, 1.75, 30, 1.75)),
    "right": (MapClass.DIVIDER, line_odom(-10, -1.75, 30, -1.75)),
    "kerb": (MapClass.BOUNDARY, line_odom(-10, -5.25, 30, -5.25)),
}


def drive(tracker: ElementTracker, poses: list[np.ndarray], names_per_set: list[list[str]]):
    """Every set's ids by element name, seeing ``names_per_set[i]`` from ``poses[i]``."""
    seen = []
    for T, names in zip(poses, names_per_set, strict=True):
        classes = [int(WORLD[n][0]) for n in names]
        pts = [to_ego(T, WORLD[n][1]) for n in names]
        result = tracker.update(classes, pts, T_track_from_ego=T)
        seen.append(dict(zip(names, result.ids.tolist(), strict=True)))
    return seen


def test_the_same_element_keeps_its_id_under_ego_motion() -> None:
    # 10 m/s with a slow turn, 10 sets: in the ego frame the lines move metres per set.
    poses = [yaw_pose(1.0 * i, 0.05 * i, 0.02 * i) for i in range(10)]
    names = [["left", "right", "kerb"]] * 10
    seen = drive(ElementTracker(PER_SET), poses, names)
    assert all(s == seen[0] for s in seen)
    assert sorted(seen[0].values()) == [1, 2, 3]


def test_without_ego_motion_compensation_the_moving_elements_lose_their_ids() -> None:
    """The same drive with the ego pose withheld: each set's lines are metres off the last
    (the gate is 1.5 m), so ids change: the compensation is what keeps them."""
    poses = [yaw_pose(0.0, 2.0 * i, 0.0) for i in range(3)]  # sideways, 2 m per set
    tracker = ElementTracker(PER_SET)
    ids = []
    for T in poses:
        pts = [to_ego(T, WORLD["left"][1])]
        ids.append(int(tracker.update([MapClass.DIVIDER], pts).ids[0]))
    assert len(set(ids)) == 3


def test_birth_after_n_hits_and_death_after_m_misses() -> None:
    params = replace(PER_SET, birth_hits=3, death_misses=2)
    tracker = ElementTracker(params)
    poses = [yaw_pose(0.5 * i, 0.0, 0.0) for i in range(9)]
    names = [["left"]] * 3 + [["left", "right"]] * 3 + [["right"]] * 3
    seen = drive(tracker, poses, names)
    assert [s["left"] for s in seen[:6]] == [0, 0, 1, 1, 1, 1]  # tentative twice, then born
    assert [s["right"] for s in seen[3:]] == [0, 0, 2, 2, 2, 2]
    # left is missed from set 6 on: alive after one miss, dropped after two.
    assert [t.id for t in tracker.tracks] == [2]
    assert tracker.next_id == 3


def test_immediate_birth_and_a_dead_track_comes_back_with_a_new_id() -> None:
    tracker = ElementTracker(replace(PER_SET, birth_hits=1, death_misses=2))
    T = yaw_pose(0.0, 0.0, 0.0)
    names = [["left"], ["left"], [], ["left"], [], [], ["left"]]
    seen = drive(tracker, [T] * len(names), names)
    ids = [s.get("left") for s in seen]
    # born at once; one miss is survived; two successive misses kill it, a new id follows.
    assert ids == [1, 1, None, 1, None, None, 2]


def test_a_tentative_track_missed_once_is_dropped() -> None:
    tracker = ElementTracker(replace(PER_SET, birth_hits=2, death_misses=5))
    T = yaw_pose(0.0, 0.0, 0.0)
    seen = drive(tracker, [T] * 4, [["left"], [], ["left"], ["left"]])
    assert [s.get("left") for s in seen] == [0, None, 0, 1]


def test_classes_never_mix() -> None:
    """A boundary where a divider was, in the next set: a new track, not the divider's id."""
    tracker = ElementTracker(PER_SET)
    pts = line_odom(-10, 1.75, 30, 1.75)
    first = tracker.update([MapClass.DIVIDER], [pts]).ids
    second = tracker.update([MapClass.BOUNDARY], [pts]).ids
    assert first.tolist() == [1] and second.tolist() == [2]


def test_one_assignment_per_class_takes_the_best_pairs() -> None:
    """Two dividers 1 m apart, both shifted 0.6 m towards each other's old place: greedy
    nearest-first would give the first the second's id; the assignment keeps both."""
    tracker = ElementTracker(PER_SET)
    a, b = line_odom(0, 0.0, 20, 0.0), line_odom(0, 1.0, 20, 1.0)
    first = tracker.update([MapClass.DIVIDER] * 2, [a, b]).ids.tolist()
    moved_a, moved_b = a + np.array([0.0, 0.6]), b + np.array([0.0, 1.3])
    second = tracker.update([MapClass.DIVIDER] * 2, [moved_b, moved_a]).ids.tolist()
    assert second == first[::-1]


def test_far_elements_are_gated_out() -> None:
    tracker = ElementTracker(replace(PER_SET, max_chamfer_m=1.0))
    line = line_odom(0, 0, 20, 0)
    assert tracker.update([0], [line]).ids.tolist() == [1]
    result = tracker.update([0], [line + np.array([0.0, 1.2])])
    assert result.ids.tolist() == [2] and result.matched == 0


def test_point_order_and_point_count_do_not_matter_for_the_match() -> None:
    tracker = ElementTracker(PER_SET)
    ring = np.array([[0, 0], [4, 0], [4, 3], [0, 3]], dtype=float)
    dense = np.concatenate([np.linspace(ring[i], ring[(i + 1) % 4], 5)[:-1] for i in range(4)])
    assert tracker.update([MapClass.PED_CROSSING], [dense], [True]).ids.tolist() == [1]
    again = np.roll(dense[::-1], 3, axis=0)[:15]  # reversed, started elsewhere, fewer points
    assert tracker.update([MapClass.PED_CROSSING], [again], [True]).ids.tolist() == [1]


def test_smoothing_averages_the_geometry_in_the_element_s_point_order() -> None:
    tracker = ElementTracker(replace(PER_SET, smoothing=0.5))
    line = line_odom(0, 0, 20, 0)
    tracker.update([0], [line])
    shifted = (line + np.array([0.0, 0.4]))[::-1]  # reported the other way round
    out = tracker.update([0], [shifted]).pts_ego[0]
    np.testing.assert_allclose(out, (line + np.array([0.0, 0.2]))[::-1], atol=1e-12)


def test_smoothing_off_publishes_the_input_arrays() -> None:
    tracker = ElementTracker(PER_SET)
    pts = [line_odom(0, 0, 20, 0)]
    assert tracker.update([0], pts, T_track_from_ego=yaw_pose(3, 1, 0.3)).pts_ego[0] is pts[0]


def test_chamfer_matrix_matches_the_pairwise_definition() -> None:
    rng = np.random.default_rng(0)
    a = [rng.normal(size=(20, 3)) for _ in range(4)]
    b = [rng.normal(size=(19, 2)) for _ in range(3)]
    got = chamfer_matrix(a, b)
    for i, p in enumerate(a):
        for j, q in enumerate(b):
            d = np.linalg.norm(p[:, None, :2] - q[None, :, :], axis=-1)
            expected = (d.min(1).mean() + d.min(0).mean()) / 2
            assert got[i, j] == pytest.approx(expected, abs=1e-5)  # float32


def test_the_gated_matrix_is_the_matrix_within_the_gate() -> None:
    rng = np.random.default_rng(1)
    a = [rng.normal(size=(20, 2)) * 3 + rng.uniform(-20, 20, 2) for _ in range(12)]
    b = [p + rng.normal(size=p.shape) * 0.5 for p in a[:8]] + [rng.normal(size=(19, 2))]
    full, gated = chamfer_matrix(a, b), gated_chamfer_matrix(a, b, 1.5)
    within = full <= 1.5
    assert within.any() and (~within).any()
    np.testing.assert_allclose(gated[within], full[within], atol=1e-9)
    assert (gated[~within] >= 1e6).all()


def test_align_order_finds_the_shift_and_direction_of_a_ring() -> None:
    ring = np.array([[0, 0], [2, 0], [2, 1], [1, 2], [0, 1]], dtype=float)
    np.testing.assert_array_equal(align_order(np.roll(ring[::-1], 2, axis=0), ring, True), ring)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"max_chamfer_m": 0},
        {"birth_hits": 0},
        {"death_misses": 0},
        {"smoothing": 1},
        {"hold_misses": 8, "death_misses": 8},
    ],
)
def test_params_are_checked(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        TrackerParams(**kwargs)


def test_held_tracks_stay_published_where_they_are_and_tentative_ones_wait() -> None:
    """The node's rules: an element missed for a set stays in the published set, at its
    place in odom seen from the new pose; a new element is published from its second set."""
    tracker = ElementTracker(TrackerParams(birth_hits=2, death_misses=3, hold_misses=2))
    poses = [yaw_pose(2.0 * i, 0.0, 0.0) for i in range(6)]
    names = [["left", "right"], ["left", "right"], ["left"], ["left"], ["left"], ["left"]]
    published = []
    for T, seen in zip(poses, names, strict=True):
        classes = [int(WORLD[n][0]) for n in seen]
        result = tracker.update(classes, [to_ego(T, WORLD[n][1]) for n in seen], None, T)
        keep = result.ids != 0 if result.keep is None else result.keep
        assert keep.tolist() == (result.ids != 0).tolist()
        published.append(sorted(result.ids[keep].tolist() + [t.id for t in result.held]))
        for track, pts in zip(result.held, result.held_pts_ego, strict=True):
            assert track.id == 2  # right, held where it is in odom
            np.testing.assert_allclose(pts, to_ego(T, WORLD["right"][1]), atol=0.3)
    # nothing before the second set; right held for two sets, then gone after its third miss
    assert published == [[], [1, 2], [1, 2], [1, 2], [1], [1]]


def test_tracks_stay_bounded_by_the_elements_per_set_and_death_misses() -> None:
    """Noise: 50 new elements every set, none seen again: the tracker keeps at most
    what one set brings times death_misses (tentative ones go at their first miss)."""
    rng = np.random.default_rng(3)
    for params in (PER_SET, TrackerParams()):
        tracker = ElementTracker(params)
        for i in range(40):
            pts = [line_odom(*rng.uniform(-200, 200, 4), k=20) + 1000.0 * i for _ in range(50)]
            tracker.update(rng.integers(0, 3, 50), pts)
            assert len(tracker.tracks) <= 50 * params.death_misses
        assert len(tracker.tracks) <= 50 * params.death_misses


def test_node_tracking_from_parameters_publishes_the_tracks_and_refuses_contradictions():
    """``MapTracking`` as the node builds it: with the published-tracks rules a missed
    element stays in the published map (its id, score order kept); contradicting
    parameters are one-line errors."""
    from maptr_ros.ros.element_tracking import tracking_from_params
    from maptr_ros.ros.messages import OutputMap
    from maptr_ros.ros.node_params import PARAMETERS, NodeParameterError
    from maptr_ros.ros.tf_buffer import TransformError

    class NoTf:
        def lookup(self, *args, **kwargs):
            raise TransformError("unknown_frame", "no odom")

    values = {spec.name: spec.default for spec in PARAMETERS}
    values.update(tracking_birth_hits=1, tracking_hold_misses=2, local_map=True)
    tracking = tracking_from_params(values.__getitem__, NoTf())
    lines = [np.c_[line_odom(0, y, 20, y), np.zeros(20)] for y in (0.0, 5.0)]

    def out_map(pts, scores):
        return OutputMap(
            1, "base_link", "m", (), 0.0, np.zeros(len(pts), np.int64),
            np.array(scores, np.float32), np.zeros(len(pts), bool), np.concatenate(pts),
            np.arange(len(pts) + 1) * 20,
        )  # fmt: skip

    first = tracking.track(out_map(lines, [0.9, 0.4]))
    second = tracking.track(out_map(lines[1:], [0.3]))  # the 0.9 line missed: held
    assert first.ids.tolist() == [1, 2]
    assert second.ids.tolist() == [1, 2] and second.scores.tolist() == pytest.approx([0.9, 0.3])
    np.testing.assert_allclose(second.element_points(0), lines[0])
    assert tracking.local_map_output(second) is None  # no pose: no local map
    assert tracking.counters()["tracking_no_tf"] == 2
    for bad in ({"tracking_hold_misses": 8}, {"tracking": False}):
        with pytest.raises(NodeParameterError):
            tracking_from_params({**values, **bad}.__getitem__, NoTf())


def test_rules_from_text_as_the_node_names_them() -> None:
    from maptr_ros.tracking import rules_from_text

    rules = rules_from_text(["birth_hits=2", "smoothing=0.3", "publish_tentative=false"])
    assert (rules.birth_hits, rules.smoothing, rules.publish_tentative) == (2, 0.3, False)
    assert rules.death_misses == TrackerParams().death_misses
    for bad in (["birth=2"], ["birth_hits=two"], ["publish_tentative=yes"], ["hold_misses=99"]):
        with pytest.raises(ValueError, match=r"tracking rule|hold_misses"):
            rules_from_text(bad)
