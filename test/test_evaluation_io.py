"""Tests of the reference JSON layouts and of maptr-eval's file route."""

from __future__ import annotations

import json

import numpy as np
import pytest

from maptr_ros.classes import CLASS_NAMES, MapClass
from maptr_ros.elements import MapElement
from maptr_ros.evaluation import (
    EvalFormatError,
    evaluate,
    load_gt_json,
    load_results_json,
    save_gt_json,
    save_results_json,
)
from maptr_ros.evaluation.bench import random_dataset
from maptr_ros.evaluation.cli import main
from maptr_ros.evaluation.io import gt_from_dict, results_from_dict


def _same(a: dict, b: dict, scores: bool) -> None:
    assert list(a) == list(b)
    for token, elements in a.items():
        assert len(elements) == len(b[token])
        for x, y in zip(elements, b[token], strict=True):
            assert x.class_id == y.class_id
            assert x.closed == y.closed
            assert np.array_equal(x.pts_bev, y.pts_bev)
            if scores:
                assert x.score == y.score


def test_gt_round_trip_keeps_raw_vertices_and_the_layout(tmp_path):
    _, gts = random_dataset(6, seed=3)
    gts["empty"] = []
    path = tmp_path / "gt.json"
    save_gt_json(path, gts)
    raw = json.loads(path.read_text())
    assert set(raw) == {"GTs"} and isinstance(raw["GTs"], list)
    vec = raw["GTs"][0]["vectors"][0]
    assert set(vec) == {"pts", "pts_num", "cls_name", "type"}
    assert vec["type"] == gts[raw["GTs"][0]["sample_token"]][0].class_id
    assert vec["cls_name"] == CLASS_NAMES[vec["type"]]
    assert vec["pts_num"] == len(vec["pts"])
    back = load_gt_json(path)
    _same(gts, back, scores=False)
    # The numpy fast path and plain json agree.
    _same(back, gt_from_dict(raw), scores=False)
    assert any(e.closed for v in back.values() for e in v)


def test_results_round_trip_list_layout_and_confidence_level(tmp_path):
    preds, _ = random_dataset(5, num_preds=12, seed=4)
    path = tmp_path / "results.json"
    save_results_json(path, preds, {"use_camera": True})
    raw = json.loads(path.read_text())
    assert raw["meta"] == {"use_camera": True}
    assert isinstance(raw["results"], list)
    vec = raw["results"][0]["vectors"][0]
    assert set(vec) == {"pts", "pts_num", "cls_name", "type", "confidence_level"}
    first = preds[raw["results"][0]["sample_token"]][0]
    assert vec["confidence_level"] == first.score and vec["type"] == first.class_id
    back = load_results_json(path)
    _same(preds, back, scores=True)
    _same(back, results_from_dict(raw), scores=True)
    # Rounded coordinates: within half a unit of the last decimal.
    save_results_json(path, preds, decimals=4)
    rounded = load_results_json(path)
    for token, elements in preds.items():
        for x, y in zip(elements, rounded[token], strict=True):
            assert np.abs(x.pts_bev - y.pts_bev).max() <= 5e-5 + 1e-12


def test_reading_pretty_printed_and_hand_written_files(tmp_path):
    data = {
        "meta": {},
        "results": [
            {
                "sample_token": "a",
                "vectors": [
                    {"pts": [[0, 0], [1, 1.5]], "cls_name": "boundary", "confidence_level": 0.5},
                    {"pts": [[0, 0], [1, 0], [1, 1], [0, 0]], "type": 1, "confidence_level": 1},
                ],
            }
        ],
    }
    path = tmp_path / "r.json"
    path.write_text(json.dumps(data, indent=2))  # line breaks inside the point lists
    back = load_results_json(path)["a"]
    assert back[0].class_id == MapClass.BOUNDARY and back[0].pts_bev.tolist() == [[0, 0], [1, 1.5]]
    assert back[1].closed and back[1].score == 1.0


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("{", "not valid JSON"),
        ('{"GTs": {}}', "must be a list"),
        ('{"nothing": []}', "key 'GTs'"),
        ('{"GTs": [{"vectors": []}]}', "sample_token"),
        ('{"GTs": [{"sample_token": "a", "vectors": [{"pts": [[0, 0], [1, 1]]}]}]}', "cls_name"),
        ('{"GTs": [{"sample_token": "a", "vectors": [{"pts": [], "type": 0}]}]}', "non-empty"),
        ('{"GTs": [{"sample_token": "a", "vectors": [{"pts": [[0, 0]], "type": 7}]}]}', "type"),
        ('{"GTs": [{"sample_token": "a"}, {"sample_token": "a"}]}', "twice"),
    ],
)
def test_malformed_files_raise_a_clear_error(tmp_path, text, match):
    path = tmp_path / "gt.json"
    path.write_text(text)
    with pytest.raises(EvalFormatError, match=match):
        load_gt_json(path)


def test_maptr_eval_from_files_prints_writes_json_and_plots(tmp_path, capsys):
    preds, gts = random_dataset(12, num_preds=20, seed=8)
    save_results_json(tmp_path / "r.json", preds)
    save_gt_json(tmp_path / "g.json", gts)
    out, plot = tmp_path / "out" / "metrics.json", tmp_path / "pr.png"
    rc = main(
        [
            "--pred", str(tmp_path / "r.json"), "--gt", str(tmp_path / "g.json"),
            "--json", str(out), "--pr-plot", str(plot),
        ]
    )  # fmt: skip
    assert rc == 0
    table = capsys.readouterr().out
    assert "mAP" in table and "ped_crossing" in table
    metrics = json.loads(out.read_text())
    expected = evaluate(preds, gts)
    assert metrics["unit"] == "percent"
    assert metrics["mAP"] == pytest.approx(expected.map_pct)
    assert metrics["classes"]["divider"]["AP_per_threshold"]["0.5"] == pytest.approx(
        expected.ap_pct[0, 0]
    )
    assert plot.stat().st_size > 10_000 and plot.read_bytes()[:4] == b"\x89PNG"


def test_maptr_eval_reports_bad_input_in_one_line(tmp_path, capsys):
    (tmp_path / "g.json").write_text('{"GTs": []}')
    rc = main(["--pred", str(tmp_path / "missing.json"), "--gt", str(tmp_path / "g.json")])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("maptr-eval: error:") and "\n" not in err
    with pytest.raises(SystemExit):
        main(["--pred", str(tmp_path / "g.json")])  # --gt missing: argparse usage error
    save_results_json(tmp_path / "r.json", {"unknown": [MapElement(0, np.zeros((2, 2)), 0.5)]})
    assert main(["--pred", str(tmp_path / "r.json"), "--gt", str(tmp_path / "g.json")]) == 2
    assert "without ground truth" in capsys.readouterr().err
