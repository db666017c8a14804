"""The node's memory: glibc's malloc arenas capped, and a trace for finding growth.

``limit_malloc_arenas``: glibc gives every thread that allocates (the executor, the
worker, the DDS middleware's threads, torch's) an arena of its own, up to 8 per core; the
~0.7 MB images and tensors freed by another thread than the one that made them fragment
them, and a node's resident set kept rising by a few MiB a minute for as long as it ran
(``maptr-soak``). With two arenas it levels off after warm-up.

``MAPTR_MEMORY_TRACE=SECONDS``: ``start_memory_trace`` starts ``tracemalloc`` and a thread
that every SECONDS logs the resident set, the garbage collector's object count and the ten
source lines whose live Python allocations grew most since the first report (one period
after start, past the model's loading). It slows the node (every allocation is traced):
a tool for a soak run, off by default.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import threading
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

#: The environment variable: seconds between reports; unset or empty: no tracing.
MEMORY_TRACE_ENV = "MAPTR_MEMORY_TRACE"
TOP_LINES = 10
#: The node's malloc arenas (glibc's default: 8 per core); ``MALLOC_ARENA_MAX`` overrides.
MALLOC_ARENAS = 2
_M_ARENA_MAX = -8  # glibc's mallopt parameter


def limit_malloc_arenas(arenas: int = MALLOC_ARENAS, environ=os.environ) -> bool:
    """Cap glibc's malloc arenas at ``arenas`` unless ``MALLOC_ARENA_MAX`` is set (glibc
    read it at start); call before threads start. Whether the cap was set (False off
    glibc)."""
    if environ.get("MALLOC_ARENA_MAX"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return bool(libc.mallopt(_M_ARENA_MAX, arenas))
    except (OSError, AttributeError):  # not glibc
        return False


def resident_mib() -> float:
    """This process's resident set (``VmRSS``), MiB; 0 where ``/proc`` is absent."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def start_memory_trace(log: Callable[[str], None], environ=os.environ) -> bool:
    """Start the reports if ``MAPTR_MEMORY_TRACE`` names a period; whether it did."""
    try:
        period_s = float(environ.get(MEMORY_TRACE_ENV, "") or 0.0)
    except ValueError:
        log(f"{MEMORY_TRACE_ENV}={environ[MEMORY_TRACE_ENV]!r} is not a number of seconds")
        return False
    if period_s <= 0:
        return False
    tracemalloc.start(4)
    threading.Thread(target=_report, args=(period_s, log), daemon=True).start()
    return True


def _report(period_s: float, log: Callable[[str], None]) -> None:
    time.sleep(period_s)  # past start-up: the model loaded, the imports done
    first = tracemalloc.take_snapshot()
    while True:
        time.sleep(period_s)
        snapshot = tracemalloc.take_snapshot()
        traced_mib = tracemalloc.get_traced_memory()[0] / 2**20
        lines = [
            f"memory: rss {resident_mib():.1f} MiB, python traced {traced_mib:.1f} MiB, "
            f"gc objects {len(gc.get_objects())}"
        ]
        for stat in snapshot.compare_to(first, "lineno")[:TOP_LINES]:
            lines.append(f"  {stat.size_diff / 1024:+.0f} KiB {stat.count_diff:+d}: {stat}")
        log("\n".join(lines))
