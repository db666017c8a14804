"""Arc-length resampling, clipping to the range, and the permutation groups."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import LineString, Point, Polygon

from maptr_ros.geometry import (
    PERMUTATION_FILL,
    PermutationGroup,
    is_closed,
    max_permutations,
    padded_permutation_group,
    permutation_group,
    polyline_length,
    resample_polyline,
    signed_area,
)


def _square_ring(n: int = 20) -> np.ndarray:
    square = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 2.0], [0.0, 2.0], [0.0, 0.0]])
    return resample_polyline(square, n)


def test_resample_is_even_and_keeps_the_ends():
    pts = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0], [10.0, 4.0]])
    res = resample_polyline(pts, 20)
    assert res.shape == (20, 2)
    np.testing.assert_allclose(res[[0, -1]], pts[[0, -1]])
    steps = np.linalg.norm(np.diff(res, axis=0), axis=1)
    # Points lie on the line at equal arc length; straight steps are equal except at corners.
    line = LineString(pts)
    offsets = [line.project(Point(p)) for p in res]
    np.testing.assert_allclose(np.diff(offsets), polyline_length(pts) / 19, atol=1e-9)
    assert steps.max() <= polyline_length(pts) / 19 + 1e-9
    assert max(line.distance(Point(p)) for p in res) < 1e-9


def test_resample_degenerate_and_bad_input():
    same = resample_polyline(np.array([[1.0, 2.0], [1.0, 2.0]]), 5)
    np.testing.assert_array_equal(same, np.tile([1.0, 2.0], (5, 1)))
    with pytest.raises(ValueError, match="shape"):
        resample_polyline(np.zeros((0, 2)))


def test_resampled_ring_stays_closed():
    ring = _square_ring()
    assert is_closed(ring)
    assert signed_area(ring[:-1]) > 0  # counter-clockwise square
    assert np.isclose(abs(signed_area(ring[:-1])), 8.0, rtol=0.05)


@pytest.mark.parametrize(
    ("group", "closed", "size"),
    [
        ("full", True, 38),
        ("v2", True, 19),
        ("fixed", True, 1),
        ("full", False, 2),
        ("v2", False, 2),
        ("fixed", False, 1),
    ],
)
def test_group_sizes(group, closed, size):
    pts = _square_ring() if closed else resample_polyline(np.array([[0.0, 0], [5, 1]]), 20)
    orders = permutation_group(pts, closed, group)
    assert orders.shape == (size, 20, 2)
    padded, mask = padded_permutation_group(pts, closed, group)
    assert padded.shape == (max_permutations(20, group), 20, 2)
    assert mask.sum() == size and mask[:size].all()
    np.testing.assert_array_equal(padded[:size], orders)
    assert np.all(padded[~mask] == PERMUTATION_FILL)


@pytest.mark.parametrize("group", list(PermutationGroup))
def test_every_member_describes_the_same_shape(group):
    ring = _square_ring()
    shape = Polygon(ring)
    orders = permutation_group(ring, True, group)
    assert len({tuple(map(tuple, o.round(9))) for o in orders}) == len(orders)  # all distinct
    for order in orders:
        assert is_closed(order)
        # Same vertex set and same polygon: symmetric difference of zero area.
        np.testing.assert_allclose(
            np.unique(order.round(9), axis=0), np.unique(ring.round(9), axis=0)
        )
        assert Polygon(order).symmetric_difference(shape).area < 1e-9
        # Consecutive points stay neighbours on the ring (a rotation or a reflection).
        assert np.allclose(
            np.sort(np.linalg.norm(np.diff(order, axis=0), axis=1)),
            np.sort(np.linalg.norm(np.diff(ring, axis=0), axis=1)),
        )
    line = resample_polyline(np.array([[0.0, 0.0], [5.0, 1.0], [6.0, 4.0]]), 20)
    for order in permutation_group(line, False, group):
        assert LineString(order).hausdorff_distance(LineString(line)) < 1e-9


def test_v2_rings_are_clockwise_and_full_has_both():
    ring = _square_ring()
    v2 = permutation_group(ring, True, "v2")
    assert all(signed_area(o[:-1]) < 0 for o in v2)
    full = permutation_group(ring, True, "full")
    areas = np.array([signed_area(o[:-1]) for o in full])
    assert (areas > 0).sum() == (areas < 0).sum() == 19
    np.testing.assert_array_equal(full[0], ring)  # the stored order first


def test_clip_to_the_range_leaves_ring_open_or_closed():
    # The data pipeline's clipping: rings inside the grown box stay closed, cut rings open.
    from maptr_ros.data.map_gt import contours

    inside = Polygon([(-2, 10), (2, 10), (2, 14), (-2, 14)])
    across = Polygon([(-2, 28), (2, 28), (2, 34), (-2, 34)])
    box_in = Polygon([(-14.8, -29.8), (14.8, -29.8), (14.8, 29.8), (-14.8, 29.8)])
    lines = contours([inside, across], box_in)
    closed = [ln for ln in lines if ln.is_closed]
    opened = [ln for ln in lines if not ln.is_closed]
    assert len(closed) == 1 and len(opened) == 1
    coords = np.asarray(opened[0].coords)
    np.testing.assert_allclose(coords[[0, -1], 1], 29.8)  # cut at the box edge, merged in one
    assert np.all(coords[:, 1] <= 29.8 + 1e-9)
