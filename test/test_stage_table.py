"""The model card's stage-by-stage table is what scripts/stage_table.py prints from the figure
files in docs/model/: a figure file, or the card, changed without the other fails here."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _load_script():
    spec = importlib.util.spec_from_file_location(
        "stage_table", ROOT / "scripts" / "stage_table.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def test_the_cards_table_is_the_scripts_output():
    script = _load_script()
    card = (ROOT / "models" / "README.md").read_text().splitlines()
    table = script.stage_table()
    start = card.index(table[0])
    assert card[start : start + len(table)] == table
    assert not card[start + len(table)].startswith("|")  # no row the script does not print


def test_gain_and_rate_follow_the_figure_files(tmp_path):
    script = _load_script()
    figures = tmp_path / "figures"
    figures.mkdir()
    # Every file the stage list names, at 40 mAP, then stage 3's validation raised by 2.
    for stage in script.STAGES:
        for name in (stage.val, stage.train480, stage.baseline):
            if name:
                (figures / f"{name}.json").write_text(json.dumps({"mAP": 40.0}))
    (figures / "stage3_val_fp32.json").write_text(json.dumps({"mAP": 42.0}))
    rows = {
        line.split(" | ")[0][2:]: line.split(" | ") for line in script.stage_table(figures)[2:]
    }
    assert rows["3"][6:9] == ["42.0", "+2.0", f"{2.0 / 5120 * 1000:.2f}"]  # from stage 2's epoch 7
    assert rows["4"][7] == "-2.0"  # the row above is stage 3's 42
    assert rows["14 (not shipped)"][9:11] == ["40.0", "0.0 |"]
