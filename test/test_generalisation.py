"""The generalisation figures (``maptr_ros.evaluation.generalisation``) and the script that
writes them for the model card (``scripts/generalisation.py``'s seed rule)."""

from __future__ import annotations

import importlib.util
import itertools
import sys
from pathlib import Path

import numpy as np
import pytest

from maptr_ros.bench.evaluator import random_dataset
from maptr_ros.evaluation import evaluate
from maptr_ros.evaluation import generalisation as gen
from maptr_ros.evaluation.evaluator import match_detections

ROOT = Path(__file__).resolve().parents[1]
SCENES = [f"scene-{i // 3}" for i in range(12)]  # 4 scenes of 3 samples


@pytest.fixture(scope="module")
def run():
    preds, gts = random_dataset(12, num_preds=30, seed=7)
    return preds, gts, match_detections(preds, gts)


def subset(mapping: dict, keep: list[int]) -> dict:
    tokens = list(mapping)
    return {tokens[i]: mapping[tokens[i]] for i in keep}


def test_a_scene_alone_is_the_evaluator_on_its_samples(run):
    preds, gts, det = run
    maps = gen.scene_maps(det, SCENES)
    assert list(maps) == ["scene-0", "scene-1", "scene-2", "scene-3"]
    for k, name in enumerate(maps):
        keep = [3 * k, 3 * k + 1, 3 * k + 2]
        want = evaluate(subset(preds, keep), subset(gts, keep)).map_pct
        assert maps[name] == pytest.approx(want, abs=1e-9)


def test_the_worst_subset_is_the_lowest_of_all(run):
    _, _, det = run
    value, scenes = gen.worst_subset(det, SCENES, 2)
    every = [gen.scene_subset_map(det, SCENES, s) for s in itertools.combinations(
        dict.fromkeys(SCENES), 2)]  # fmt: skip
    assert value == pytest.approx(min(every)) and len(scenes) == 2
    assert gen.worst_subset(det, SCENES, 5) is None  # only 4 scenes


def test_set_figures_hold_together(run):
    preds, gts, det = run
    figures = gen.set_figures(det, SCENES, subset_size=2, replicates=200)
    assert figures.map == pytest.approx(evaluate(preds, gts).map_pct, abs=1e-9)
    assert figures.interval[0] <= figures.map <= figures.interval[1]
    assert min(figures.scenes.values()) <= figures.worst_subset[0] <= figures.map
    out = figures.to_dict()
    assert out["num_samples"] == 12 and set(out["AP"]) == {"divider", "ped_crossing", "boundary"}


def test_a_run_against_itself_differs_by_nothing_and_another_by_its_map(run):
    preds, gts, det = run
    diff, interval = gen.paired_difference(det, det, SCENES, replicates=100)
    assert diff == 0.0 and interval == (0.0, 0.0)
    empty = match_detections({t: [] for t in gts}, gts)
    diff, (lo, hi) = gen.paired_difference(empty, det, SCENES, replicates=100)
    assert diff == pytest.approx(evaluate(preds, gts).map_pct) and 0 < lo <= hi


def test_a_sample_alone_counts_only_its_classes(run):
    _, gts, det = run
    values = [gen.sample_map(det, i, len(gts)) for i in range(len(gts))]
    assert all(np.isnan(v) or 0.0 <= v <= 100.0 for v in values)
    assert not all(np.isnan(values))


def test_the_script_refuses_training_and_selection_seeds(capsys):
    spec = importlib.util.spec_from_file_location(
        "generalisation", ROOT / "scripts" / "generalisation.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclass looks itself up there
    spec.loader.exec_module(module)
    used = module.used_seeds(module.STAGES)
    # stage 18 trained on the fresh roots 9110 to 9121; 9101 to 9103 are the card's table
    assert {777, 2026, 9110, 9121} <= used and not {9101, 9102, 9103} & used
    status = module.main(["--roots", "/nonexistent", "--seeds", "777", "--low-roots", "/x"])
    assert status != 0
    assert "seeds [777] are training or selection data" in capsys.readouterr().err
