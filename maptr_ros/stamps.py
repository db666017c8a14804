"""Pairing messages by header stamp: the nearest stamp within a window."""

from __future__ import annotations

import numpy as np


def nearest_stamp(sorted_stamps: np.ndarray, stamp: int, window_ns: int) -> int | None:
    """The index of the stamp nearest ``stamp`` in ``sorted_stamps`` (ascending, ns), or
    None when none is within ``window_ns`` of it (or there are none).

    Of two stamps equally near, the earlier wins; of equal stamps, the first.
    """
    if len(sorted_stamps) == 0:
        return None
    right = int(np.searchsorted(sorted_stamps, stamp, side="left"))
    candidates = [j for j in (right - 1, right) if 0 <= j < len(sorted_stamps)]
    best = min(candidates, key=lambda j: abs(int(sorted_stamps[j]) - stamp))
    best = int(np.searchsorted(sorted_stamps, sorted_stamps[best], side="left"))
    return best if abs(int(sorted_stamps[best]) - stamp) <= window_ns else None
