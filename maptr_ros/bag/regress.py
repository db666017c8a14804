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
from maptr_ros.geometry import resample_polyline
from maptr_ros.ros.messages import msg_to_elements, stamp_to_ns
from maptr_ros.ros.topics import ELEMENTS_TOPIC, GT_TOPIC
from maptr_ros.stamps import nearest_stamp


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

    @property
    def map_ok(self) -> bool:
        """mAP at or above the required minimum (or no minimum)."""
        return self.min_map is None or self.map_result.map_pct >= self.min_map

    @property
    def regressed_frames(self) -> list[FrameDiff]:
        """Frames that differ from golden."""
        return [d for d in self.frame_diffs if d.regressed]

    @property
    def passed(self) -> bool:
        """True when the mAP is high enough, no frame regressed and the bags were readable."""
        return self.map_ok and not self.regressed_frames and not self.problems

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary."""
        return {
            "passed": self.passed,
            "frames": self.frames,
            "frames_with_gt": self.frames_with_gt,
            "min_map": self.min_map,
            "map": self.map_result.to_dict(),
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
) -> dict[int, list[MapElement]]:
    """Every ``MapElementArray`` of a topic, by header stamp, as BEV elements."""
    frames: dict[int, list[MapElement]] = {}
    for message in read_bag(bag, [topic], report=report):
        msg = message.decode()
        frames[stamp_to_ns(msg.header.stamp)] = msg_to_elements(msg, T_base_from_bev)
    return frames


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
) -> RegressionReport:
    """Score the node's recorded outputs against a bag's ground truth (and a golden run)."""
    problems: list[str] = []
    reports = {name: ReadReport(Path(p)) for name, p in (("out", output_bag), ("gt", gt_bag))}
    # the outputs were computed from the ground-truth bag: its rig holds for all of them
    T_base_from_bev = rig_from_bag(gt_bag).T_base_from_bev
    outputs = _frames(output_bag, ELEMENTS_TOPIC, T_base_from_bev, reports["out"])
    gts = _frames(gt_bag, GT_TOPIC, T_base_from_bev, reports["gt"])
    if not gts:
        msg = f"bag {gt_bag} has no {GT_TOPIC} messages: no ground truth to score against"
        raise BagError(msg)
    window = int(match_window_s * 1e9)
    pairs = _pair_stamps(list(gts), list(outputs), window)
    gt_by_token = {str(stamp): gts[stamp] for stamp in gts}
    preds = {str(stamp): outputs[pairs[stamp]] for stamp in gts if stamp in pairs}
    result = evaluate(preds, gt_by_token)
    diffs: list[FrameDiff] = []
    if golden_bag is not None:
        reports["golden"] = ReadReport(Path(golden_bag))
        golden = _frames(golden_bag, ELEMENTS_TOPIC, T_base_from_bev, reports["golden"])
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
    return RegressionReport(len(outputs), len(preds), result, min_map, diffs, problems)
