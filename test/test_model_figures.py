"""scripts/model_figures.py end to end: two untrained models on a tiny dataset, every figure
file the model card keeps in docs/model/, and the check against recorded figures."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import pytest
import torch
from nuscenes_tiny import VERSION, write_dataset

from maptr_ros.checkpoint import model_payload, save_checkpoint
from maptr_ros.evaluation import evaluate, load_gt_json, load_results_json
from maptr_ros.model import build_model, get_config

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "model_figures.py"


def _load_script():
    spec = importlib.util.spec_from_file_location("model_figures", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _untrained(path: Path, seed: int) -> Path:
    torch.manual_seed(seed)
    config = get_config("small")
    save_checkpoint(path, model_payload(build_model(config), config))
    return path


def test_model_figures_writes_the_cards_files_and_checks_them(tmp_path, capsys):
    figures = _load_script()
    model = _untrained(tmp_path / "new.pt", seed=0)
    previous = _untrained(tmp_path / "old.pt", seed=1)
    data = write_dataset(tmp_path / "tiny", num_samples=2)
    out = tmp_path / "out"
    rc = figures.main([
        "--model", str(model), "--previous", str(previous), "--data", str(data),
        "--data777", str(data), "--out", str(out), "--version", VERSION, "--split", "all",
    ])  # fmt: skip
    assert rc == 0
    for name in figures.FIGURES:
        assert (out / f"{name}.json").exists(), name
    assert (out / "model_pr.png").stat().st_size > 1000

    # The fp32 table is the model's results scored against the saved ground truth.
    table = json.loads((out / "val_fp32.json").read_text())
    preds = load_results_json(out / "val_model.json")
    gts = load_gt_json(out / "val_gt.json")
    assert table["num_samples"] == len(gts) == 2
    assert evaluate(preds, gts).map_pct == pytest.approx(table["mAP"], abs=1e-9)
    comparison = json.loads((out / "compare_val.json").read_text())
    assert comparison["reference"] == "previous"
    assert comparison["runs"]["new"]["AP"]["mAP"] == pytest.approx(table["mAP"], abs=1e-9)
    previous_table = json.loads((out / "val_previous_fp32.json").read_text())
    assert comparison["runs"]["previous"]["AP"]["mAP"] == pytest.approx(
        previous_table["mAP"], abs=1e-9
    )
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
