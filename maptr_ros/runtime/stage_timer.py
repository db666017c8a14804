"""Stage timing inside one call: sequential, synchronised wall-clock timers around each stage
of the same forward pass, so that the stages of one call add up to that call's time.

Timing each stage in its own loop (the stage called alone, many times) measures a different
program: caches stay warm for the stage and the stage's inputs never come from the previous
stage. A ``StageTimer`` passed through ``Predictor.predict`` (and ``InferenceModel``) instead
times the stages of the real call. On CUDA every stage starts and ends with a device
synchronisation, so asynchronous kernels are charged to the stage that launched them.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator

import torch


class StageTimer:
    """Milliseconds per named stage of one call (stages add when entered twice).

    Args:
        device: the device the stages run on (synchronised around each stage if CUDA).
    """

    def __init__(self, device: torch.device | str = "cpu") -> None:
        self.device = torch.device(device)
        self.ms: dict[str, float] = {}
        self._start = time.perf_counter()

    def _sync(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time the block as stage ``name``."""
        self._sync()
        start = time.perf_counter()
        try:
            yield
        finally:
            self._sync()
            self.ms[name] = self.ms.get(name, 0.0) + (time.perf_counter() - start) * 1e3

    def elapsed_ms(self) -> float:
        """Milliseconds since the timer was made (the whole call, glue included)."""
        self._sync()
        return (time.perf_counter() - self._start) * 1e3


def stage(timer: StageTimer | None, name: str) -> contextlib.AbstractContextManager:
    """``timer.stage(name)``, or a no-op when there is no timer."""
    return contextlib.nullcontext() if timer is None else timer.stage(name)
