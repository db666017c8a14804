#!/usr/bin/env python3
"""The model card's stage-by-stage table ("What limits it"), printed from the figure files
in ``docs/model/``: each stage's validation mAP, its gain over the row above, that gain per
1000 steps trained since the row above's checkpoint, its mAP on the first 480 training
samples and the gap between the two.

    scripts/stage_table.py [--figures docs/model]

The stage list below (start, scenes, steps, hours) is the card's training rows; the figures
are read, never typed.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

FIGURES = Path(__file__).resolve().parents[1] / "docs" / "model"


@dataclass(frozen=True)
class Stage:
    name: str
    machine: str
    start: str
    scenes: int
    steps: int
    hours: str
    val: str  # figure file (without .json) of `maptr-eval --split val`, fp32
    train480: str | None = None  # figure file of `--split train --limit 480`, where measured
    # when not `steps`: the stage started past the row above's checkpoint
    steps_since_above: int | None = None
    baseline: str | None = None  # figure file to gain over, when not the row above's


STAGES = (
    Stage(
        "1 (the first model)", "EPYC", "random backbone", 128, 5120, "1.6", "first_model_val_fp32"
    ),
    Stage(
        "2, epoch 7", "EPYC", "stage 1", 128, 8960, "4.76 (all 10 240 steps)", "stage2_val_fp32"
    ),
    Stage(
        "3",
        "EPYC",
        "stage 2's epoch 8",
        128,
        3840,
        "1.84",
        "stage3_val_fp32",
        steps_since_above=1280 + 3840,
    ),
    Stage("4", "EPYC", "stage 3's file (dense heads fresh)", 128, 2560, "1.21", "stage4_val_fp32"),
    Stage("5", "EPYC", "stage 4", 128, 5120, "2.10", "stage5_val_fp32"),
    Stage("6, epoch 5", "EPYC", "stage 5", 128, 6400, "3.62 (all 7680 steps)", "stage6_val_fp32"),
    Stage(
        "7 (not shipped)",
        "EPYC",
        "stage 6's last epoch",
        128,
        3840,
        "1.58",
        "stage7_candidate_val_fp32",
        "stage7_candidate_train480_fp32",
        steps_since_above=1280 + 3840,
    ),
    Stage("8", "EPYC", "stage 7", 268, 3200, "1.38", "stage8_val_fp32", "stage8_train480_fp32"),
    Stage("9", "EPYC", "stage 8", 408, 4080, "1.73", "stage9_val_fp32", "stage9_train480_fp32"),
    # Measured on the Xeon, so its gain is over stage 9 measured there too.
    Stage(
        "10 (not shipped)",
        "Xeon",
        "stage 9's file (dense heads fresh)",
        228,
        2000,
        "1.12",
        "stage10_candidate_val_fp32",
        "stage10_candidate_train480_fp32",
        baseline="stage9_xeon_val_fp32",
    ),
    Stage(
        "11", "Xeon", "stage 10", 368, 2800, "1.30", "stage11_val_fp32", "stage11_train480_fp32"
    ),
    Stage(
        "12", "Xeon", "stage 11", 508, 4400, "2.34", "stage12_val_fp32", "stage12_train480_fp32"
    ),
    Stage(
        "13", "Xeon", "stage 12", 508, 3600, "1.75", "stage13_val_fp32", "stage13_train480_fp32"
    ),
    Stage(
        "14 (not shipped)",
        "Xeon",
        "stage 13",
        648,
        3800,
        "1.60",
        "stage14_candidate_val_fp32",
        "stage14_candidate_train480_fp32",
    ),
    # Measured on the EPYC, so its gain is over stage 13 measured there too.
    Stage(
        "15 (not shipped)",
        "EPYC",
        "stage 13's file (dense heads fresh)",
        268,
        2200,
        "1.19",
        "stage15_candidate_val_fp32",
        "stage15_candidate_train480_fp32",
        baseline="stage13_epyc_val_fp32",
    ),
    Stage(
        "16 (not shipped)",
        "EPYC",
        "stage 15's file (dense heads carried)",
        268,
        3200,
        "1.60",
        "stage16_candidate_val_fp32",
        "stage16_candidate_train480_fp32",
    ),
    Stage(
        "17 (this file)",
        "EPYC",
        "stage 16's file (dense heads carried)",
        408,
        3500,
        "1.70",
        "val_fp32",
        "train480_fp32",
    ),
)

HEADER = (
    "| stage | machine | from | training scenes | steps | hours | validation mAP "
    "| gain over the row above | per 1000 steps since it | train480 mAP | train480 - validation |"
)


def stage_table(figures: Path = FIGURES) -> list[str]:
    """The table's markdown lines, header first."""

    def map_of(name: str) -> float:
        return json.loads((figures / f"{name}.json").read_text())["mAP"]

    lines = [HEADER, "|" + "---|" * HEADER.count(" | ") + "---|"]
    above = None
    for stage in STAGES:
        val = map_of(stage.val)
        base = map_of(stage.baseline) if stage.baseline else above
        gain = rate = fit = gap = ""
        if base is not None:
            gain = f"{val - base:+.1f}"
            rate = f"{(val - base) / (stage.steps_since_above or stage.steps) * 1000:.2f}"
        if stage.train480:
            fit = f"{map_of(stage.train480):.1f}"
            gap = f"{map_of(stage.train480) - val:.1f}"
        cells = (
            stage.name,
            stage.machine,
            stage.start,
            stage.scenes,
            stage.steps,
            stage.hours,
            f"{val:.1f}",
            gain,
            rate,
            fit,
            gap,
        )
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
        above = val
    return lines


def main(argv: list[str] | None = None) -> int:
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--figures", type=Path, default=FIGURES, help="folder of the figure files")
    args = parser.parse_args(argv)
    print("\n".join(stage_table(args.figures)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
