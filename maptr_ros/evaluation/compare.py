"""``maptr-compare``: are two or more runs really different? Chamfer AP of each results file
against the same ground truth, and each run's difference from the first with a paired scene
bootstrap interval (``maptr_ros.evaluation.bootstrap``).

    maptr-compare --gt gt.json --dataroot D --version V base=a.json other=b.json [...]

``--dataroot``/``--version`` give each sample's scene (the unit of resampling); without them
every sample is its own unit, which understates the spread (samples of a scene are alike).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from maptr_ros.classes import CLASS_NAMES
from maptr_ros.data.image_cache import default_cache_root
from maptr_ros.data.nuscenes import DatasetError, NuScenesReader
from maptr_ros.data.sample_record import SampleRecord
from maptr_ros.elements import SCORE_THRESHOLD
from maptr_ros.errors import MaptrError, report_error
from maptr_ros.evaluation.bootstrap import BootstrapResult, format_comparison, scene_bootstrap
from maptr_ros.evaluation.evaluator import (
    THRESHOLDS,
    EvalError,
    match_detections,
    score_detections,
)
from maptr_ros.evaluation.plots import save_comparison_bars, save_comparison_pictures
from maptr_ros.formats.reference_json import load_gt_json, load_results_json


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="maptr-compare",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("runs", nargs="+", metavar="NAME=RESULTS", help="results JSON per run")
    parser.add_argument("--gt", type=Path, required=True, help="ground-truth JSON")
    parser.add_argument("--dataroot", type=Path, help="dataset folder (scenes of the samples)")
    parser.add_argument("--version", help="table folder, e.g. v1.0-trainval")
    parser.add_argument("--replicates", type=int, default=1000, help="bootstrap draws")
    parser.add_argument("--seed", type=int, default=0, help="seed of the draws")
    parser.add_argument("--json", type=Path, help="write the figures as JSON here")
    parser.add_argument("--plot", type=Path, help="bar chart with the intervals (PNG)")
    parser.add_argument("--pictures", type=Path, help="BEV panels of every run per sample here")
    parser.add_argument(
        "--picture-samples",
        nargs="+",
        default=["4"],
        metavar="TOKEN",
        help="which samples to draw: tokens, or one number N for N spread over the set",
    )
    parser.add_argument(
        "--score-threshold",
        type=float,
        default=SCORE_THRESHOLD,
        help="leave predictions scoring below this out of the pictures (default %(default)s)",
    )
    return parser


def _runs(parser: argparse.ArgumentParser, specs: Sequence[str]) -> dict[str, Path]:
    runs: dict[str, Path] = {}
    for spec in specs:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            parser.error(f"runs are NAME=RESULTS.json, got {spec!r}")
        if name in runs:
            parser.error(f"run name {name!r} given twice")
        runs[name] = Path(path)
    return runs


def sample_records(dataroot: Path, version: str, tokens: Sequence[str]) -> list[SampleRecord]:
    """The dataset's record of each sample token (its scene, time and ego pose).

    Raises:
        EvalError: a token is not a sample of the dataset.
    """
    try:
        reader = NuScenesReader(
            dataroot, version, camera_names=(), cache_dir=default_cache_root() / "records"
        )
    except DatasetError as err:
        raise EvalError(str(err)) from None
    by_token = {r.sample_token: r for r in reader.records}
    missing = [t for t in tokens if t not in by_token]
    if missing:
        msg = f"{len(missing)} ground-truth sample(s) not in {dataroot} (first: {missing[0]!r})"
        raise EvalError(msg)
    return [by_token[t] for t in tokens]


def sample_scenes(dataroot: Path, version: str, tokens: Sequence[str]) -> list[str]:
    """The scene name of each sample token, from the dataset's tables.

    Raises:
        EvalError: a token is not a sample of the dataset.
    """
    return [r.scene_name for r in sample_records(dataroot, version, tokens)]


def main(argv: Sequence[str] | None = None) -> int:
    """``maptr-compare``: print the comparison table."""
    from tqdm import tqdm

    parser = _parser()
    args = parser.parse_args(argv)
    runs = _runs(parser, args.runs)
    if (args.dataroot is None) != (args.version is None):
        parser.error("--dataroot and --version go together")
    if args.replicates < 1:
        parser.error("--replicates must be at least 1")
    try:
        gts = load_gt_json(args.gt)
        tokens = list(gts)
        if args.dataroot is not None:
            units = sample_scenes(args.dataroot, args.version, tokens)
        else:
            print("maptr-compare: no --dataroot: resampling samples, not scenes", file=sys.stderr)
            units = tokens
        detections, point, results = {}, {}, {}
        for name, path in tqdm(runs.items(), desc="matching", unit="run"):
            results[name] = load_results_json(path)
            detections[name] = match_detections(results[name], gts)
            result = score_detections(detections[name], THRESHOLDS, len(gts))
            point[name] = np.append(result.class_ap_pct, result.map_pct)
        boot = scene_bootstrap(detections, units, args.replicates, args.seed)
        if args.pictures is not None:
            _pictures(args, results, gts)
    except MaptrError as err:
        return report_error("maptr-compare", err)
    print(format_comparison(boot, point))
    print(
        f"\n{len(gts)} samples in {boot.num_scenes} resampling units, "
        f"{args.replicates} paired draws; brackets: difference from {boot.names[0]!r}, "
        "its 90 % interval, and the share of draws with the same sign."
    )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(_summary(boot, point), indent=2) + "\n")
    if args.plot is not None:
        both = np.concatenate([boot.class_ap, boot.map[:, :, None]], axis=2)  # (R, runs, L)
        spans = [np.percentile(both[:, i], [5, 95], axis=0) for i in range(len(boot.names))]
        save_comparison_bars(
            args.plot, boot.names, [point[n] for n in boot.names], spans, [*CLASS_NAMES, "mAP"]
        )
        print(f"wrote {args.plot}")
    return 0


def _picture_tokens(spec: Sequence[str], tokens: Sequence[str]) -> list[str]:
    if len(spec) == 1 and spec[0].isdigit():
        n = min(int(spec[0]), len(tokens))
        return [tokens[i] for i in np.linspace(0, len(tokens) - 1, n).round().astype(int)]
    unknown = [t for t in spec if t not in set(tokens)]
    if unknown:
        msg = f"--picture-samples: no sample {unknown[0]!r} in the ground truth"
        raise EvalError(msg)
    return list(spec)


def _pictures(args: argparse.Namespace, results: dict, gts: dict) -> None:
    for token in _picture_tokens(args.picture_samples, list(gts)):
        runs = [(name, preds.get(token, [])) for name, preds in results.items()]
        path = save_comparison_pictures(
            args.pictures, token, runs, gts[token], args.score_threshold
        )
        print(f"wrote {path}")


def _summary(boot: BootstrapResult, point: dict[str, np.ndarray]) -> dict:
    """JSON-ready figures: AP per run, and each later run's 90 % difference interval."""
    keys = [*CLASS_NAMES, "mAP"]
    diffs = boot.differences()
    runs = {}
    for name in boot.names:
        entry = {"AP": {k: float(v) for k, v in zip(keys, point[name], strict=True)}}
        if name in diffs:
            entry["difference_90"] = {
                k: boot.interval(diffs[name][:, i]) for i, k in enumerate(keys)
            }
        runs[name] = entry
    return {
        "unit": "percent",
        "num_units": boot.num_scenes,
        "replicates": int(boot.map.shape[0]),
        "reference": boot.names[0],
        "runs": runs,
    }


if __name__ == "__main__":
    sys.exit(main())
