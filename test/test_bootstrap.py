"""Tests of the paired scene bootstrap and maptr-compare."""

from __future__ import annotations

import json

import numpy as np
import pytest
from nuscenes_tiny import VERSION, write_dataset

from maptr_ros.bench.evaluator import random_dataset
from maptr_ros.elements import MapElement
from maptr_ros.evaluation import EvalError, evaluate, save_gt_json, save_results_json
from maptr_ros.evaluation.bootstrap import replicate_class_ap, scene_bootstrap
from maptr_ros.evaluation.compare import main, sample_scenes
from maptr_ros.evaluation.evaluator import match_detections


@pytest.fixture(scope="module")
def dataset():
    return random_dataset(12, num_preds=30, seed=4)


def test_counting_every_sample_once_is_the_evaluator(dataset):
    preds, gts = dataset
    ap = replicate_class_ap(match_detections(preds, gts), np.ones(len(gts), dtype=np.int64))
    np.testing.assert_allclose(ap, evaluate(preds, gts).class_ap_pct, rtol=0, atol=1e-9)


def test_counts_equal_literally_dropping_and_duplicating_samples(dataset):
    preds, gts = dataset
    counts = np.array([0, 2, 1, 3, 0, 1, 1, 2, 0, 1, 1, 1])
    tokens = list(gts)
    dup_preds, dup_gts = {}, {}
    for token, n in zip(tokens, counts, strict=True):
        for copy in range(n):
            dup_gts[f"{token}-{copy}"] = gts[token]
            dup_preds[f"{token}-{copy}"] = preds[token]
    want = evaluate(dup_preds, dup_gts).class_ap_pct
    got = replicate_class_ap(match_detections(preds, gts), counts)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-4)


def test_paired_draws_separate_a_worse_run_and_not_a_copy(dataset):
    preds, gts = dataset
    rng = np.random.default_rng(0)
    worse = {
        t: [
            MapElement(e.class_id, e.pts_bev + rng.normal(0, 0.6, e.pts_bev.shape), e.score)
            for e in elements
        ]
        for t, elements in preds.items()
    }
    runs = {
        "base": match_detections(preds, gts),
        "copy": match_detections(preds, gts),
        "worse": match_detections(worse, gts),
    }
    scenes = [f"scene-{i // 3}" for i in range(len(gts))]  # 4 scenes of 3 samples
    boot = scene_bootstrap(runs, scenes, replicates=200, seed=1)
    assert boot.num_scenes == 4 and boot.map.shape == (200, 3)
    diffs = boot.differences()
    assert np.all(diffs["copy"] == 0)
    assert boot.interval(diffs["worse"][:, -1])[1] < 0  # mAP lower on every 90 % draw
    with pytest.raises(ValueError, match="sample index"):
        scene_bootstrap(runs, scenes[:5], replicates=2)


def test_compare_cli_prints_and_saves_the_table(tmp_path, dataset, capsys):
    preds, gts = dataset
    shifted = {
        t: [MapElement(e.class_id, e.pts_bev + 0.4, e.score) for e in elements]
        for t, elements in preds.items()
    }
    save_gt_json(tmp_path / "gt.json", gts)
    save_results_json(tmp_path / "a.json", preds)
    save_results_json(tmp_path / "b.json", shifted)
    rc = main(
        [
            f"a={tmp_path / 'a.json'}", f"b={tmp_path / 'b.json'}",
            "--gt", str(tmp_path / "gt.json"), "--replicates", "50",
            "--json", str(tmp_path / "cmp.json"), "--plot", str(tmp_path / "cmp.png"),
            "--pictures", str(tmp_path / "pics"), "--picture-samples", "2",
        ]
    )  # fmt: skip
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "resampling samples, not scenes" in captured.err
    assert "| b |" in captured.out and "90% [" in captured.out
    saved = json.loads((tmp_path / "cmp.json").read_text())
    want_b = evaluate(shifted, gts)
    assert saved["runs"]["b"]["AP"]["mAP"] == pytest.approx(want_b.map_pct, abs=1e-9)
    lo, hi = saved["runs"]["b"]["difference_90"]["mAP"]
    assert lo <= hi and "difference_90" not in saved["runs"]["a"]
    assert saved["num_units"] == len(gts) and saved["replicates"] == 50
    assert (tmp_path / "cmp.png").stat().st_size > 1000
    pictures = sorted((tmp_path / "pics").iterdir())
    assert [p.name for p in pictures] == [f"{t}_compare.png" for t in sorted([*gts][::11])]


def test_compare_cli_errors_are_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["just-a-path.json", "--gt", "gt.json"])
    assert "NAME=RESULTS.json" in capsys.readouterr().err
    rc = main([f"a={tmp_path / 'missing.json'}", "--gt", str(tmp_path / "missing_gt.json")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("maptr-compare: error:") and "\n" not in err


def test_scenes_come_from_the_dataset_tables(tmp_path):
    root = write_dataset(tmp_path / "tiny", num_samples=2)
    from maptr_ros.data.nuscenes import NuScenesReader

    records = NuScenesReader(root, VERSION, camera_names=()).records
    tokens = [r.sample_token for r in records]
    assert sample_scenes(root, VERSION, tokens) == [r.scene_name for r in records]
    with pytest.raises(EvalError, match="not in"):
        sample_scenes(root, VERSION, [*tokens, "no-such-token"])
