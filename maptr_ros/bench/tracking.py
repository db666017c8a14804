"""The element tracker's figures: its cost per set, and what it publishes on a recorded drive.

Run ``python -m maptr_ros.bench.tracking`` for the cost: milliseconds per set of
``ElementTracker.update`` (and of the node's whole ``MapTracking.track``, TF lookup and
published map included) on a synthetic drive of 50 elements, p50 / p99 / max, wall clock and
the thread's CPU time (the wall clock's tail is the machine's load, not the tracker).

Run ``python -m maptr_ros.bench.tracking --outputs OUT --bag IN --frame map`` on a bag of the
network's own outputs (``OUT``: e.g. ``test/data/sample_scene_golden``, written before the
tracker; ``IN``: the bag they come from, with its ``/tf`` and ``/hd_map/gt``) for the
figures of ``frame_figures`` on the ground truth, on the outputs as recorded, and on what
the tracker (the node's rules, or those given) publishes for them:

* frame-to-frame consistency: of the elements in the overlap of two consecutive frames'
  windows (after the ego motion), the share seen again in the next frame within ``--match``;
* ids kept: of those seen again, the share with the same id (not 0) in both frames;
* id switches: those seen again with another id (or 0).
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
from maptr_ros.bag.recorded_rig import rig_from_bag
from maptr_ros.classes import MapClass
from maptr_ros.elements import MapElement
from maptr_ros.evaluation.chamfer import chamfer_distance
from maptr_ros.evaluation.temporal import TemporalParams, in_window, pair_consistency
from maptr_ros.frames import PC_RANGE, apply_transform, invert_transform, make_transform
from maptr_ros.geometry import resample_polyline
from maptr_ros.ros.element_tracking import MapTracking
from maptr_ros.ros.messages import OutputMap, stamp_to_ns
from maptr_ros.ros.tf_buffer import TransformBuffer, TransformError
from maptr_ros.ros.topics import ELEMENTS_TOPIC, GT_TOPIC, TF_STATIC_TOPIC, TF_TOPIC
from maptr_ros.runtime.cpu_features import detect_cpu_features
from maptr_ros.tracking import ElementTracker, TrackerParams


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
    """What a run's elements and ids do over its frame pairs (see ``frame_figures``)."""

    frames: int
    in_overlap: int  # elements of a frame in the overlap with the next one
    seen_again: int  # of those, seen again in the next frame (maptr_ros.evaluation.temporal)
    pairs: int  # of those, paired one to one with an element of the next frame
    ids_kept: int  # of the pairs, those with the same id (not 0) in both
    id_switches: int  # pairs with another id (or 0)
    distinct_ids: int

    @property
    def consistency_pct(self) -> float:
        """Frame-to-frame consistency, per cent."""
        return 100 * self.seen_again / max(self.in_overlap, 1)

    @property
    def ids_kept_pct(self) -> float:
        """Ids kept for the elements seen again (paired one to one), per cent."""
        return 100 * self.ids_kept / max(self.pairs, 1)

    def format(self) -> str:
        """The figures as lines of text."""
        return "\n".join(
            [
                f"frame-to-frame consistency {self.consistency_pct:.1f} % ({self.seen_again} "
                f"of {self.in_overlap} elements in the overlap of {self.frames - 1} frame pairs)",
                f"ids kept {self.ids_kept_pct:.1f} % ({self.ids_kept} of the {self.pairs} seen "
                f"again one to one), id switches {self.id_switches}, distinct ids "
                f"{self.distinct_ids}",
            ]
        )


def read_frames(outputs: str | Path, topic: str = ELEMENTS_TOPIC) -> list[Frame]:
    """Every ``MapElementArray`` of a topic (``/hd_map/elements``) of a bag, by stamp."""
    frames = []
    for message in read_bag(outputs, [topic], report=ReadReport(Path(outputs))):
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
    """What a fresh tracker with ``params`` publishes for the frames: their elements (less
    tentative ones without ``publish_tentative``, smoothed with ``smoothing``) with its ids,
    and the held tracks."""
    tracker = ElementTracker(params)
    out = []
    for frame, T in zip(frames, poses, strict=True):
        result = tracker.update(frame.class_ids, frame.pts_base, frame.closed, T)
        keep = np.ones(len(result.ids), bool) if result.keep is None else result.keep
        held = result.held
        out.append(
            Frame(
                frame.stamp_ns,
                np.concatenate([frame.class_ids[keep], [t.class_id for t in held]]).astype(int),
                np.concatenate([result.ids[keep], [t.id for t in held]]).astype(np.uint32),
                np.concatenate([frame.closed[keep], [t.closed for t in held]]).astype(bool),
                [p for p, k in zip(result.pts_ego, keep, strict=True) if k] + result.held_pts_ego,
            )
        )
    return out


def frame_figures(
    frames: list[Frame],
    poses: list,
    T_base_from_bev: np.ndarray,
    match_m: float = 1.0,
    pc_range: tuple[float, ...] = PC_RANGE,
) -> IdFigures:
    """Frame-to-frame consistency, ids kept and id switches over successive frame pairs.

    For frames ``a`` and ``b`` (``poses``: ``T_fixed_from_base (4, 4)`` at each, None: not
    moving), ``a``'s elements are moved into ``b``'s BEV frame by the ego motion; both
    frames' elements, resampled to 100 points, are cut to the *overlap* of the two windows
    (``pc_range`` in each frame). An element of ``a`` with at least 5 of its points in the
    overlap counts; the consistency is ``maptr_ros.evaluation.temporal``'s (seen again:
    an element of ``b`` of its class within ``match_m``, Chamfer of the cut points). For
    the ids, ``a``'s elements are paired one to one with ``b``'s (Hungarian per class,
    pairs within ``match_m``); a pair keeps its id when both carry the same id (not 0).
    """
    in_overlap = seen_again = pairs = kept = switches = 0
    temporal = TemporalParams(consistency_m=match_m, pc_range=pc_range)
    T_bev_from_base = invert_transform(T_base_from_bev)
    eye = np.eye(4)
    for t in range(1, len(frames)):
        a, b = frames[t - 1], frames[t]
        T_a = eye if poses[t - 1] is None else poses[t - 1]
        T_b = eye if poses[t] is None else poses[t]
        # b's BEV frame <- a's BEV frame
        T_ba = T_bev_from_base @ invert_transform(T_b) @ T_a @ T_base_from_bev
        T_ab = invert_transform(T_ba)
        cut_a = [_cut(_dense(p, c, T_ba @ T_bev_from_base), T_ab, pc_range)
                 for p, c in zip(a.pts_base, a.closed, strict=True)]  # fmt: skip
        cut_b = [_cut(_dense(p, c, T_bev_from_base), T_ab, pc_range)
                 for p, c in zip(b.pts_base, b.closed, strict=True)]  # fmt: skip
        seen, counted = pair_consistency(
            _bev_elements(a, T_bev_from_base), _bev_elements(b, T_bev_from_base), T_ba, temporal
        )
        seen_again += int(seen.sum())
        in_overlap += int(counted.sum())
        for c in np.unique(a.class_ids).tolist():
            rows = [i for i in np.flatnonzero(a.class_ids == c) if len(cut_a[i]) >= 5]
            cols = [j for j in np.flatnonzero(b.class_ids == c) if len(cut_b[j]) >= 1]
            if not rows or not cols:
                continue
            cost = np.array([[chamfer_distance(cut_a[i], cut_b[j]) for j in cols] for i in rows])
            for r, k in zip(*linear_sum_assignment(cost), strict=True):
                if cost[r, k] > match_m:
                    continue
                pairs += 1
                same = a.ids[rows[r]] == b.ids[cols[k]] and b.ids[cols[k]] != 0
                kept += int(same)
                switches += int(not same)
    distinct = len({int(i) for f in frames for i in f.ids.tolist() if i})
    return IdFigures(len(frames), in_overlap, seen_again, pairs, kept, switches, distinct)


def _bev_elements(frame: Frame, T_bev_from_base: np.ndarray) -> list[MapElement]:
    """A frame's elements as ``MapElement``s in its BEV frame (rings closed again)."""
    out = []
    for c, closed, p in zip(frame.class_ids, frame.closed, frame.pts_base, strict=True):
        pts = apply_transform(T_bev_from_base, p)[:, :2]
        if closed and len(pts):
            pts = np.concatenate([pts, pts[:1]])
        out.append(MapElement(int(c), pts, 1.0, bool(closed)))
    return out


def _dense(pts_base: np.ndarray, closed: bool, T_bev_from_base: np.ndarray) -> np.ndarray:
    """``(100, 2)`` an element's points resampled by arc length, metres in a BEV frame."""
    pts = apply_transform(T_bev_from_base, pts_base)[:, :2]
    if closed and len(pts):
        pts = np.concatenate([pts, pts[:1]])
    return resample_polyline(pts, 100)


def _cut(pts_bev: np.ndarray, T_other_from_bev: np.ndarray, pc_range: tuple) -> np.ndarray:
    """The points ``(K, 2)`` inside the window both in their own BEV frame and in the other
    frame's (``T_other_from_bev``)."""
    other = apply_transform(T_other_from_bev, pts_bev)[:, :2]
    inside = in_window(pts_bev, pc_range) & in_window(other, pc_range)
    return pts_bev[inside]


def main(argv: list[str] | None = None) -> None:
    """Print the tracker's figures (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--outputs", help="bag of the network's outputs (/hd_map/elements)")
    parser.add_argument("--bag", help="the bag they were computed from (/tf, /hd_map/gt)")
    parser.add_argument("--frame", default="odom", help="fixed frame (default odom)")
    parser.add_argument("--base", default="base_link", help="the outputs' frame")
    parser.add_argument("--match", type=float, default=1.0, help="seen-again gate, m")
    parser.add_argument("--sets", type=int, default=2000, help="sets of the cost benchmark")
    defaults = TrackerParams()
    parser.add_argument("--max-chamfer", type=float, default=defaults.max_chamfer_m)
    parser.add_argument("--birth-hits", type=int, default=defaults.birth_hits)
    parser.add_argument("--death-misses", type=int, default=defaults.death_misses)
    parser.add_argument("--hold-misses", type=int, default=defaults.hold_misses)
    parser.add_argument("--smoothing", type=float, default=defaults.smoothing)
    parser.add_argument(
        "--publish-tentative",
        action=argparse.BooleanOptionalAction,
        default=defaults.publish_tentative,
    )
    args = parser.parse_args(argv)
    if args.outputs is None:
        print(
            f"{detect_cpu_features().model}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}"
        )
        for name, ms in time_tracker(args.sets).items():
            p50, p99 = np.percentile(ms, [50, 99])
            print(f"{name}, 50 elements: {p50:.3f} ms p50, {p99:.3f} ms p99, {ms.max():.3f} max")
        return
    bag = args.bag or args.outputs
    T_base_from_bev = rig_from_bag(bag).T_base_from_bev
    frames = read_frames(args.outputs)
    poses = read_poses(bag, frames, args.frame, args.base)
    print(f"poses in {args.frame}: {sum(p is not None for p in poses)} of {len(frames)} frames")
    gt = read_frames(bag, GT_TOPIC)
    if gt:
        gt_poses = read_poses(bag, gt, args.frame, args.base)
        print(
            "ground truth:\n" + frame_figures(gt, gt_poses, T_base_from_bev, args.match).format()
        )
    print(
        "outputs as recorded:\n"
        + frame_figures(frames, poses, T_base_from_bev, args.match).format()
    )
    params = TrackerParams(
        args.max_chamfer, args.birth_hits, args.death_misses, args.smoothing,
        args.hold_misses, args.publish_tentative,
    )  # fmt: skip
    tracked = retrack(frames, poses, params)
    print(f"published by the tracker ({params}):")
    print(frame_figures(tracked, poses, T_base_from_bev, args.match).format())


if __name__ == "__main__":
    main()
