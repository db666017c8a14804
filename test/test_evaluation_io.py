"""Tests of the reference JSON layouts and of maptr-eval's file route."""

from __future__ import annotations

import json
from decimal import ROUND_DOWN, ROUND_UP, Decimal

import numpy as np
import pytest

from maptr_ros.bench.evaluator import random_dataset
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
from maptr_ros.evaluation.cli import main
from maptr_ros.formats import pts_reader
from maptr_ros.formats.pts_reader import split_point_arrays
from maptr_ros.formats.reference_json import _fast_samples, gt_from_dict, results_from_dict


def _same(a: dict, b: dict, scores: bool) -> None:
    assert list(a) == list(b)
    for token, elements in a.items():
        assert len(elements) == len(b[token])
        for x, y in zip(elements, b[token], strict=True):
            assert x.class_id == y.class_id
            assert x.closed == y.closed
            assert np.array_equal(x.pts_bev, y.pts_bev, equal_nan=True)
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


def _same_bits(a: dict, b: dict, scores: bool) -> None:
    """``_same``, and the coordinates equal bit for bit (-0.0 is not 0.0)."""
    _same(a, b, scores)
    for token, elements in a.items():
        for x, y in zip(elements, b[token], strict=True):
            assert x.pts_bev.dtype == y.pts_bev.dtype == np.float64
            assert np.array_equal(x.pts_bev.view(np.uint64), y.pts_bev.view(np.uint64))
            assert type(x.class_id) is type(y.class_id) and type(x.score) is type(y.score)


# Whitespace everywhere JSON allows it, exponents, negative numbers (-0 is the integer 0),
# integers, more digits than a double holds, a class by name, a closed ring, a sample
# with an empty vector list and one without the key.
_ODD_GT = """{ "GTs" : [
  {"sample_token": "odd", "vectors": [
    {"type": 0, "pts":[ [ -0 ,-0.0],[1E3,
       -2.5e-3 ] ,\t[ 12345678901234567890123 , 0.1000000000000000055511151231257827 ] ,
       [-7, 3e+2], [ 1.5E-07,-98765432109876543e-30 ]\r\n ]},
    {"pts" :
      [[0, 0], [4, 0], [4, 3], [0, 0]], "cls_name": "ped_crossing"},
    {"pts": [[9007199254740993, 2.2250738585072014e-308], [1e23, 5e-324]], "type": 2}
  ]},
  {"sample_token": "empty", "vectors": [ ]},
  {"sample_token": "no vectors key"}
]}"""


@pytest.mark.parametrize("chunk", [1, 2, pts_reader.CHUNK_ARRAYS])
def test_fast_reader_equals_plain_json_on_odd_formatting(tmp_path, monkeypatch, chunk):
    monkeypatch.setattr(pts_reader, "CHUNK_ARRAYS", chunk)  # chunk borders, threads
    raw = _ODD_GT.encode()
    assert split_point_arrays(raw) is not None  # the numpy route, not the json fall-back
    fast = _fast_samples(raw, "GTs", False)
    assert fast is not None
    plain = gt_from_dict(json.loads(_ODD_GT))
    _same_bits(fast, plain, scores=False)
    assert fast["empty"] == [] and fast["no vectors key"] == []
    assert fast["odd"][1].class_id == MapClass.PED_CROSSING and fast["odd"][1].closed
    assert np.signbit(fast["odd"][0].pts_bev[0]).tolist() == [False, True]
    path = tmp_path / "gt.json"
    path.write_text(_ODD_GT)
    _same_bits(load_gt_json(path), plain, scores=False)
    # The results layout: integer and float scores.
    results = _ODD_GT.replace('"GTs"', '"meta": {"x": 1}, "results"').replace(
        '"pts"', '"confidence_level": 0.25, "pts"'
    )
    results = results.replace(
        '{"type": 0, "confidence_level": 0.25', '{"type": 0, "confidence_level": 1'
    )
    assert _fast_samples(results.encode(), "results", True) is not None
    path.write_text(results)
    _same_bits(load_results_json(path), results_from_dict(json.loads(results)), scores=True)


def _number_texts(rng: np.random.Generator) -> list[str]:
    """JSON numbers that are hard to read exactly: ties, long mantissas, extreme exponents."""
    texts = [
        "0", "-0", "0.0", "-0.0", "0e0", "-0E-0", "1e22", "1e23", "9007199254740993",
        "9007199254740993.0", "90071992547409930e-1", "18014398509481986", "0.1", "1e-7",
        "123456789012345678", "1234567890123456789", "12345678901234567890", "5e-324",
        "2.4703282292062327e-324", "1.7976931348623157e308", "1e400", "-1e400",
        "2.2250738585072011e-308", "1.00000000000000011102230246251565404236316680908203125",
        "1.0000000000000001110223024625156540423631668090820312", "7.2057594037927933e16",
        "1.0000000000000001110223024625156540423631668090820313", "9.5e-1", "123.456e-2",
    ]  # fmt: skip
    for _ in range(600):
        texts.append(repr(float(rng.uniform(-60, 60))))
        texts.append(repr(float(rng.normal() * 10.0 ** rng.integers(-30, 30))))
        digits = "".join(map(str, rng.integers(0, 10, int(rng.integers(1, 21)))))
        texts.append(f"-{int(digits)}e{int(rng.integers(-30, 30))}")
        texts.append(f"{int(digits) % 10**8}.{digits}")
        # 19 digits next to the midpoint of two doubles: rounding twice would go wrong.
        d = float(rng.uniform(-60, 60)) * 10.0 ** int(rng.integers(-8, 8))
        mid = (Decimal(d) + Decimal(float(np.nextafter(d, np.inf)))) / 2
        for rounding in (ROUND_DOWN, ROUND_UP):
            texts.append(f"{mid.quantize(Decimal(1).scaleb(mid.adjusted() - 18), rounding):e}")
    return texts


@pytest.mark.parametrize("long_double", [True, False])
def test_numbers_read_exactly_as_json_reads_them(monkeypatch, long_double):
    if not long_double:  # as where numpy's long double is a double: more go to float()
        monkeypatch.setattr(pts_reader, "_POW10_LD", None)
    texts = _number_texts(np.random.default_rng(5))
    texts += texts[-1:] * (len(texts) % 2)
    pairs = ", ".join(f"[{a}, {b}]" for a, b in zip(texts[0::2], texts[1::2], strict=True))
    text = '{"GTs": [{"sample_token": "t", "vectors": [{"pts": [' + pairs + '], "type": 0}]}]}'
    split = split_point_arrays(text.encode())
    assert split is not None
    want = np.asarray(json.loads(text)["GTs"][0]["vectors"][0]["pts"], dtype=np.float64)
    assert np.array_equal(split[1].view(np.uint64), want.view(np.uint64))


def test_point_arrays_of_several_chunks_some_empty(monkeypatch):
    monkeypatch.setattr(pts_reader, "CHUNK_ARRAYS", 2)
    arrays = ["[]", "[ ]", "[[1, 2]]", "[]", "[[3,4],[5,6]]"]
    vectors = ", ".join('{"pts": ' + a + ', "type": 0}' for a in arrays)
    text = '{"GTs": [{"sample_token": "a", "vectors": [' + vectors + "]}]}"
    skeleton, points, counts = split_point_arrays(text.encode())
    assert counts.tolist() == [0, 0, 1, 0, 2]
    assert points.tolist() == [[1, 2], [3, 4], [5, 6]]
    assert json.loads(skeleton) == {"GTs": [{"sample_token": "a", "vectors": [
        {"pts": 0, "type": 0}] * 5}]}  # fmt: skip
    with pytest.raises(EvalFormatError, match="non-empty"):  # json's route words the error
        gt_from_dict(json.loads(text))


def test_files_the_fast_reader_leaves_to_json_read_the_same(tmp_path):
    vec = '{"pts": [[1, 2, 3], [4, 5, 6]], "type": 0}'  # 3-D points: x and y are kept
    odd = [
        '{"GTs": [{"sample_token": "a", "vectors": [' + vec + "]}]}",
        '{"meta": {"pts": [[9, 9]]}, "GTs": [{"sample_token": "a", "vectors": [{"pts": '
        '[[1, 2], [3, 4]], "type": 0}]}]}',  # a "pts" outside the vectors
        '{"GTs": [{"sample_token": "a", "vectors": [{"pts": [[1, 2], [3, NaN]], "type": 1}]}]}',
        '{"meta": {"b\\"pts": [[5, 5]]}, "GTs": [{"sample_token": "a\\"pts\\": [[6, 6]]", '
        '"vectors": [{"pts": [[1, 2], [3, 4]], "type": 1}]}]}',  # keys and tokens like "pts"
    ]
    for i, text in enumerate(odd):
        path = tmp_path / f"gt{i}.json"
        path.write_text(text)
        assert _fast_samples(text.encode(), "GTs", False) is None
        _same_bits(load_gt_json(path), gt_from_dict(json.loads(text)), scores=False)
    assert load_gt_json(tmp_path / "gt0.json")["a"][0].pts_bev.tolist() == [[1, 2], [4, 5]]


@pytest.mark.parametrize(
    "pts",
    ["[[1, 2], [3 4]]", "[[1.2.3, 0]]", "[[01, 2]]", "[[1., 2]]", "[[.5, 2]]", "[[1, 2]",
     "[[1, 2], [3, 4],]", "[[-, 2]]", "[[1e, 2]]", "[[+1, 2]]", "[[1, 2] [3, 4]]"],
)  # fmt: skip
def test_a_malformed_point_array_is_an_error_naming_the_file(tmp_path, pts):
    text = '{"GTs": [{"sample_token": "a", "vectors": [{"pts": ' + pts + ', "type": 0}]}]}'
    path = tmp_path / "broken_gt.json"
    path.write_text(text)
    with pytest.raises(EvalFormatError, match=r"broken_gt\.json: not valid JSON"):
        load_gt_json(path)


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
