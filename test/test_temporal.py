"""Temporal figures (``maptr_ros.evaluation.temporal``) on hand-made drives, then through
``maptr-eval`` on the tiny dataset and ``maptr-bag regress`` on the sample bag."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from nuscenes_tiny import VERSION, write_dataset

from maptr_ros.bag.regress import regress
from maptr_ros.classes import MapClass
from maptr_ros.elements import MapElement
from maptr_ros.evaluation.ap import average_precision, pr_curve
from maptr_ros.evaluation.cli import main as eval_main
from maptr_ros.evaluation.temporal import (
    Frame,
    TemporalParams,
    consistency,
    pair_consistency,
    temporal_figures,
)
from maptr_ros.frames import apply_transform, invert_transform, planar_transform

DATA = Path(__file__).parent / "data"

# A static world in the global frame: three dividers along the road and a kerb, all inside
# every window of the drive below (BEV: x right, y forward; the drive goes along global y).
WORLD = {
    "left": (MapClass.DIVIDER, [(-1.75, -8.0), (-1.75, 12.0)]),
    "right": (MapClass.DIVIDER, [(1.75, -8.0), (1.75, 12.0)]),
    "far": (MapClass.DIVIDER, [(5.25, -8.0), (5.25, 12.0)]),
    "kerb": (MapClass.BOUNDARY, [(-5.0, -8.0), (-5.0, 12.0)]),
}


def poses(n: int, step_m: float = 2.0, yaw_step: float = 0.0) -> list[np.ndarray]:
    """``T_global_from_bev`` of a drive forward (BEV y) ``step_m`` per frame."""
    return [planar_transform(0.0, step_m * i, yaw_step * i) for i in range(n)]


def seen_from(T_global_from_bev: np.ndarray, names: list[str], score: float = 0.9):
    """The world's elements ``names`` in the BEV frame of a pose."""
    T = invert_transform(T_global_from_bev)
    out = []
    for name in names:
        class_id, pts = WORLD[name]
        line = np.linspace(pts[0], pts[1], 20)
        out.append(MapElement(int(class_id), apply_transform(T, line)[:, :2], score))
    return out


def drive(names_per_frame: list[list[str]], **pose_kw) -> tuple[list[Frame], dict, dict]:
    """Frames of one drive, with the world as ground truth and ``names_per_frame`` as
    predictions."""
    frames, preds, gts = [], {}, {}
    drive_poses = poses(len(names_per_frame), **pose_kw)
    for i, (T, names) in enumerate(zip(drive_poses, names_per_frame, strict=True)):
        token = f"f{i}"
        frames.append(Frame(token, "drive", T))
        preds[token] = seen_from(T, names)
        gts[token] = seen_from(T, list(WORLD))
    return frames, preds, gts


def test_a_static_world_from_a_moving_ego_is_fully_consistent() -> None:
    frames, preds, gts = drive([list(WORLD)] * 6, step_m=3.0, yaw_step=0.02)
    result = temporal_figures(frames, preds, gts)
    assert result.consistency.pct == 100.0 and result.gt_consistency.pct == 100.0
    assert int(result.consistency.counted.sum()) == 5 * len(WORLD)
    assert result.id_switches == 0 and result.ids_source == "tracker"
    # perfect ids: C-mAP is the mAP
    assert result.cmap_result.map_pct == pytest.approx(result.map_result.map_pct, abs=1e-9)
    assert result.map_result.map_pct > 60.0  # two of three classes have GT, both perfect


def test_the_ego_motion_is_what_makes_a_static_world_consistent() -> None:
    # driving sideways 1.75 m a frame, half the dividers' spacing: with the poses the world
    # is seen again; taken as standing still, every element seems to have moved 1.75 m
    sideways = [Frame(f"f{i}", "drive", planar_transform(1.75 * i, 0.0, 0.0)) for i in range(4)]
    seen = {f.token: seen_from(f.T_global_from_bev, list(WORLD)) for f in sideways}
    assert consistency(sideways, seen, TemporalParams()).pct == 100.0
    still = [Frame(f.token, f.drive, np.eye(4)) for f in sideways]
    assert consistency(still, seen, TemporalParams()).pct == 0.0


def test_a_flickering_element_lowers_consistency_by_the_expected_share() -> None:
    # "far" is missed in frame 1 of 3: frame 0's "far" is not seen again (pair 0-1), frame
    # 1 has none to count (pair 1-2); the dividers and the kerb are seen throughout.
    everything = list(WORLD)
    flicker = [n for n in everything if n != "far"]
    frames, preds, gts = drive([everything, flicker, everything])
    result = temporal_figures(frames, preds, gts)
    n = len(WORLD)
    counted, seen = n + (n - 1), (n - 1) + (n - 1)
    assert int(result.consistency.counted.sum()) == counted
    assert int(result.consistency.seen.sum()) == seen
    assert result.consistency.pct == pytest.approx(100.0 * seen / counted)
    divider = int(MapClass.DIVIDER)
    assert result.consistency.class_pct[divider] == pytest.approx(100.0 * 4 / 5)
    assert result.gt_consistency.pct == 100.0


def test_elements_partly_in_the_overlap_are_clipped_to_it() -> None:
    # a 60 m line along the drive, 10 m forward per frame: a sixth of it leaves the window,
    # but its part in the overlap of the two windows is the same line: seen again.
    line = MapElement(int(MapClass.BOUNDARY), np.array([[-5.0, -30.0], [-5.0, 30.0]]))
    T = planar_transform(0.0, 10.0, 0.0)  # frame b's BEV frame in a's
    b = MapElement(int(MapClass.BOUNDARY), line.pts_bev - [0.0, 10.0])  # the world's line
    seen, counted = pair_consistency([line], [b], invert_transform(T), TemporalParams())
    assert counted.sum() == 1 and seen.sum() == 1
    # unclipped, the two lines' Chamfer distance would be about 10 * 10 / 60 / 2 > 0.8 m;
    # the window shifted by 40 m leaves 20 m in the overlap, still seen
    far = planar_transform(0.0, 40.0, 0.0)
    b_far = MapElement(int(MapClass.BOUNDARY), line.pts_bev - [0.0, 40.0])
    seen, counted = pair_consistency([line], [b_far], invert_transform(far), TemporalParams())
    assert counted.sum() == 1 and seen.sum() == 1
    # an element wholly outside the overlap is not counted
    ahead = MapElement(int(MapClass.BOUNDARY), np.array([[0.0, -29.0], [0.0, -25.0]]))
    seen, counted = pair_consistency([ahead], [], invert_transform(T), TemporalParams())
    assert counted.sum() == 0


def test_one_id_change_is_one_switch_and_lowers_c_map_exactly() -> None:
    # one divider over 4 frames, its track id 7, 7, 9, 9: one switch; at C-mAP the frames
    # with id 9 are false positives (7 matched the divider first).
    names = [["left"]] * 4
    frames, preds, _ = drive(names)
    gts = {f.token: seen_from(f.T_global_from_bev, ["left"]) for f in frames}
    scores = [0.9, 0.8, 0.7, 0.6]
    preds = {
        t: [MapElement(e.class_id, e.pts_bev, s) for e in preds[t]]
        for t, s in zip(preds, scores, strict=True)
    }
    ids = {f.token: np.array([i], np.uint32) for f, i in zip(frames, [7, 7, 9, 9], strict=True)}
    params = TemporalParams(score_threshold=0.0)
    result = temporal_figures(frames, preds, gts, params, pred_ids=ids)
    assert result.ids_source == "recorded"
    assert result.id_switches == 1
    assert result.id_switches_per_100 == pytest.approx(25.0)
    divider = int(MapClass.DIVIDER)
    tp = np.array([1, 1, 0, 0], np.float32)
    recall, precision = pr_curve(tp, 1 - tp, np.array(scores), 4)
    expected = 100.0 * average_precision(recall, precision)
    assert result.cmap_result.class_ap_pct[divider] == pytest.approx(expected)
    assert expected == pytest.approx(50.0, abs=1e-4)
    assert result.map_result.class_ap_pct[divider] == pytest.approx(100.0, abs=1e-4)
    # back to 7 in a fifth frame: a second switch
    frames5, preds5, _ = drive([["left"]] * 5)
    gts5 = {f.token: seen_from(f.T_global_from_bev, ["left"]) for f in frames5}
    track_ids = [7, 7, 9, 9, 7]
    ids5 = {f.token: np.array([i], np.uint32) for f, i in zip(frames5, track_ids, strict=True)}
    assert temporal_figures(frames5, preds5, gts5, params, pred_ids=ids5).id_switches == 2


def test_an_id_swap_between_two_elements_and_tentative_ids() -> None:
    frames, preds, gts = drive([["left", "right"]] * 3)
    swap = {"f0": [1, 2], "f1": [2, 1], "f2": [2, 1]}
    ids = {t: np.array(v, np.uint32) for t, v in swap.items()}
    result = temporal_figures(frames, preds, gts, pred_ids=ids)
    assert result.id_switches == 2  # each divider changes track once
    assert result.cmap_result.map_pct < result.map_result.map_pct
    # ids all 0 (no recorded tracking): the tracker gives them, nothing switches
    zeros = {t: np.zeros(2, np.uint32) for t in swap}
    again = temporal_figures(frames, preds, gts, pred_ids=zeros)
    assert again.ids_source == "tracker" and again.id_switches == 0


def test_c_map_never_exceeds_map_on_noisy_tracked_predictions() -> None:
    rng = np.random.default_rng(3)
    frames, _, gts = drive([list(WORLD)] * 8, step_m=2.5)
    preds = {}
    for f in frames:
        kept = [e for e in gts[f.token] if rng.random() > 0.2]  # some missed
        preds[f.token] = [
            MapElement(e.class_id, e.pts_bev + rng.normal(0, 0.4, 2), float(rng.random()))
            for e in kept
        ]
    for thr in (0.0, 0.3):
        result = temporal_figures(frames, preds, gts, TemporalParams(score_threshold=thr))
        assert result.cmap_result.map_pct <= result.map_result.map_pct + 1e-9
        assert 0.0 <= result.consistency.pct <= 100.0


def test_maptr_eval_prints_and_saves_the_temporal_figures(tmp_path, capsys) -> None:
    from maptr_ros.checkpoint import model_payload, save_checkpoint
    from maptr_ros.model import build_model, get_config

    torch.manual_seed(0)
    config = get_config("small")
    ckpt = tmp_path / "small.pt"
    save_checkpoint(ckpt, model_payload(build_model(config), config))
    root = write_dataset(tmp_path / "tiny", num_samples=3)
    out = tmp_path / "metrics.json"
    rc = eval_main(
        [
            "--checkpoint", str(ckpt), "--dataroot", str(root), "--version", VERSION,
            "--split", "all", "--device", "cpu", "--workers", "0", "--json", str(out),
            "--score-threshold", "0.0", "--save-results", str(tmp_path / "r.json"),
            "--save-gt", str(tmp_path / "gt.json"),
        ]
    )  # fmt: skip
    printed = capsys.readouterr().out
    assert rc == 0
    assert "temporal figures (3 frames, 1 drive(s)" in printed and "C-mAP" in printed
    temporal = json.loads(out.read_text())["temporal"]
    assert temporal["num_frames"] == 3 and temporal["ids_source"] == "tracker"
    assert temporal["gt_consistency"]["percent"] > 90.0  # the tiny road's GT, 2 m apart
    assert 0.0 <= temporal["consistency"]["percent"] <= 100.0
    assert 0.0 <= temporal["C-mAP"] <= temporal["mAP_same_predictions"] <= 100.0
    assert temporal["id_switches"] >= 0
    # the file route gives the same figures from the dataset's poses, and none without them
    files = ["--pred", str(tmp_path / "r.json"), "--gt", str(tmp_path / "gt.json")]
    files += ["--score-threshold", "0.0"]
    rc = eval_main([*files, "--dataroot", str(root), "--version", VERSION, "--json", str(out)])
    assert rc == 0 and json.loads(out.read_text())["temporal"] == temporal
    capsys.readouterr()
    assert eval_main([*files, "--json", str(out)]) == 0
    assert "need the samples' scenes" in capsys.readouterr().out
    assert "temporal" not in json.loads(out.read_text())


def test_regress_gives_the_temporal_figures_of_the_sample_bag() -> None:
    report = regress(DATA / "sample_scene_golden", DATA / "sample_scene")
    t = report.temporal
    assert t is not None and t.num_frames == 40 and t.num_drives == 1
    assert t.ids_source == "recorded"  # the golden bag carries the node's MapElement ids
    assert t.gt_consistency.pct > 95.0
    assert 0.0 < t.consistency.pct <= 100.0
    assert t.cmap_result.map_pct <= t.map_result.map_pct
    text = report.format()
    assert "consistency:" in text and "id switches:" in text
    assert report.to_dict()["temporal"]["num_frames"] == 40
    # a required consistency above 100 % fails the check
    strict = regress(DATA / "sample_scene_golden", DATA / "sample_scene", min_consistency=100.1)
    assert not strict.passed and "consistency" in strict.format()
