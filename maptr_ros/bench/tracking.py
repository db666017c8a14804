"""The element tracker's figures: its cost per set, and its ids on recorded outputs.

Run ``python -m maptr_ros.bench.tracking`` for the cost: milliseconds per set of
``ElementTracker.update`` (and of the node's whole ``MapTracking.track``, TF lookup and
output map included) on a synthetic drive of 50 elements, p50 / p99 / max, wall clock and
the thread's CPU time (the wall clock's tail is the machine's load, not the tracker).

Run ``python -m maptr_ros.bench.tracking --outputs OUT --bag IN --frame map`` for what the
ids do on a recorded output bag (``maptr-bag offline`` or a replay's recording; ``IN`` the bag
with the ``/tf`` it was computed from), frame pair by frame pair. Each set's elements are
matched to the previous set's (one assignment per class on the Chamfer distance in the fixed
frame ``--frame``, pairs within ``--match`` metres), independently of the tracker:

* consistency: the share of a set's elements that have such a counterpart in the set before;
* ids kept: the share of those pairs whose two elements carry the same id (not 0);
* id switches: the pairs whose ids differ (a new id, or 0, for an element seen again).

With ``--smoothing`` (or other ``--birth-hits`` / ``--death-misses`` / ``--max-chamfer``) the
outputs are tracked again with those rules before the figures (the recorded ids are then
not the ones measured); without, the recorded ids are measured and re-tracking with the
node's rules is checked to reproduce them.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from maptr_ros.bag.io import ReadReport, read_bag
from maptr_ros.classes import MapClass
from maptr_ros.frames import make_transform
from maptr_ros.ros.element_tracking import MapTracking
from maptr_ros.ros.messages import OutputMap, stamp_to_ns
from maptr_ros.ros.tf_buffer import TransformBuffer, TransformError
from maptr_ros.ros.topics import ELEMENTS_TOPIC, TF_STATIC_TOPIC, TF_TOPIC
from maptr_ros.tracking import ElementTracker, TrackerParams, chamfer_matrix


def synthetic_drive(sets: int, elements: int = 50, seed: int = 0):
    """``sets`` of ``(class_ids (N,), pts_base list of (20 or 19, 3), closed (N,),
    T_odom_from_base (4, 4))``: static lines (30 m) and crossings (4 x 6 m) packed into one
    60 x 30 m window (as dense as a full network output), all seen from a car at 10 m/s
    with 10 Hz sets and 5 cm of noise per point."""
    rng = np.random.default_rng(seed)
    classes = rng.choice([MapClass.DIVIDER, MapClass.PED_CROSSING, MapClass.BOUNDARY], elements)
    world = []
    for c in classes:
        if c == MapClass.PED_CROSSING:
            x, y = rng.uniform(-30, 26), rng.uniform(-15, 9)
            ring = np.array([[x, y], [x + 4, y], [x + 4, y + 6], [x, y + 6], [x, y]], float)
            edges = [np.linspace(ring[i], ring[i + 1], 6)[:-1] for i in range(4)]
            pts = np.concatenate(edges)[:19]
        else:
            y, x = rng.uniform(-15, 15), rng.uniform(-30, 0)
            pts = np.stack([np.linspace(x, x + 30, 20), np.full(20, y)], axis=1)
        world.append(np.concatenate([pts, np.zeros((len(pts), 1))], axis=1))
    closed = classes == MapClass.PED_CROSSING
    out = []
    for i in range(sets):
        T = make_transform(np.eye(3), np.array([1.0 * i, 0.0, 0.0]))
        T_inv = np.linalg.inv(T)
        pts = [p @ T_inv[:3, :3].T + T_inv[:3, 3] + rng.normal(0, 0.05, p.shape) for p in world]
        out.append((classes.astype(np.int64), pts, closed, T))
    return out


def time_tracker(sets: int = 2000, elements: int = 50) -> dict[str, np.ndarray]:
    """Milliseconds per set, wall clock and the thread's CPU time, of
    ``ElementTracker.update`` and of ``MapTracking.track``."""
    drive = synthetic_drive(sets, elements)
    tracker = ElementTracker()
    update_ms, update_cpu_ms = [], []
    for class_ids, pts, closed, T in drive:
        start, cpu = time.perf_counter(), time.thread_time()
        tracker.update(class_ids, pts, closed, T)
        update_cpu_ms.append((time.thread_time() - cpu) * 1e3)
        update_ms.append((time.perf_counter() - start) * 1e3)
    buffer = _LatestPose()
    tracking = MapTracking(buffer, "odom", wait_s=0.0)
    track_ms, track_cpu_ms = [], []
    for i, (class_ids, pts, closed, T) in enumerate(drive):
        buffer.matrix = T
        lengths = np.array([len(p) for p in pts])
        out = OutputMap(
            stamp_ns=i, frame_id="base_link", model_id="", cameras=(), inference_ms=0.0,
            class_ids=class_ids, scores=np.ones(len(pts), np.float32), closed=closed,
            pts_out=np.concatenate(pts), starts=np.concatenate([[0], np.cumsum(lengths)]),
        )  # fmt: skip
        start, cpu = time.perf_counter(), time.thread_time()
        tracking.track(out)
        track_cpu_ms.append((time.thread_time() - cpu) * 1e3)
        track_ms.append((time.perf_counter() - start) * 1e3)
    return {
        "ElementTracker.update (wall)": np.array(update_ms),
        "ElementTracker.update (cpu)": np.array(update_cpu_ms),
        "MapTracking.track (wall)": np.array(track_ms),
        "MapTracking.track (cpu)": np.array(track_cpu_ms),
    }


class _LatestPose:
    """A TF lookup that answers one pose (the benchmark's, without a TF tree)."""

    matrix = np.eye(4)

    def lookup(self, target: str, source: str, stamp_ns: int, timeout_s: float = 0.0):
        return self

    @property
    def rotation_wxyz(self) -> np.ndarray:
        return np.array([1.0, 0.0, 0.0, 0.0])


@dataclass(frozen=True)
class Frame:
    """One recorded set: its elements (points ``(K, 3)`` metres in ``base_link``) and ids."""

    stamp_ns: int
    class_ids: np.ndarray
    ids: np.ndarray
    closed: np.ndarray
    pts_base: list[np.ndarray]


@dataclass(frozen=True)
class IdFigures:
    """What the ids do over a bag's frame pairs (see the module docstring)."""

    frames: int
    elements: int  # in every frame but the first
    seen_again: int  # with a counterpart in the frame before
    ids_kept: int
    id_switches: int
    distinct_ids: int

    def format(self) -> str:
        """The figures as lines of text."""
        return "\n".join(
            [
                f"frames {self.frames}, elements after the first frame {self.elements}",
                f"frame-to-frame consistency {100 * self.seen_again / max(self.elements, 1):.1f} %"
                f" ({self.seen_again} of {self.elements} seen in the frame before)",
                f"ids kept {100 * self.ids_kept / max(self.seen_again, 1):.1f} % "
                f"({self.ids_kept} of {self.seen_again}), id switches {self.id_switches}",
                f"distinct ids {self.distinct_ids}",
            ]
        )


def read_frames(outputs: str | Path) -> list[Frame]:
    """Every ``/hd_map/elements`` message of a bag, in stamp order."""
    frames = []
    for message in read_bag(outputs, [ELEMENTS_TOPIC], report=ReadReport(Path(outputs))):
        msg = message.decode()
        frames.append(
            Frame(
                stamp_to_ns(msg.header.stamp),
                np.array([e.class_id for e in msg.elements], dtype=np.int64),
                np.array([e.id for e in msg.elements], dtype=np.uint32),
                np.array([e.closed for e in msg.elements], dtype=bool),
                [
                    np.array([[p.x, p.y, p.z] for p in e.points]).reshape(-1, 3)
                    for e in msg.elements
                ],
            )
        )
    return sorted(frames, key=lambda f: f.stamp_ns)


def read_poses(bag: str | Path, frames: list[Frame], fixed: str, base: str) -> list:
    """``T_fixed_from_base (4, 4)`` at each frame's stamp from the bag's ``/tf`` (None where
    it has none)."""
    buffer = TransformBuffer()  # fed as the bag goes (it keeps 10 s), as offline does
    messages = iter(read_bag(bag, [TF_TOPIC, TF_STATIC_TOPIC], report=ReadReport(Path(bag))))
    pending = next(messages, None)
    poses = []
    for frame in frames:
        while pending is not None and pending.log_time_ns <= frame.stamp_ns + 10**9:
            buffer.add(pending.decode(), static=pending.topic == TF_STATIC_TOPIC)
            pending = next(messages, None)
        try:
            poses.append(buffer.lookup(fixed, base, frame.stamp_ns).matrix)
        except TransformError:
            poses.append(None)
    return poses


def retrack(frames: list[Frame], poses: list, params: TrackerParams) -> list[Frame]:
    """The frames with the ids (and, with smoothing, the points) of a fresh tracker."""
    tracker = ElementTracker(params)
    out = []
    for frame, T in zip(frames, poses, strict=True):
        result = tracker.update(frame.class_ids, frame.pts_base, frame.closed, T)
        out.append(
            Frame(frame.stamp_ns, frame.class_ids, result.ids, frame.closed, result.pts_ego)
        )
    return out


def id_figures(frames: list[Frame], poses: list, match_m: float = 1.0) -> IdFigures:
    """Consistency, ids kept and switches over successive frame pairs."""
    elements = seen_again = kept = switches = 0
    fixed = [
        [p @ (np.eye(4) if T is None else T)[:3, :3].T + (np.eye(4) if T is None else T)[:3, 3]
         for p in f.pts_base]
        for f, T in zip(frames, poses, strict=True)
    ]  # fmt: skip
    for t in range(1, len(frames)):
        before, now = frames[t - 1], frames[t]
        elements += len(now.class_ids)
        for c in np.unique(now.class_ids).tolist():
            a = np.flatnonzero(before.class_ids == c)
            b = np.flatnonzero(now.class_ids == c)
            if not len(a):
                continue
            cost = chamfer_matrix([fixed[t - 1][i] for i in a], [fixed[t][j] for j in b])
            for r, k in zip(*linear_sum_assignment(cost), strict=True):
                if cost[r, k] > match_m:
                    continue
                seen_again += 1
                same = before.ids[a[r]] == now.ids[b[k]] and now.ids[b[k]] != 0
                kept += int(same)
                switches += int(not same)
    distinct = len({int(i) for f in frames for i in f.ids.tolist() if i})
    return IdFigures(len(frames), elements, seen_again, kept, switches, distinct)


def main(argv: list[str] | None = None) -> None:
    """Print the tracker's figures (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--outputs", help="bag of recorded outputs (/hd_map/elements)")
    parser.add_argument("--bag", help="the bag with the /tf the outputs were computed from")
    parser.add_argument("--frame", default="odom", help="fixed frame (default odom)")
    parser.add_argument("--base", default="base_link", help="the outputs' frame")
    parser.add_argument("--match", type=float, default=1.0, help="pair gate of the figures, m")
    parser.add_argument("--sets", type=int, default=2000, help="sets of the cost benchmark")
    defaults = TrackerParams()
    parser.add_argument("--max-chamfer", type=float, default=defaults.max_chamfer_m)
    parser.add_argument("--birth-hits", type=int, default=defaults.birth_hits)
    parser.add_argument("--death-misses", type=int, default=defaults.death_misses)
    parser.add_argument("--smoothing", type=float, default=defaults.smoothing)
    args = parser.parse_args(argv)
    if args.outputs is None:
        print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
        for name, ms in time_tracker(args.sets).items():
            p50, p99 = np.percentile(ms, [50, 99])
            print(f"{name}, 50 elements: {p50:.3f} ms p50, {p99:.3f} ms p99, {ms.max():.3f} max")
        return
    frames = read_frames(args.outputs)
    poses = read_poses(args.bag or args.outputs, frames, args.frame, args.base)
    print(f"poses in {args.frame}: {sum(p is not None for p in poses)} of {len(frames)} frames")
    params = TrackerParams(args.max_chamfer, args.birth_hits, args.death_misses, args.smoothing)
    again = retrack(frames, poses, params)
    if params == defaults:
        same = all(np.array_equal(a.ids, f.ids) for a, f in zip(again, frames, strict=True))
        print(f"re-tracking with the node's rules gives the recorded ids: {same}")
        print("recorded ids:\n" + id_figures(frames, poses, args.match).format())
    else:
        print(f"tracked again with {params}:\n" + id_figures(again, poses, args.match).format())
    print("no tracking (every element a new id):")
    fresh = [
        Frame(f.stamp_ns, f.class_ids, np.zeros_like(f.ids), f.closed, f.pts_base) for f in frames
    ]
    print(id_figures(fresh, poses, args.match).format())


if __name__ == "__main__":
    main()
