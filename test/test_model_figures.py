"""scripts/model_figures.py end to end: the shipped model against an untrained one on two
short synthetic scenes, every figure file the model card keeps in docs/model/, and the check
against recorded figures."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import pytest

from maptr_ros.data.synth import SynthConfig, generate_dataset
from maptr_ros.evaluation import evaluate, load_gt_json, load_results_json
from maptr_ros.runtime.predictor import default_checkpoint

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "model_figures.py"


def _load_script():
    spec = importlib.util.spec_from_file_location("model_figures", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_model_figures_writes_the_cards_files_and_checks_them(tmp_path, capsys, small_checkpoint):
    figures = _load_script()
    # Two one-second validation scenes (two key frames each) at the shipped model's scale.
    config = SynthConfig(scenes=2, val_scenes=2, seed=41, image_scale=0.2, scene_seconds=1.0)
    data = tmp_path / "synth"
    generate_dataset(data, config, progress=False)
    out = tmp_path / "out"
    # The trained model is "new" and the untrained one "previous": their figures differ, so
    # a file written from the wrong run or the wrong results cannot pass as the right one.
    rc = figures.main([
        "--model", str(default_checkpoint()), "--previous", str(small_checkpoint),
        "--data", str(data), "--data777", str(data), "--out", str(out),
        "--version", config.version,
    ])  # fmt: skip
    assert rc == 0
    for name in figures.FIGURES:
        assert (out / f"{name}.json").exists(), name
    assert (out / "model_pr.png").stat().st_size > 1000

    table = json.loads((out / "val_fp32.json").read_text())
    previous_table = json.loads((out / "val_previous_fp32.json").read_text())
    assert table["num_samples"] == 4
    # Loose bounds: any trained model finds some of the map, an untrained one almost none.
    assert table["mAP"] > 5.0
    assert previous_table["mAP"] < table["mAP"]
    assert json.loads((out / "val_auto.json").read_text())["mAP"] > 5.0

    # The table is the saved results scored against the saved ground truth, and that ground
    # truth (scores 1) scored as results is a perfect map.
    preds = load_results_json(out / "val_model.json")
    gts = load_gt_json(out / "val_gt.json")
    assert len(gts) == 4
    assert evaluate(preds, gts).map_pct == pytest.approx(table["mAP"], abs=1e-9)
    assert evaluate(gts, gts).map_pct == pytest.approx(100.0)

    # The comparison pairs the right results with the right names, previous as reference.
    comparison = json.loads((out / "compare_val.json").read_text())
    assert comparison["reference"] == "previous"
    assert comparison["num_units"] == 2
    assert comparison["runs"]["new"]["AP"]["mAP"] == pytest.approx(table["mAP"], abs=1e-9)
    assert comparison["runs"]["previous"]["AP"]["mAP"] == pytest.approx(
        previous_table["mAP"], abs=1e-9
    )
    assert comparison["runs"]["new"]["difference_90"]["mAP"][1] > 0.0
    assert f"val_fp32: mAP {table['mAP']:.2f}" in capsys.readouterr().out

    # Against itself every difference is zero; a changed figure shows by how much.
    expected = tmp_path / "expected"
    shutil.copytree(out, expected)
    assert set(figures.largest_differences(out, expected).values()) == {0.0}
    changed = json.loads((expected / "seed777_fp32.json").read_text())
    changed["mAP"] += 0.5
    (expected / "seed777_fp32.json").write_text(json.dumps(changed))
    (expected / "val_auto.json").unlink()
    found = figures.largest_differences(out, expected)
    assert found["seed777_fp32"] == pytest.approx(0.5)
    assert found["val_auto"] == f"no {expected / 'val_auto.json'}"
    assert found["val_fp32"] == 0.0
