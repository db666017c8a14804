"""The model card's tables are what scripts/model_card.py writes from the figure files in
docs/model/ and docs/model/stages.yaml: a figure file, the stage list or the card changed
without the others fails here. Also: every relative link of the README, the card and the
pages under docs/ leads to a file (and heading) of the repository."""

from __future__ import annotations

import importlib.util
import json
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load_script():
    spec = importlib.util.spec_from_file_location("model_card", ROOT / "scripts" / "model_card.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_the_card_is_the_scripts_output(capsys):
    script = _load_script()
    assert script.main(["--check"]) == 0, capsys.readouterr().out


def test_a_changed_figure_file_fails_the_check(tmp_path, capsys):
    script = _load_script()
    figures = tmp_path / "model"
    figures.mkdir()
    for path in (ROOT / "docs" / "model").iterdir():
        (figures / path.name).write_bytes(path.read_bytes())
    changed = json.loads((figures / "val_fp32.json").read_text())
    changed["mAP"] += 1.0
    (figures / "val_fp32.json").write_text(json.dumps(changed))
    card = tmp_path / "README.md"
    card.write_text((ROOT / "models" / "README.md").read_text())
    assert script.main(["--check", "--card", str(card), "--figures", str(figures)]) == 1
    assert "differs from the figure files" in capsys.readouterr().out
    assert script.main(["--card", str(card), "--figures", str(figures)]) == 0  # rewrites it
    assert script.main(["--check", "--card", str(card), "--figures", str(figures)]) == 0
    assert f"**{changed['mAP']:.1f}**" in card.read_text()


def test_other_models_rows_must_be_on_the_same_fresh_sets(tmp_path):
    script = _load_script()
    figures = tmp_path / "model"
    figures.mkdir()
    for path in (ROOT / "docs" / "model").iterdir():
        (figures / path.name).write_bytes(path.read_bytes())
    name, file = script.GENERALISATION_OTHERS[0]
    other = json.loads((figures / f"{script.GENERALISATION}.json").read_text())
    (figures / f"{file}.json").write_text(json.dumps(other))
    assert f"{name}, pooled" in "\n".join(script.generalisation_table(figures))
    other["sets"][0]["name"] = "seed 1"
    (figures / f"{file}.json").write_text(json.dumps(other))
    with pytest.raises(SystemExit, match="not on the sets"):
        script.generalisation_table(figures)
    (figures / f"{file}.json").unlink()
    assert f"{name}, pooled" not in "\n".join(script.generalisation_table(figures))


def test_every_figure_file_the_stages_name_exists():
    script = _load_script()
    stages = script.load_stages()
    figures = ROOT / "docs" / "model"
    for stage in stages["stages"]:
        assert stage["commands"], stage["stage"]
        assert set(stage["data"]) <= set(stages["data"]), stage["stage"]
        names = [stage.get(key) for key in ("val", "seed777", "train480")]
        if "compare" in stage:
            names += [f"{stage['compare']}_val", f"{stage['compare']}_seed777"]
        for name in filter(None, names):
            assert (figures / f"{name}.json").is_file(), (stage["stage"], name)


def _compare(reference: float, new: float) -> dict:
    run = {"AP": {"mAP": new}, "difference_90": {"mAP": [new - reference - 0.5, new - reference]}}
    runs = {"previous": {"AP": {"mAP": reference}}, "new": run}
    return {"reference": "previous", "num_units": 3, "runs": runs}


def test_gain_and_rate_follow_the_figure_files(tmp_path):
    script = _load_script()
    stages = [
        {"stage": 1, "name": "1", "machine": "m", "from": "x", "scenes": 1, "steps": 1000,
         "hours": "1", "val": "one", "seed777": "one"},
        {"stage": 2, "name": "2", "machine": "m", "from": "x", "scenes": 1, "steps": 2000,
         "hours": "1", "compare": "two", "train480": "fit"},
        {"stage": 3, "name": "3", "machine": "m", "from": "x", "scenes": 1, "steps": 500,
         "hours": "1", "compare": "three", "gain_over": "compare", "steps_since_above": 1000},
    ]  # fmt: skip
    for name, value in (("one", 40.0), ("fit", 50.0)):
        (tmp_path / f"{name}.json").write_text(json.dumps({"mAP": value}))
    for split in ("val", "seed777"):
        (tmp_path / f"two_{split}.json").write_text(json.dumps(_compare(40.0, 42.0)))
        (tmp_path / f"three_{split}.json").write_text(json.dumps(_compare(41.0, 41.5)))
    rows = [line.split(" | ") for line in script.stage_table(tmp_path, stages)[2:]]
    assert rows[0][6:10] == ["40.0", "", "", "40.0"]
    assert rows[1][6:11] == ["42.0", "+2.0", "1.00", "42.0", "+2.0 [+1.5, +2.0]"]
    assert rows[1][12:] == ["50.0", "8.0 |"]
    # Over the comparison's reference (41), per the 1000 steps since the row above's file.
    assert rows[2][6:9] == ["41.5", "+0.5", "0.50"]


_LINK = re.compile(r"\]\(([^)\s]+)\)")


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower().replace("`", ""))
    return text.replace(" ", "-")


def _documents() -> list[Path]:
    pages = sorted((ROOT / "docs").glob("*.md"))
    return [ROOT / "README.md", ROOT / "models" / "README.md", *pages]


@pytest.mark.parametrize("document", _documents(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(document):
    text = document.read_text()
    text = re.sub(r"```.*?```", "", text, flags=re.S)  # commands are not links
    broken = []
    for target in _LINK.findall(text):
        if re.match(r"[a-z]+:", target):
            continue  # https:, mailto:
        path, _, anchor = target.partition("#")
        resolved = (document.parent / path).resolve() if path else document
        if not resolved.exists():
            broken.append(target)
        elif anchor and resolved.suffix == ".md":
            headings = re.findall(r"^#+ (.*)$", resolved.read_text(), flags=re.M)
            if anchor not in {_slug(h) for h in headings}:
                broken.append(target)
    assert not broken, f"{document.relative_to(ROOT)}: {broken}"


def test_ci_runs_the_readmes_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert "```bash\nmake test\n```" in readme
    assert ci[-1] == "make test"
