#!/usr/bin/env python3
"""Write the model card's tables (``models/README.md``) from the figure files in
``docs/model/`` and the stage list ``docs/model/stages.yaml``.

    scripts/model_card.py            # rewrite the generated regions of the card
    scripts/model_card.py --check    # exit 1 (with a diff) where the card differs
    scripts/model_card.py --commands 17   # stage 17's data and training commands

The card marks each generated region ``<!-- generated: NAME -->`` ... ``<!-- end generated
-->``; everything outside them is written by hand. Figures are read, never typed: a figure
file changed without the card, or the card without the file, fails ``--check``
(``test/test_model_card.py``).
"""

from __future__ import annotations

import argparse
import difflib
import json
import re
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ROOT / "docs" / "model"
CARD = ROOT / "models" / "README.md"
CLASSES = ("divider", "ped_crossing", "boundary")

#: The headline table: (set, run, figure file) of this model and the one it replaced.
HEADLINE = (
    ("validation", "fp32 (reference path)", "val_fp32"),
    ("validation", "auto (the node's default path)", "val_auto"),
    ("validation", "stage 17 (the previous model), fp32", "stage17_val_fp32"),
    ("seed 777, 15 scenes", "fp32 (reference path)", "seed777_fp32"),
    ("seed 777, 15 scenes", "auto (the node's default path)", "seed777_auto"),
    ("seed 777, 15 scenes", "stage 17 (the previous model), fp32", "stage17_seed777_fp32"),
    ("seed 777 at 1600 x 900", "fp32 (reference path)", "seed777f_fp32"),
    ("seed 777 at 1600 x 900", "stage 17 (the previous model), fp32", "stage17_seed777f_fp32"),
)
#: The comparison with the previous model: (set, ``maptr-compare --json`` file).
COMPARISON = (
    ("validation", "compare_val"),
    ("seed 777, 15 scenes", "compare_seed777"),
    ("seed 777 at 1600 x 900", "compare_seed777f"),
)

_REGION = re.compile(
    r"(<!-- generated: (?P<name>[a-z_]+) -->\n)(?P<body>.*?)(<!-- end generated -->)", re.S
)


def load_stages(path: Path | None = None) -> dict:
    """The stage list (``stages.yaml``): ``data`` (root -> command) and ``stages``."""
    return yaml.safe_load((path or FIGURES / "stages.yaml").read_text())


def _figure(figures: Path, name: str) -> dict:
    return json.loads((figures / f"{name}.json").read_text())


def _new_run(comparison: dict) -> dict:
    """The compared run (the one with an interval) of a ``maptr-compare`` file."""
    (run,) = (r for name, r in comparison["runs"].items() if name != comparison["reference"])
    return run


def _interval(comparison: dict, key: str = "mAP") -> str:
    """``+1.8 [+1.4, +2.2]``: the compared run minus the reference, 90 % interval."""
    run = _new_run(comparison)
    diff = run["AP"][key] - comparison["runs"][comparison["reference"]]["AP"][key]
    low, high = run["difference_90"][key]
    return f"{diff:+.1f} [{low:+.1f}, {high:+.1f}]"


def _row(cells) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def _table(header: list[str], rows: list[list]) -> list[str]:
    return [_row(header), "|" + "---|" * len(header), *(_row(r) for r in rows)]


def _thresholds(node: dict) -> str:
    return " / ".join(f"{v:.1f}" for v in node.values())


def results_table(figures: Path = FIGURES) -> list[str]:
    """This model and the previous one, per class, on validation and the seed-777 scenes."""
    header = ["set", "run"]
    for name in CLASSES:
        header += [f"{name} AP@0.5/1/1.5 m", f"{name} AP"]
    header += ["mAP@0.5/1/1.5 m", "mAP"]
    rows = []
    for set_name, run, file in HEADLINE:
        table = _figure(figures, file)
        cells = [set_name, run]
        for name in CLASSES:
            cls = table["classes"][name]
            cells += [_thresholds(cls["AP_per_threshold"]), f"{cls['AP']:.1f}"]
        cells += [_thresholds(table["mAP_per_threshold"]), f"**{table['mAP']:.1f}**"]
        rows.append(cells)
    return _table(header, rows)


def comparison_table(figures: Path = FIGURES) -> list[str]:
    """This model minus the previous one: paired scene bootstrap, 90 % intervals."""
    header = ["set", "scenes", *CLASSES, "mAP"]
    rows = []
    for set_name, file in COMPARISON:
        comparison = _figure(figures, file)
        cells = [set_name, comparison["num_units"], *(_interval(comparison, c) for c in CLASSES)]
        rows.append([*cells, f"**{_interval(comparison)}**"])
    return _table(header, rows)


STAGE_HEADER = [
    "stage", "machine", "from", "training scenes", "steps", "hours", "validation mAP",
    "gain over the row above", "per 1000 steps since it", "seed-777 mAP",
    "against the shipped model: validation", "against the shipped model: seed 777",
    "train480 mAP", "train480 - validation",
]  # fmt: skip


def stage_table(figures: Path = FIGURES, stages: list[dict] | None = None) -> list[str]:
    """One row per training stage: its validation mAP, the gain over the row above and that
    gain per 1000 steps trained since the row above's checkpoint, its mAP on the seed-777
    scenes, the ship rule's comparisons, and its fit to the first 480 training samples."""
    stages = load_stages()["stages"] if stages is None else stages
    rows, above = [], None
    for stage in stages:
        compare = {}
        if "compare" in stage:
            for split in ("val", "seed777"):
                compare[split] = _figure(figures, f"{stage['compare']}_{split}")
        if compare:
            val = _new_run(compare["val"])["AP"]["mAP"]
            seed777 = _new_run(compare["seed777"])["AP"]["mAP"]
        else:
            val = _figure(figures, stage["val"])["mAP"]
            seed777 = _figure(figures, stage["seed777"])["mAP"] if "seed777" in stage else None
        base = above
        if stage.get("gain_over") == "compare":
            base = compare["val"]["runs"][compare["val"]["reference"]]["AP"]["mAP"]
        gain = rate = fit = gap = ""
        if base is not None:
            gain = f"{val - base:+.1f}"
            steps = stage.get("steps_since_above", stage["steps"])
            rate = f"{(val - base) / steps * 1000:.2f}"
        if "train480" in stage:
            train480 = _figure(figures, stage["train480"])["mAP"]
            fit, gap = f"{train480:.1f}", f"{train480 - val:.1f}"
        rows.append([
            stage["name"], stage["machine"], stage["from"], stage["scenes"], stage["steps"],
            stage["hours"], f"{val:.1f}", gain, rate,
            "" if seed777 is None else f"{seed777:.1f}",
            _interval(compare["val"]) if compare else "",
            _interval(compare["seed777"]) if compare else "",
            fit, gap,
        ])  # fmt: skip
        above = val
    return _table(STAGE_HEADER, rows)


def line_summary(stages: list[dict] | None = None) -> list[str]:
    """The steps and hours of the stages this file descends from."""
    stages = load_stages()["stages"] if stages is None else stages
    line = [s for s in stages if s.get("in_line", True)]
    steps = sum(s["line_steps"] if "line_steps" in s else s["steps"] for s in line)
    hours = sum(s["line_hours"] if "line_hours" in s else float(s["hours"]) for s in line)
    numbers = ", ".join(str(s["stage"]) for s in line)
    left_out = ", ".join(str(s["stage"]) for s in stages if not s.get("in_line", True))
    steps_text = f"{steps:,}".replace(",", " ")
    return [
        f"This file's line: stages {numbers} (not {left_out}): {steps_text} steps of 4 samples, "
        f"about {hours:.1f} hours of two CPU cores."
    ]


#: ``scripts/generalisation.py``'s figure file: the model on fresh seeds at two image sizes.
GENERALISATION = "generalisation"
#: Other models on the same fresh seeds, a pooled row each: (row name, figure file), shown
#: where the file is present.
GENERALISATION_OTHERS = (("stage 17 (the previous model)", "stage17_generalisation"),)


def _with_interval(node: dict) -> str:
    low, high = node["interval_90"]
    return f"{node['mAP']:.1f} [{low:.1f}, {high:.1f}]"


def _signed_interval(node: dict | None) -> str:
    if node is None:
        return ""
    low, high = node["interval_90"]
    return f"{node['mAP']:+.1f} [{low:+.1f}, {high:+.1f}]"


def generalisation_table(figures: Path = FIGURES) -> list[str]:
    """mAP on fresh seeds at both image sizes (90 % scene-bootstrap intervals), the paired
    difference, the worst set of a few scenes, the scene spread; then the worst scenes with
    links to their pictures."""
    table = _figure(figures, GENERALISATION)
    sets = table["sets"]
    full, low = sets[0]["full_size"], sets[0]["low_size"]
    size = table["protocol"].rsplit(": ", 1)[-1]
    header = ["set", "scenes", "samples", f"{full} mAP", f"{low} mAP",
              f"{full} minus {low}", f"worst {size} at {full}", f"scene mAP at {full}: min / max",
              f"worst {size} at {low}"]  # fmt: skip
    rows = []

    def worst(node: dict) -> str:
        return "" if node["worst_subset"] is None else f"{node['worst_subset']['mAP']:.1f}"

    for s in sets:
        a, b = s["sizes"][full], s["sizes"][low]
        spread = a["scene_mAP"].values()
        rows.append([s["name"], s["scenes"], a["num_samples"], _with_interval(a),
                     _with_interval(b), _signed_interval(s["difference"]), worst(a),
                     f"{min(spread):.1f} / {max(spread):.1f}", worst(b)])  # fmt: skip
    pool = table["pooled"]
    a, b = pool["sizes"][full], pool["sizes"][low]
    rows.append([f"pooled, {len(sets)} set(s) (mean of the sets: {a['mean_over_sets']:.1f} / "
                 f"{b['mean_over_sets']:.1f})", sum(s["scenes"] for s in sets), a["num_samples"],
                 f"**{_with_interval(a)}**", f"**{_with_interval(b)}**",
                 _signed_interval(pool["difference"]), worst(a), "", worst(b)])  # fmt: skip
    for name, file in GENERALISATION_OTHERS:
        if not (figures / f"{file}.json").exists():
            continue
        other = _figure(figures, file)
        if [s["name"] for s in other["sets"]] != [s["name"] for s in sets]:
            raise SystemExit(f"{file}.json is not on the sets of {GENERALISATION}.json")
        pool = other["pooled"]
        a, b = pool["sizes"][full], pool["sizes"][low]
        rows.append([f"{name}, pooled (mean of the sets: {a['mean_over_sets']:.1f} / "
                     f"{b['mean_over_sets']:.1f})", sum(s["scenes"] for s in other["sets"]),
                     a["num_samples"], _with_interval(a), _with_interval(b),
                     _signed_interval(pool["difference"]), worst(a), "", worst(b)])  # fmt: skip
    lines = _table(header, rows)
    lines += ["", f"Worst scenes at {full} (their worst sample drawn: predictions over the "
              "ground truth):", ""]  # fmt: skip
    for w in table["worst_scenes"]:
        values = ", ".join(f"{k} {v:.1f}" for k, v in w["mAP"].items())
        links = []
        for shown_size, paths in w["pictures"].items():
            for path in paths:
                kind = "cameras" if path.endswith("_cameras.jpg") else "BEV"
                links.append(f"[{kind} {shown_size}](../{path})")
        lines.append(f"- {w['set']}, {w['scene']}: mAP {values}; sample `{w['sample']}` "
                     f"(mAP {w['sample_mAP']:.1f}) {' '.join(links)}")  # fmt: skip
    return lines


def regions(figures: Path = FIGURES, stages: list[dict] | None = None) -> dict[str, list[str]]:
    """Every generated region's lines, by name."""
    return {
        "results": results_table(figures),
        "comparison": comparison_table(figures),
        "generalisation": generalisation_table(figures),
        "stages": stage_table(figures, stages),
        "line": line_summary(stages),
    }


def render(card: str, generated: dict[str, list[str]]) -> str:
    """The card with every generated region replaced; an unknown or missing region raises."""
    seen = set()

    def fill(match: re.Match) -> str:
        name = match["name"]
        if name not in generated:
            raise KeyError(f"the card has a region {name!r} the script does not generate")
        seen.add(name)
        return match.group(1) + "\n".join(generated[name]) + "\n" + match.group(4)

    text = _REGION.sub(fill, card)
    missing = set(generated) - seen
    if missing:
        raise KeyError(f"the card lacks the generated regions {sorted(missing)}")
    return text


def commands(stage_number: int, stages: dict | None = None) -> list[str]:
    """The commands of one stage: its data roots' ``maptr-synth`` and its ``maptr-train``."""
    stages = load_stages() if stages is None else stages
    (stage,) = (s for s in stages["stages"] if s["stage"] == stage_number)
    return [*(stages["data"][root] for root in stage["data"]), *stage["commands"]]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only compare; exit 1 on a change")
    parser.add_argument("--commands", type=int, metavar="STAGE", help="print a stage's commands")
    parser.add_argument("--card", type=Path, default=CARD)
    parser.add_argument("--figures", type=Path, default=FIGURES)
    args = parser.parse_args(argv)
    if args.commands is not None:
        print("\n".join(commands(args.commands, load_stages(args.figures / "stages.yaml"))))
        return 0
    card = args.card.read_text()
    stages = load_stages(args.figures / "stages.yaml")["stages"]
    new = render(card, regions(args.figures, stages))
    if args.check:
        if new != card:
            sys.stdout.writelines(
                difflib.unified_diff(
                    card.splitlines(True), new.splitlines(True), str(args.card), "generated"
                )
            )
            print(f"\n{args.card} differs from the figure files: run scripts/model_card.py")
            return 1
        return 0
    if new != card:
        args.card.write_text(new)
        print(f"wrote {args.card}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
