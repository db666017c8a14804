"""Soak benchmark: the mapper's memory over a long drive (``maptr-soak``).

The camera driver (``maptr_ros.bench.camera_driver``, its own process) streams six raw
640x360 cameras at 10 Hz and drives ``base_link`` along ``odom``'s x axis at a few m/s; the
node (the ``mapper`` command, its own process) runs the shipped model with tracking and the
local map on, both in ``odom``, so tracks are born and end and the local map fills and is
pruned for the whole run. Every ``--interval`` seconds the benchmark reads the node's
resident set (``VmRSS`` of ``/proc/<pid>/status``) and the sizes its diagnostics report
(``tracking_tracks``, ``tracking_ids_issued``, ``local_map_elements``); it prints the
table, the growth over the last 20 minutes (the last two-thirds of a shorter run), the CPU
and a verdict against the bound (10 MiB). The resident set swings by several MiB from
sample to sample (images and tensors in flight), so the growth is the least-squares trend
of the window's samples times its length; the first and last samples are shown beside
it. The rows come as they are sampled::

    maptr-soak --minutes 30

Both processes run on a ROS graph of their own (``maptr_ros.ros.graph_isolation``).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from tqdm import tqdm

from maptr_ros.bag.replay import stop_process
from maptr_ros.errors import MaptrError, report_error
from maptr_ros.ros.graph_isolation import isolate_graph
from maptr_ros.runtime.cpu_features import detect_cpu_features

#: The acceptance bound (issue #43): growth of the resident set after warm-up.
GROWTH_BOUND_MIB = 10.0
#: The growth is measured over this much of the end of the run, or ``GROWTH_SHARE`` of it.
GROWTH_WINDOW_S = 20 * 60.0
GROWTH_SHARE = 2.0 / 3.0


class SoakError(MaptrError, RuntimeError):
    """The node or the driver did not start or died during the soak."""


@dataclass(frozen=True)
class Sample:
    """One reading: seconds since the node started, its resident set, the diagnostics'
    sizes (-1: not reported yet) and the results processed so far."""

    t_s: float
    rss_mib: float
    tracks: int
    ids_issued: int
    local_map_elements: int
    processed: int


def rss_mib(pid: int) -> float:
    """The resident set of process ``pid`` (``VmRSS``), MiB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    msg = f"process {pid} reports no VmRSS"
    raise SoakError(msg)


def growth_window(samples: Sequence[Sample], duration_s: float) -> list[Sample]:
    """The samples of the growth window: the last 20 minutes of the run, or its last
    two-thirds if it is shorter than 30 minutes."""
    window_s = min(GROWTH_WINDOW_S, GROWTH_SHARE * duration_s)
    start_s = samples[-1].t_s - window_s
    return [s for s in samples if s.t_s >= start_s]


def trend_growth_mib(window: Sequence[Sample]) -> float:
    """The resident set's growth over ``window``: its least-squares slope times the
    window's length, MiB (0 for fewer than two samples)."""
    if len(window) < 2:
        return 0.0
    t = np.array([s.t_s for s in window])
    slope, _ = np.polyfit(t - t[0], np.array([s.rss_mib for s in window]), 1)
    return float(slope * (t[-1] - t[0]))


class DiagnosticsWatch:
    """The newest values of the mapper's ``/diagnostics`` status, received on a thread."""

    def __init__(self) -> None:
        self.node = rclpy.create_node("maptr_soak")
        self.values: dict[str, str] = {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_message, 10)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on_message(self, message: DiagnosticArray) -> None:
        for status in message.status:
            if status.name.startswith("mapper"):
                self.values = {kv.key: kv.value for kv in status.values}

    def number(self, key: str) -> int:
        """An integer value of the newest status (-1 if absent)."""
        try:
            return int(float(self.values[key]))
        except (KeyError, ValueError):
            return -1

    def close(self) -> None:
        """Stop receiving."""
        self.executor.shutdown(timeout_sec=1.0)
        self.thread.join(timeout=5.0)
        self.node.destroy_node()


def mapper_command(args: argparse.Namespace) -> list[str]:
    """The ``mapper`` command line of the soak: the normal CPU path, tracking and the local
    map in ``odom``."""
    script = Path(sys.executable).parent / "mapper"
    params = {
        "device": "cpu",
        "output_frame": "odom",
        "tracking": "true",
        "tracking_frame": "odom",
        "bev_frame": "lidar_top",
        "local_map": "true",
        "local_map_radius": str(args.local_map_radius),
        "local_map_max_elements": str(args.local_map_max_elements),
        "diagnostics_period": "1.0",
    }
    if args.checkpoint is not None:
        params["checkpoint"] = str(args.checkpoint.resolve())
    command = [str(script) if script.exists() else "mapper", "--ros-args"]
    for name, value in params.items():
        command += ["-p", f"{name}:={value}"]
    return command


class Driver:
    """The camera driver's process, commanded through its stdin."""

    def __init__(self, log, tf_rate_hz: float) -> None:
        command = [sys.executable, "-m", "maptr_ros.bench.camera_driver"]
        command += ["--tf-rate", str(tf_rate_hz)]
        self.process = subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log, text=True
        )

    def command(self, line: str) -> str:
        """Send one command; the driver's answer."""
        assert self.process.stdin is not None and self.process.stdout is not None
        if self.process.poll() is not None:
            msg = f"the camera driver exited ({self.process.returncode})"
            raise SoakError(msg)
        self.process.stdin.write(line + "\n")
        self.process.stdin.flush()
        return self.process.stdout.readline().strip()

    def stop(self) -> None:
        """Quit, then kill if it hangs."""
        with contextlib.suppress(BrokenPipeError, OSError, SoakError):
            self.command("quit")
        try:
            self.process.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


def soak(args: argparse.Namespace, log_dir: Path) -> list[Sample]:
    """Run the node and the driver for ``args.minutes``; the samples."""
    duration_s = args.minutes * 60.0
    samples: list[Sample] = []
    with (
        (log_dir / "mapper.log").open("w") as node_log,
        (log_dir / "driver.log").open("w") as driver_log,
    ):
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        node = subprocess.Popen(mapper_command(args), stdout=node_log, stderr=node_log, env=env)
        driver = Driver(driver_log, args.tf_rate)
        watch = DiagnosticsWatch()
        started = time.monotonic()
        try:
            driving = False
            progress = tqdm(total=round(duration_s), unit="s", desc="soak", leave=False)
            next_sample = started
            while True:
                now = time.monotonic()
                if not rclpy.ok():  # rclpy's SIGINT/SIGTERM handler shut the context down
                    raise KeyboardInterrupt
                if node.poll() is not None:
                    msg = f"the mapper exited ({node.returncode}); see {log_dir / 'mapper.log'}"
                    raise SoakError(msg)
                if not driving and watch.number("tracking_tracks") >= 0:
                    driver.command(f"drive {args.speed}")  # every command pauses the driver
                    driver.command("stream")
                    driving = True
                if now >= next_sample:
                    sample = Sample(
                        t_s=now - started,
                        rss_mib=rss_mib(node.pid),
                        tracks=watch.number("tracking_tracks"),
                        ids_issued=watch.number("tracking_ids_issued"),
                        local_map_elements=watch.number("local_map_elements"),
                        processed=watch.number("sets_processed"),
                    )
                    samples.append(sample)
                    progress.set_postfix(rss_mib=f"{sample.rss_mib:.0f}")
                    tqdm.write(table_row(sample), file=sys.stdout)
                    next_sample += args.interval
                    if sample.t_s >= duration_s:
                        break
                progress.update(round(min(now - started, duration_s)) - progress.n)
                time.sleep(min(0.5, max(0.0, next_sample - time.monotonic())))
            progress.close()
        finally:
            watch.close()
            driver.stop()
            stop_process(node, timeout_s=20.0)
    return samples


def print_header(args: argparse.Namespace) -> None:
    """The CPU, what runs, and the table's header."""
    print(f"CPU: {detect_cpu_features().model}")
    model = args.checkpoint or "the shipped model (models/maptr_default.pt)"
    print(
        f"mapper: {model}, tracking and local map in odom (radius "
        f"{args.local_map_radius} m, at most {args.local_map_max_elements} elements), "
        f"driving at {args.speed} m/s"
    )
    print(
        f"{'t (s)':>8} {'RSS (MiB)':>10} {'tracks':>7} {'ids issued':>11} {'local map':>10} "
        f"{'processed':>10}",
        flush=True,
    )


def table_row(s: Sample) -> str:
    """One sample as a row of the table."""
    return (
        f"{s.t_s:8.0f} {s.rss_mib:10.1f} {s.tracks:7d} {s.ids_issued:11d} "
        f"{s.local_map_elements:10d} {s.processed:10d}"
    )


def report(samples: Sequence[Sample], args: argparse.Namespace) -> bool:
    """Print the growth, the bounds and the verdict; whether the bound held."""
    window = growth_window(samples, args.minutes * 60.0)
    first, last = window[0], window[-1]
    growth = trend_growth_mib(window)
    minutes = (last.t_s - first.t_s) / 60.0
    peak_map = max(s.local_map_elements for s in samples)
    peak_tracks = max(s.tracks for s in samples)
    map_ok = peak_map <= args.local_map_max_elements
    print(
        f"growth: {growth:+.1f} MiB over the last {minutes:.1f} min (trend; samples "
        f"{first.rss_mib:.1f} -> {last.rss_mib:.1f} MiB, {min(s.rss_mib for s in window):.1f}"
        f" .. {max(s.rss_mib for s in window):.1f}); peak RSS "
        f"{max(s.rss_mib for s in samples):.1f} MiB"
    )
    if peak_map < 0:
        print("local map and tracks: not reported yet (the model was still loading)")
    else:
        print(
            f"largest local map: {peak_map} elements (bound {args.local_map_max_elements}); "
            f"most tracks: {peak_tracks}"
        )
    bounded = growth < GROWTH_BOUND_MIB and map_ok
    verdict = "PASS" if bounded else "FAIL"
    print(
        f"verdict: {verdict} (growth {growth:+.1f} MiB, bound {GROWTH_BOUND_MIB:.0f} MiB; "
        f"local map within its bound: {'yes' if map_ok else 'no'})"
    )
    return bounded


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0, help="length of the run (30)")
    parser.add_argument("--interval", type=float, default=10.0, help="seconds between samples")
    parser.add_argument("--checkpoint", type=Path, help="model (default: the shipped one)")
    parser.add_argument("--speed", type=float, default=5.0, help="vehicle speed, m/s (5)")
    parser.add_argument("--tf-rate", type=float, default=50.0, help="odom -> base_link, Hz")
    parser.add_argument("--local-map-radius", type=float, default=30.0, help="m (30)")
    parser.add_argument("--local-map-max-elements", type=int, default=300, help="(300)")
    parser.add_argument("--log-dir", type=Path, help="node and driver logs (default: temporary)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the soak benchmark (see the module docstring); 0 if the bound held, else 1."""
    args = _parser().parse_args(argv)
    isolate_graph()
    rclpy.init()
    try:
        with contextlib.ExitStack() as stack:
            if args.log_dir is None:
                log_dir = Path(stack.enter_context(tempfile.TemporaryDirectory()))
            else:
                log_dir = args.log_dir
                log_dir.mkdir(parents=True, exist_ok=True)
            print_header(args)
            samples = soak(args, log_dir)
            return 0 if report(samples, args) else 1
    except MaptrError as error:
        return report_error("maptr-soak", error, status=2)
    except KeyboardInterrupt:
        return 130
    finally:
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
