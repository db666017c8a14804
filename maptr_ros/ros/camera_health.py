"""Per-camera loss: images received against the other cameras, and gaps in the stamps.

Large raw images over a lossy path (a best-effort subscription, Fast DDS's default UDP
transport fragmenting 700 kB messages) get lost one camera at a time, silently. For each
camera ``CameraHealth`` counts the images received in a sliding window and compares them to
the median of the other cameras; a camera below ``BEHIND_RATIO`` of the others is named in a
warning with the likely cause and the fixes. It also finds gaps in each camera's stamps
against the rig's frame period (the median stamp step over all cameras): a gap of k periods
is k - 1 images sent but not received. Pauses longer than ``MAX_GAP_S`` are a silent camera,
not loss (the synchroniser reports those).
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

#: A camera receiving fewer than this share of the other cameras' images is behind.
BEHIND_RATIO = 0.8
#: The window the counts are compared over, seconds.
WINDOW_S = 5.0
#: The other cameras need this many images in the window for a verdict.
MIN_IMAGES = 5
#: No verdict before the cameras have been watched this long, seconds (start-up, a QoS
#: change re-subscribing the cameras one after the other).
MIN_WATCH_S = 3.0
#: A stamp step longer than this is a pause, not lost images, seconds.
MAX_GAP_S = 1.0

FIXES = (
    "subscribe reliable (input_qos:=reliable, or input_qos:=auto with a reliable driver), "
    "send compressed images (input_type:=compressed), or run driver and node with "
    "FASTDDS_BUILTIN_TRANSPORTS=LARGE_DATA"
)


@dataclass
class _Camera:
    arrivals: deque[int] = field(default_factory=deque)  # received, ns (monotonic)
    steps: deque[int] = field(default_factory=lambda: deque(maxlen=50))  # stamp steps, ns
    last_stamp_ns: int | None = None
    gaps: int = 0
    missing: int = 0


class CameraHealth:
    """Counts each camera's images and stamp gaps; names cameras far behind the others.

    Args:
        cameras: the camera names.
        window_s: the comparison window, seconds.
        behind_ratio: the share of the others' images under which a camera is behind.
    """

    def __init__(
        self,
        cameras: Sequence[str],
        window_s: float = WINDOW_S,
        behind_ratio: float = BEHIND_RATIO,
    ) -> None:
        self.cameras = list(cameras)
        self.window_ns = int(window_s * 1e9)
        self.behind_ratio = behind_ratio
        self._state = {c: _Camera() for c in self.cameras}
        self._first_ns: int | None = None
        self._lock = threading.Lock()

    def on_image(self, camera: str, stamp_ns: int, received_ns: int) -> None:
        """An image of ``camera`` stamped ``stamp_ns`` arrived at ``received_ns`` (monotonic)."""
        with self._lock:
            state = self._state.get(camera)
            if state is None:
                return
            if self._first_ns is None:
                self._first_ns = received_ns
            state.arrivals.append(received_ns)
            while state.arrivals and state.arrivals[0] < received_ns - self.window_ns:
                state.arrivals.popleft()
            previous, state.last_stamp_ns = state.last_stamp_ns, stamp_ns
            if previous is None or stamp_ns <= previous:
                return
            step = stamp_ns - previous
            period = self._period_ns()
            state.steps.append(step)
            if period and 1.5 * period < step <= MAX_GAP_S * 1e9:
                state.gaps += 1
                state.missing += round(step / period) - 1

    def _period_ns(self) -> float | None:
        """The rig's frame period: the median stamp step over every camera (lock held)."""
        steps = [s for state in self._state.values() for s in state.steps]
        return float(np.median(steps)) if len(steps) >= 3 else None

    def report(self, now_ns: int) -> tuple[dict[str, object], list[str]]:
        """Diagnostics values per camera (``rate_hz_``, ``stamp_gaps_``, ``images_missing_``)
        and one warning per camera far behind the others."""
        with self._lock:
            if self._first_ns is None:
                return {}, []
            watched_s = (now_ns - self._first_ns) * 1e-9
            span_s = min(self.window_ns, max(now_ns - self._first_ns, 1)) * 1e-9
            counts = {}
            for camera, state in self._state.items():
                counts[camera] = sum(1 for t in state.arrivals if t >= now_ns - self.window_ns)
            values: dict[str, object] = {}
            for camera, state in self._state.items():
                values[f"rate_hz_{camera}"] = round(counts[camera] / span_s, 2)
                values[f"stamp_gaps_{camera}"] = state.gaps
                values[f"images_missing_{camera}"] = state.missing
            warnings = []
            for camera in self.cameras:
                others = [n for c, n in counts.items() if c != camera]
                reference = float(np.median(others)) if others else 0.0
                mine = counts[camera]
                if watched_s < MIN_WATCH_S or reference < MIN_IMAGES:
                    continue  # too early for a verdict
                if mine == 0 or mine >= self.behind_ratio * reference:
                    continue  # silent (the synchroniser's business), or keeping up
                warnings.append(self._warning(camera, mine, reference, span_s))
            return values, warnings

    def _warning(self, camera: str, mine: int, reference: float, span_s: float) -> str:
        state = self._state[camera]
        lost = 1.0 - mine / reference
        text = (
            f"{camera} receives {mine / span_s:.1f} Hz, the other cameras {reference / span_s:.1f}"
            f" Hz ({lost:.0%} fewer images; {state.gaps} gaps in its stamps, about "
            f"{state.missing} images missing)"
        )
        cause = (
            "likely cause: large raw images over a lossy transport (unless the camera itself "
            "publishes slower)"
        )
        return f"{text}: {cause}. Fixes: {FIXES}"
