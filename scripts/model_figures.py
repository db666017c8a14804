#!/usr/bin/env python3
"""Re-measure the model card's figures (``models/README.md``, ``docs/model/``).

    scripts/model_figures.py --model NEW.pt --previous OLD.pt --data DATA --data777 DATA777 \\
        --out OUT [--expected docs/model]

``DATA`` is ``maptr-synth --scenes 140 --val-scenes 12 --seed 2026 --image-scale 0.2``,
``DATA777`` ``maptr-synth --scenes 15 --val-scenes 15 --seed 777 --image-scale 0.2`` (from
stage 17 on; the stages before were measured on its first 3 scenes, ``--scenes 3
--val-scenes 3``, which the larger set reproduces file for file). For
each it runs what the card names: ``maptr-eval`` of the model in fp32 (the reference path,
with its results, ground truth and, on DATA, the precision-recall plot), again with
``--precision auto --backend auto`` (the node's path), ``maptr-eval`` of the previous model,
and ``maptr-compare`` of the two (paired scene bootstrap). ``OUT`` gets the files
``docs/model/`` holds: ``val_fp32``, ``val_auto``, ``seed777_fp32``, ``seed777_auto``,
``compare_val``, ``compare_seed777`` (JSON) and ``model_pr.png``. With ``--expected``, each
JSON is checked against the file of the same name there and the largest difference printed.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

from maptr_ros.evaluation import cli as eval_cli
from maptr_ros.evaluation import compare as compare_cli

FIGURES = (
    "val_fp32", "val_auto", "seed777_fp32", "seed777_auto", "compare_val", "compare_seed777",
)  # fmt: skip


def _run(name: str, entry, argv: list[str]) -> None:
    """Run one command's ``main``; stop the script with its exit status if it fails."""
    print(f"== {name}", flush=True)
    rc = entry(argv)
    if rc:
        raise SystemExit(rc)


def measure(
    name: str, model: Path, previous: Path, dataroot: Path, out: Path, version: str, split: str
) -> None:
    """Tables, results and the paired comparison of ``model`` and ``previous`` on one set."""
    common = ["--dataroot", str(dataroot), "--version", version, "--split", split]
    pr_plot = ["--pr-plot", str(out / "model_pr.png")] if name == "val" else []
    _run(f"{name}: the model, fp32 (reference path)", eval_cli.main, [
        "--checkpoint", str(model), *common, "--save-results", str(out / f"{name}_model.json"),
        "--save-gt", str(out / f"{name}_gt.json"), "--json", str(out / f"{name}_fp32.json"),
        *pr_plot,
    ])  # fmt: skip
    _run(f"{name}: the model, --precision auto --backend auto", eval_cli.main, [
        "--checkpoint", str(model), *common, "--precision", "auto", "--backend", "auto",
        "--json", str(out / f"{name}_auto.json"),
    ])  # fmt: skip
    _run(f"{name}: the previous model, fp32", eval_cli.main, [
        "--checkpoint", str(previous), *common,
        "--save-results", str(out / f"{name}_previous.json"),
        "--json", str(out / f"{name}_previous_fp32.json"),
    ])  # fmt: skip
    _run(f"{name}: paired scene bootstrap, previous against the model", compare_cli.main, [
        "--gt", str(out / f"{name}_gt.json"), "--dataroot", str(dataroot), "--version", version,
        f"previous={out / f'{name}_previous.json'}", f"new={out / f'{name}_model.json'}",
        "--json", str(out / f"compare_{name}.json"),
    ])  # fmt: skip


def _numbers(node) -> Iterator[float]:
    """Every number of a JSON tree, in document order."""
    if isinstance(node, dict):
        for value in node.values():
            yield from _numbers(value)
    elif isinstance(node, list):
        for value in node:
            yield from _numbers(value)
    elif isinstance(node, (int, float)) and not isinstance(node, bool):
        yield float(node)


def largest_differences(out: Path, expected: Path) -> dict[str, float | str]:
    """Per figure file: the largest absolute difference from ``expected``'s, or why none.

    The numbers are compared in document order: a comparison's run names differ from one
    release to the next, its structure does not.
    """
    found: dict[str, float | str] = {}
    for name in FIGURES:
        ref_path = expected / f"{name}.json"
        if not ref_path.exists():
            found[name] = f"no {ref_path}"
            continue
        got = list(_numbers(json.loads((out / f"{name}.json").read_text())))
        ref = list(_numbers(json.loads(ref_path.read_text())))
        if len(got) != len(ref):
            found[name] = f"{len(got)} numbers, {ref_path} has {len(ref)}"
            continue
        found[name] = max(abs(a - b) for a, b in zip(got, ref, strict=True))
    return found


def main(argv: Sequence[str] | None = None) -> int:
    """Measure both sets, print the mAPs, and the check against ``--expected``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, required=True, help="the new released model")
    parser.add_argument("--previous", type=Path, required=True, help="the model it replaces")
    parser.add_argument("--data", type=Path, required=True, help="the validation dataset")
    parser.add_argument("--data777", type=Path, required=True, help="the seed-777 dataset")
    parser.add_argument("--out", type=Path, required=True, help="folder for the figures")
    parser.add_argument("--expected", type=Path, help="folder of figures to check against")
    parser.add_argument("--version", default="v1.0-synth", help="table folder of both sets")
    parser.add_argument("--split", default="val", help="split evaluated in both sets")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name, root in (("val", args.data), ("seed777", args.data777)):
        measure(name, args.model, args.previous, root, args.out, args.version, args.split)
    for name in FIGURES[:4]:
        result = json.loads((args.out / f"{name}.json").read_text())
        print(f"{name}: mAP {result['mAP']:.2f}")
    if args.expected is not None:
        for name, diff in largest_differences(args.out, args.expected).items():
            shown = f"{diff:.2g}" if isinstance(diff, float) else diff
            print(f"{name}: largest difference from {args.expected / name}.json: {shown}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
