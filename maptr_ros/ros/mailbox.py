"""The one-slot mailbox between the camera callbacks and the inference worker, and its books.

A new camera set replaces one the worker has not claimed yet, which counts as dropped: the
newest set always wins and latency stays bounded when the network is slower than the
cameras. The mailbox also keeps the accounting of every set under one lock, so that any
snapshot satisfies, exactly::

    sets_formed = sets_processed + sets_dropped + inference_errors + sets_in_flight

where ``sets_in_flight`` is the set waiting in the slot plus the one being processed.
"""

from __future__ import annotations

import threading
import time

from maptr_ros.ros.camera_sync import CameraSet

#: The identity every snapshot satisfies (also written into ``/diagnostics``).
ACCOUNTING = "sets_formed = sets_processed + sets_dropped + inference_errors + sets_in_flight"


class LatestSetMailbox:
    """Hands the newest camera set to the worker; counts what becomes of every set."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._set: CameraSet | None = None
        self._put_ns = 0
        self._closed = False
        self._in_progress = 0
        self._formed = self._dropped = self._processed = self._failed = 0

    def put(self, camera_set: CameraSet) -> None:
        """A newly formed set; an unclaimed one it replaces counts as dropped."""
        with self._cond:
            self._formed += 1
            if self._set is not None:
                self._dropped += 1
            self._set, self._put_ns = camera_set, time.monotonic_ns()
            self._cond.notify()

    def take(self) -> tuple[CameraSet | None, float]:
        """Block until a set is there (returns it and its wait in ms) or the mailbox is
        closed (returns None). The set stays in flight until ``done``."""
        with self._cond:
            while self._set is None and not self._closed:
                self._cond.wait()
            camera_set, self._set = self._set, None
            if camera_set is not None:
                self._in_progress += 1
            return camera_set, (time.monotonic_ns() - self._put_ns) * 1e-6

    def done(self, ok: bool) -> None:
        """The set last taken was published (``ok``) or failed."""
        with self._cond:
            self._in_progress -= 1
            if ok:
                self._processed += 1
            else:
                self._failed += 1
            self._cond.notify_all()

    def drain(self, timeout_s: float) -> bool:
        """Drop the set waiting (counted as dropped) and wait up to ``timeout_s`` for the one
        in progress; True when none is left in progress."""
        with self._cond:
            if self._set is not None:
                self._set = None
                self._dropped += 1
            return self._cond.wait_for(lambda: self._in_progress == 0, timeout_s)

    def close(self) -> None:
        """Wake the worker for good: ``take`` returns None from now on."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def accounting(self) -> dict[str, int]:
        """The counters of ``ACCOUNTING``, read together."""
        with self._cond:
            in_flight = self._in_progress + (self._set is not None)
            return {
                "sets_formed": self._formed,
                "sets_processed": self._processed,
                "sets_dropped": self._dropped,
                "inference_errors": self._failed,
                "sets_in_flight": in_flight,
            }
