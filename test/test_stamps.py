"""Nearest-stamp pairing (``maptr_ros.stamps``), as the bag tools pair frames."""

from __future__ import annotations

import numpy as np

from maptr_ros.stamps import nearest_stamp

STAMPS = np.array([100, 200, 200, 400], dtype=np.int64)


def test_the_nearest_stamp_within_the_window_is_chosen():
    assert nearest_stamp(STAMPS, 90, 50) == 0
    assert nearest_stamp(STAMPS, 390, 50) == 3
    assert nearest_stamp(STAMPS, 1000, 10**6) == 3  # past the end
    assert nearest_stamp(STAMPS, -5, 10**6) == 0  # before the start


def test_ties_go_to_the_earlier_stamp_and_the_first_of_equal_ones():
    assert nearest_stamp(STAMPS, 150, 100) == 0  # 100 and 200 equally near
    assert nearest_stamp(STAMPS, 210, 100) == 1  # the first of the two 200s
    assert nearest_stamp(STAMPS, 300, 100) == 1  # 200 and 400 equally near


def test_nothing_within_the_window_or_no_stamps_is_none():
    assert nearest_stamp(STAMPS, 300, 99) is None
    assert nearest_stamp(STAMPS, 300, 100) == 1  # the window is inclusive
    assert nearest_stamp(np.zeros(0, dtype=np.int64), 300, 10**9) is None


def test_it_agrees_with_the_brute_force_search():
    rng = np.random.default_rng(0)
    stamps = np.sort(rng.integers(0, 1000, 50))
    for stamp in rng.integers(-100, 1100, 200):
        want = int(np.argmin(np.abs(stamps - stamp)))
        got = nearest_stamp(stamps, int(stamp), 10**9)
        assert got == want
        assert nearest_stamp(stamps, int(stamp), 0) == (want if stamps[want] == stamp else None)
