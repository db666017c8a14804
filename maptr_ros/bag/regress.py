"""Regression checks of recorded node outputs: mAP against ground truth, diff against golden.

Frames are paired by header stamp (nearest within ``match_window_s``). Elements are
compared in the BEV frame (the ground-truth bag's ``LIDAR_TOP``), where the evaluator works.

Golden comparison, per frame and class: elements are paired by minimum Chamfer distance
(Hungarian assignment on the 100-point resampled lines); a pair further apart than the
tolerance is *moved*, an unpaired golden element *missing*, an unpaired output *extra*.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from maptr_ros.bag.errors import BagError
from maptr_ros.bag.io import ReadReport, read_bag
from maptr_ros.bag.recorded_rig import rig_from_bag
from maptr_ros.classes import CLASS_NAMES
from maptr_ros.elements import MapElement
from maptr_ros.evaluation import evaluate
from maptr_ros.evaluation.chamfer import chamfer_distance
from maptr_ros.evaluation.temporal import Frame, TemporalResult, temporal_figures
from maptr_ros.frames import make_transform, quaternion_to_matrix
from maptr_ros.geometry import resample_polyline
from maptr_ros.ros.messages import msg_to_elements, stamp_to_ns
from maptr_ros.ros.topics import ELEMENTS_TOPIC, GT_TOPIC, TF_TOPIC
from maptr_ros.stamps import nearest_stamp

#: Frames further apart than this (seconds) belong to different drives (key frames: 0.5 s).
MAX_GAP_S: float = 1.0


@dataclass
class FrameDiff:
    """Differences of one output frame against the golden one."""

    stamp_ns: int
    missing: int = 0
    extra: int = 0
    moved: int = 0
    max_shift_m: float = 0.0
    frame_missing: bool = False

    @property
    def regressed(self) -> bool:
        """Whether anything differs beyond the tolerance."""
        return self.frame_missing or bool(self.missing or self.extra or self.moved)


@dataclass
class RegressionReport:
    """What ``regress`` found."""

    frames: int
    frames_with_gt: int
    map_result: Any
    min_map: float | None
    frame_diffs: list[FrameDiff] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    temporal: TemporalResult | None = None
    min_consistency: float | None = None

    @property
    def map_ok(self) -> bool:
        """mAP at or above the required minimum (or no minimum)."""
        return self.min_map is None or self.map_result.map_pct >= self.min_map

    @property
    def consistency_ok(self) -> bool:
        """Frame-to-frame consistency at or above the required minimum (or no minimum)."""
        if self.min_consistency is None:
            return True
        return self.temporal is not None and self.temporal.consistency.pct >= self.min_consistency

    @property
    def regressed_frames(self) -> list[FrameDiff]:
        """Frames that differ from golden."""
        return [d for d in self.frame_diffs if d.regressed]

    @property
    def passed(self) -> bool:
        """True when the mAP is high enough, no frame regressed and the bags were readable."""
        return (
            self.map_ok and self.consistency_ok and not self.regressed_frames and not self.problems
        )

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary."""
        return {
            "passed": self.passed,
            "frames": self.frames,
            "frames_with_gt": self.frames_with_gt,
            "min_map": self.min_map,
            "map": self.map_result.to_dict(),
            "min_consistency": self.min_consistency,
            "temporal": self.temporal.to_dict() if self.temporal is not None else None,
            "regressed_frames": [vars(d) for d in self.regressed_frames],
            "frames_compared": len(self.frame_diffs),
            "problems": self.problems,
        }

    def format(self) -> str:
        """A table for people: mAP, then the frames that regressed."""
        lines = [self.map_result.format_table(), ""]
        verdict = "ok" if self.map_ok else f"BELOW the minimum {self.min_map:.1f}"
        lines.append(
            f"mAP {self.map_result.map_pct:.2f} over {self.frames_with_gt} frames: {verdict}"
        )
        if self.temporal is not None:
            lines.append(self.temporal.format())
        else:
            lines.append(f"no temporal figures: fewer than 2 output frames with a {TF_TOPIC} pose")
        if self.min_consistency is not None:
            verdict = (
                "ok" if self.consistency_ok else f"BELOW the minimum {self.min_consistency:.1f}"
            )
            lines.append(f"consistency against the minimum: {verdict}")
        if self.frame_diffs:
            bad = self.regressed_frames
            lines.append(f"golden: {len(self.frame_diffs)} frames compared, {len(bad)} regressed")
            if bad:
                lines.append(
                    f"{'stamp (s)':>20} {'missing':>8} {'extra':>6} {'moved':>6} {'max shift':>10}"
                )
                for d in bad:
                    if d.frame_missing:
                        lines.append(f"{d.stamp_ns * 1e-9:20.3f}  no output for this frame")
                    else:
                        lines.append(
                            f"{d.stamp_ns * 1e-9:20.3f} {d.missing:8d} {d.extra:6d} {d.moved:6d} "
                            f"{d.max_shift_m:9.2f}m"
                        )
        lines.extend(f"problem: {p}" for p in self.problems)
        lines.append("PASS" if self.passed else "FAIL")
        return "\n".join(lines)


def _frames(
    bag: str | Path, topic: str, T_base_from_bev: np.ndarray, report: ReadReport
) -> tuple[dict[int, list[MapElement]], dict[int, np.ndarray], dict[int, np.ndarray]]:
    """Every ``MapElementArray`` of a topic, by header stamp, as BEV elements; their element
    ids where the messages have them; and the ego poses of the bag's ``/tf``
    (``T_map_from_base``, by stamp)."""
    frames: dict[int, list[MapElement]] = {}
    ids: dict[int, np.ndarray] = {}
    poses: dict[int, np.ndarray] = {}
    for message in read_bag(bag, [topic, TF_TOPIC], report=report):
        msg = message.decode()
        if message.topic == TF_TOPIC:
            for tf in msg.transforms:
                if tf.child_frame_id == "base_link":
                    t, q = tf.transform.translation, tf.transform.rotation
                    rot = quaternion_to_matrix([q.w, q.x, q.y, q.z])
                    poses[stamp_to_ns(tf.header.stamp)] = make_transform(rot, [t.x, t.y, t.z])
            continue
        stamp = stamp_to_ns(msg.header.stamp)
        frames[stamp] = msg_to_elements(msg, T_base_from_bev)
        if msg.elements and all(hasattr(e, "id") for e in msg.elements):
            ids[stamp] = np.array([e.id for e in msg.elements], dtype=np.uint32)
    return frames, ids, poses


def _temporal(
    gt_stamps: list[int],
    preds: dict[str, list[MapElement]],
    gts: dict[str, list[MapElement]],
    ids: dict[str, np.ndarray],
    poses: dict[int, np.ndarray],
    T_base_from_bev: np.ndarray,
    window_ns: int,
) -> TemporalResult | None:
    """The temporal figures of the output frames with ground truth and an ego pose."""
    pose_stamps = np.array(sorted(poses), dtype=np.int64)
    frames: list[Frame] = []
    drive, last = 0, None
    for stamp in sorted(gt_stamps):
        i = nearest_stamp(pose_stamps, stamp, window_ns)
        if str(stamp) not in preds or i is None:
            continue
        if last is not None and stamp - last > MAX_GAP_S * 1e9:
            drive += 1
        last = stamp
        T_map_from_bev = poses[int(pose_stamps[i])] @ T_base_from_bev
        frames.append(Frame(str(stamp), f"drive {drive}", T_map_from_bev))
    if len(frames) < 2:
        return None
    return temporal_figures(frames, preds, gts, pred_ids=ids or None)


def _pair_stamps(a: list[int], b: list[int], window_ns: int) -> dict[int, int]:
    """For each stamp of ``a`` the nearest stamp of ``b`` within the window."""
    if not b:
        return {}
    b_sorted = np.array(sorted(b), dtype=np.int64)
    pairs = {}
    for stamp in a:
        i = nearest_stamp(b_sorted, stamp, window_ns)
        if i is not None:
            pairs[stamp] = int(b_sorted[i])
    return pairs


def diff_frame(
    output: list[MapElement], golden: list[MapElement], tolerance_m: float, stamp_ns: int
) -> FrameDiff:
    """Missing, extra and moved elements of one frame (see module docstring)."""
    diff = FrameDiff(stamp_ns)
    for class_id in range(len(CLASS_NAMES)):
        out = [resample_polyline(e.pts_bev, 100) for e in output if e.class_id == class_id]
        gold = [resample_polyline(e.pts_bev, 100) for e in golden if e.class_id == class_id]
        if not out or not gold:
            diff.missing += len(gold)
            diff.extra += len(out)
            continue
        cost = np.array([[chamfer_distance(o, g) for g in gold] for o in out])
        rows, cols = linear_sum_assignment(cost)
        moved = cost[rows, cols] > tolerance_m
        diff.moved += int(moved.sum())
        diff.max_shift_m = max(diff.max_shift_m, float(cost[rows, cols].max()))
        diff.missing += len(gold) - len(cols)
        diff.extra += len(out) - len(rows)
    return diff


def regress(
    output_bag: str | Path,
    gt_bag: str | Path,
    golden_bag: str | Path | None = None,
    min_map: float | None = None,
    tolerance_m: float = 0.1,
    match_window_s: float = 0.25,
    min_consistency: float | None = None,
) -> RegressionReport:
    """Score the node's recorded outputs against a bag's ground truth (and a golden run),
    with their temporal figures where the ground-truth bag has ego poses; ``min_consistency``
    (percent) fails a frame-to-frame consistency below it."""
    problems: list[str] = []
    reports = {name: ReadReport(Path(p)) for name, p in (("out", output_bag), ("gt", gt_bag))}
    # the outputs were computed from the ground-truth bag: its rig holds for all of them
    T_base_from_bev = rig_from_bag(gt_bag).T_base_from_bev
    outputs, output_ids, _ = _frames(output_bag, ELEMENTS_TOPIC, T_base_from_bev, reports["out"])
    gts, _, poses = _frames(gt_bag, GT_TOPIC, T_base_from_bev, reports["gt"])
    if not gts:
        msg = f"bag {gt_bag} has no {GT_TOPIC} messages: no ground truth to score against"
        raise BagError(msg)
    window = int(match_window_s * 1e9)
    pairs = _pair_stamps(list(gts), list(outputs), window)
    gt_by_token = {str(stamp): gts[stamp] for stamp in gts}
    preds = {str(stamp): outputs[pairs[stamp]] for stamp in gts if stamp in pairs}
    result = evaluate(preds, gt_by_token)
    ids = {str(s): output_ids[pairs[s]] for s in gts if s in pairs and pairs[s] in output_ids}
    temporal = _temporal(list(gts), preds, gt_by_token, ids, poses, T_base_from_bev, window)
    diffs: list[FrameDiff] = []
    if golden_bag is not None:
        reports["golden"] = ReadReport(Path(golden_bag))
        golden = _frames(golden_bag, ELEMENTS_TOPIC, T_base_from_bev, reports["golden"])[0]
        golden_pairs = _pair_stamps(list(golden), list(outputs), window)
        for stamp in sorted(golden):
            if stamp not in golden_pairs:
                diffs.append(FrameDiff(stamp, frame_missing=True))
                continue
            diffs.append(
                diff_frame(outputs[golden_pairs[stamp]], golden[stamp], tolerance_m, stamp)
            )
    for report in reports.values():
        problems.extend(report.problems)
    return RegressionReport(
        len(outputs), len(preds), result, min_map, diffs, problems, temporal, min_consistency
    )
