"""Thread-safe counters, rates and latency percentiles for the node's diagnostics."""

from __future__ import annotations

import threading
import time
from collections import Counter, OrderedDict, deque
from collections.abc import Sequence
from typing import Any

import numpy as np

#: How many recent results the latency percentiles are computed over.
LATENCY_WINDOW = 200


class NodeStats:
    """Counts events (bad messages by kind, fallbacks) and latencies of processed sets.

    What becomes of every camera set is counted by the mailbox (``maptr_ros.ros.mailbox``).
    """

    def __init__(self, cameras: Sequence[str]) -> None:
        self._lock = threading.Lock()
        self._counts: Counter[str] = Counter()
        self._images: Counter[str] = Counter({c: 0 for c in cameras})
        self._inference_ms: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self._end_to_end_ms: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self._overhead_ms: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self._queued_ms: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self._node_cpu_ms: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self._path_cpu_ms: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self._image_times: deque[float] = deque(maxlen=LATENCY_WINDOW * 6)
        self._result_times: deque[float] = deque(maxlen=LATENCY_WINDOW)

    def count(self, kind: str, n: int = 1) -> None:
        """Add ``n`` to the counter ``kind``."""
        with self._lock:
            self._counts[kind] += n

    def count_image(self, camera: str) -> None:
        """One image message arrived from ``camera``."""
        with self._lock:
            self._images[camera] += 1
            self._image_times.append(time.monotonic())

    def record_result(
        self, inference_ms: float, end_to_end_ms: float, queued_ms: float = 0.0
    ) -> None:
        """One camera set was processed and published.

        ``end_to_end_ms``: newest image of the set received to result published;
        ``queued_ms``: how long the set waited for the worker (busy with the previous set).
        The node's own overhead (decoding, synchronisation, messages, publishing) is the
        end-to-end time minus the predictor's ``inference_ms`` and the queueing.
        """
        with self._lock:
            self._inference_ms.append(inference_ms)
            self._end_to_end_ms.append(end_to_end_ms)
            self._queued_ms.append(queued_ms)
            self._overhead_ms.append(end_to_end_ms - inference_ms - queued_ms)
            self._result_times.append(time.monotonic())

    def record_node_cpu(self, cpu_ms: float, path_cpu_ms: float) -> None:
        """The CPU time the node's own threads spent on one processed set, inference left
        out. ``cpu_ms``: all of it, the image callbacks of its frames (decoding,
        synchronisation) and the worker's work around the network (extrinsics, can_bus,
        messages, publishing). ``path_cpu_ms``: the part between the newest image's arrival
        and the result's publication (the callback of the image that completed the set,
        and the worker's part), which is what the node adds to the latency. Thread CPU
        time, so both are the node's own cost whatever else loads the machine."""
        with self._lock:
            self._node_cpu_ms.append(cpu_ms)
            self._path_cpu_ms.append(path_cpu_ms)

    def snapshot(self) -> dict[str, object]:
        """All counters, per-camera image counts, rates (Hz) and latency p50/p99 (ms)."""
        with self._lock:
            values: dict[str, object] = dict(sorted(self._counts.items()))
            for camera, n in self._images.items():
                values[f"images_{camera}"] = n
            values["rate_in_hz"] = round(_rate(self._image_times), 2)
            values["rate_out_hz"] = round(_rate(self._result_times), 2)
            for name, samples in (
                ("inference_ms", self._inference_ms),
                ("end_to_end_ms", self._end_to_end_ms),
                ("overhead_ms", self._overhead_ms),
                ("queued_ms", self._queued_ms),
                ("node_cpu_ms", self._node_cpu_ms),
                ("node_path_cpu_ms", self._path_cpu_ms),
            ):
                if samples:
                    p50, p99 = np.percentile(np.asarray(samples), [50, 99])
                    values[f"{name}_p50"] = round(float(p50), 2)
                    values[f"{name}_p99"] = round(float(p99), 2)
        return values


class SetCpuTime:
    """Thread CPU time of the image callbacks, gathered per camera set: each image's
    callback adds its time under (camera, stamp); the set that completes collects those of
    its frames, and apart the time of the image whose callback completed it; the worker
    takes both when it processes the set. Entries of images and sets that never get that
    far are forgotten oldest first (``max_pending``)."""

    def __init__(self, max_pending: int = 256) -> None:
        self._lock = threading.Lock()
        self._images: OrderedDict[tuple[str, int], int] = OrderedDict()
        self._sets: OrderedDict[int, tuple[int, int]] = OrderedDict()
        self.max_pending = max_pending

    def add_image(self, camera: str, stamp_ns: int, cpu_ns: int) -> None:
        """One image callback of ``camera`` for the image stamped ``stamp_ns`` took ``cpu_ns``."""
        with self._lock:
            key = (camera, stamp_ns)
            self._images[key] = self._images.get(key, 0) + cpu_ns
            while len(self._images) > self.max_pending:
                self._images.popitem(last=False)

    def complete(self, camera_set: Any, completing_cpu_ns: int) -> None:
        """``camera_set`` (``frames`` with ``camera`` and ``stamp_ns``) was formed by an
        image callback that took ``completing_cpu_ns`` up to then."""
        with self._lock:
            total = sum(self._images.pop((f.camera, f.stamp_ns), 0) for f in camera_set.frames)
            self._sets[camera_set.stamp_ns] = (total, completing_cpu_ns)
            while len(self._sets) > self.max_pending:
                self._sets.popitem(last=False)

    def take(self, stamp_ns: int) -> tuple[int, int]:
        """The image callbacks' CPU time of the set stamped ``stamp_ns``, all of them and
        the completing one's, in ns ((0, 0) if unknown)."""
        with self._lock:
            return self._sets.pop(stamp_ns, (0, 0))


def _rate(times: deque[float], window_s: float = 5.0) -> float:
    now = time.monotonic()
    recent = [t for t in times if now - t <= window_s]
    if len(recent) < 2:
        return 0.0
    return (len(recent) - 1) / max(recent[-1] - recent[0], 1e-6)
