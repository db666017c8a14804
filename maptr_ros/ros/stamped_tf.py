"""Transforms at a camera set's stamp, as tf2 gives them, with a counted fallback to the newest.

``StampedTf.at(target, source, stamp_ns, deadline)`` asks the TF lookup for
``T_target_from_source`` at the images' stamp, waiting until ``deadline`` (one bounded
``tf_timeout`` per camera set, shared by all the set's lookups) for TF that covers it; the
lookup interpolates between the transforms around the stamp. When TF still does not cover
the stamp (it lags by more than the timeout, or the stamp is older than its history) the
newest transform is used instead: counted in ``tf_newest_fallback`` for ``/diagnostics``
and said once through ``report``. A frame TF does not have, or frames it does not connect,
raise ``TransformError`` as the lookup does. Free of rclpy.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from maptr_ros.ros.tf_buffer import Transform, TransformError

#: ``report(kind, message)``: how TF-fed inputs (this, the extrinsics, the can_bus) say a
#: change of where their transforms come from, once per change.
Reporter = Callable[[str, str], None]


def no_report(kind: str, message: str) -> None:
    """The default reporter: tells nobody."""


#: How long a camera set waits for TF that covers its stamp, seconds (the node's
#: ``tf_timeout``).
TF_TIMEOUT_S = 0.1


class StampedTf:
    """Lookups at a stamp with a bounded wait, falling back to the newest transform.

    Args:
        lookup: a TF lookup (``lookup(target, source, stamp_ns, timeout_s) -> Transform``).
        timeout_s: the wait of one camera set for TF that covers its stamp.
        report: told once, the first time a lookup falls back to the newest transform
            (kind ``tf_newest_fallback``).
    """

    def __init__(self, lookup: Any, timeout_s: float = TF_TIMEOUT_S, report: Reporter = no_report):
        self.lookup = lookup
        self.timeout_s = float(timeout_s)
        self._report = report
        self._lock = threading.Lock()
        self._fallbacks = 0

    def deadline(self) -> float:
        """The ``time.monotonic()`` until which a camera set starting now waits for TF."""
        return time.monotonic() + self.timeout_s

    def at(self, target: str, source: str, stamp_ns: int, deadline: float) -> Transform:
        """``T_target_from_source`` at ``stamp_ns``, interpolated; the newest transform when
        TF has not covered the stamp by ``deadline``. Raises TransformError (unknown or
        unconnected frames)."""
        remaining = max(0.0, deadline - time.monotonic())
        try:
            return self.lookup.lookup(target, source, stamp_ns, remaining)
        except TransformError as exc:
            if exc.kind != "extrapolation":
                raise
            problem = str(exc)
        newest = self.lookup.lookup(target, source, None, 0.0)
        with self._lock:
            self._fallbacks += 1
            first = self._fallbacks == 1
        if first:
            self._report(
                "tf_newest_fallback",
                f"TF does not cover the images' stamp {stamp_ns * 1e-9:.3f} s within "
                f"tf_timeout {self.timeout_s:g} s ({problem}): using the newest transform of "
                f"{source} in {target}, which puts the map where the vehicle was then; counted "
                "in tf_newest_fallback (said once)",
            )
        return newest

    def counters(self) -> dict[str, int]:
        """``tf_newest_fallback``: lookups that used the newest transform, not the stamp's."""
        with self._lock:
            return {"tf_newest_fallback": self._fallbacks}
