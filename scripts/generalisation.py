#!/usr/bin/env python3
"""The model card's generalisation table: a checkpoint on fresh synthetic seeds (never used
for training or for choosing a model), at 1600 x 900 and at 320 x 180.

Each seed's scenes are evaluated twice: rendered at 1600 x 900 (``--roots``) and the same
scenes rendered at 320 x 180 (``--low-roots``, or made under ``--make-low`` with
``maptr-synth --image-scale 0.2``, the size the shipped model was trained on). Per set and
image size: mAP with a 90 % scene-bootstrap interval, the mAP of every scene alone and of the
worst ``--subset-size`` scenes together; the 1600 x 900 minus 320 x 180 difference with its
paired interval; the same pooled over all seeds; the worst scenes named, with BEV pictures of
their worst sample at both sizes (``--pictures``). A seed that ``docs/model/stages.yaml``'s
data commands use (training or the ship rule's selection set) is refused.

    python scripts/generalisation.py --checkpoint models/maptr_default.pt \\
        --roots /root/data/fresh_9101 /root/data/fresh_9102 /root/data/fresh_9103 \\
        --seeds 9101 9102 9103 --make-low /root/data/low --device cuda \\
        --json docs/model/generalisation.json --pictures docs/images/generalisation
    python scripts/model_card.py    # the card's generalisation table from that file
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import yaml

from maptr_ros.data.synth.config import SynthConfig
from maptr_ros.data.synth.writer import generate_dataset
from maptr_ros.errors import MaptrError, report_error
from maptr_ros.evaluation import generalisation as gen
from maptr_ros.evaluation import plots
from maptr_ros.evaluation.evaluator import EvalError, match_detections
from maptr_ros.evaluation.split_inference import InferenceSettings, SplitPredictions, predict_split

ROOT = Path(__file__).resolve().parents[1]
STAGES = ROOT / "docs" / "model" / "stages.yaml"
VERSION = "v1.0-synth"


@dataclass
class Run:
    """One set at one image size: the predictions and their decided detections."""

    split: SplitPredictions
    detections: list
    sample_scene: list[str]

    @property
    def size(self) -> str:
        w, h = self.split.records[0].image_sizes[0]
        return f"{w}x{h}"


def used_seeds(stages: Path) -> set[int]:
    """The seeds of every data command in the stage list (training and selection sets)."""
    data = yaml.safe_load(stages.read_text())["data"]
    return {int(m) for cmd in data.values() for m in re.findall(r"--seed\s+(\d+)", cmd)}


def scene_count(root: Path, version: str) -> int:
    path = root / version / "scene.json"
    if not path.is_file():
        msg = f"{root} is not a dataset of version {version} (no {path.name})"
        raise EvalError(msg)
    return len(json.loads(path.read_text()))


def low_root(args: argparse.Namespace, i: int, seed: int, root: Path) -> Path:
    """The same scenes at ``--low-scale``: given, found under ``--make-low``, or made there."""
    if args.low_roots:
        return args.low_roots[i]
    if args.make_low is None:
        msg = "give --low-roots (the same seeds at --image-scale 0.2) or --make-low DIR"
        raise EvalError(msg)
    scenes = args.scenes or scene_count(root, args.version)
    out = args.make_low / f"{root.name}_scale{args.low_scale:g}_{scenes}scenes"
    if not (out / args.version / "scene.json").is_file():
        print(
            f"rendering {out} (maptr-synth --seed {seed} --scenes {scenes} "
            f"--image-scale {args.low_scale:g})"
        )
        config = SynthConfig(
            scenes=scenes, seed=seed, image_scale=args.low_scale, version=args.version
        )
        generate_dataset(out, config, workers=args.synth_workers)
    return out


def run_set(args: argparse.Namespace, root: Path, settings: InferenceSettings) -> Run:
    split = predict_split(args.checkpoint, root, args.version, "all", settings)
    detections = match_detections(split.preds, split.gts)
    return Run(split, detections, [r.scene_name for r in split.records])


def pooled(runs: list[Run], names: list[str]) -> Run:
    """The sets' runs as one (scene names prefixed by their set)."""
    preds, gts, records, scenes = {}, {}, [], []
    for run, name in zip(runs, names, strict=True):
        preds.update(run.split.preds)
        gts.update(run.split.gts)
        records += run.split.records
        scenes += [f"{name}/{s}" for s in run.sample_scene]
    if len(gts) != len(scenes):
        msg = "the sets share sample tokens: give each seed once"
        raise EvalError(msg)
    split = SplitPredictions(preds, gts, records)
    return Run(split, match_detections(preds, gts), scenes)


def compare_sizes(args, full: Run, low: Run) -> dict | None:
    """1600 x 900 minus 320 x 180 on the same samples, or None when they are not the same."""
    if list(full.split.gts) != list(low.split.gts):
        return None
    diff, interval = gen.paired_difference(
        low.detections, full.detections, full.sample_scene, args.replicates
    )
    return {"mAP": round(diff, 2), "interval_90": [round(v, 2) for v in interval]}


def worst_scenes(args, sets: list[dict], runs: dict) -> list[dict]:
    """The ``--worst`` lowest scenes at the larger size, with pictures of their worst sample."""
    rows = []
    for s in sets:
        for scene, value in s["sizes"][s["full_size"]]["scene_mAP"].items():
            rows.append((value, s["name"], scene))
    out = []
    for value, name, scene in sorted(rows)[: args.worst]:
        full, low = runs[name]
        tokens = list(full.split.gts)
        idx = [i for i, sc in enumerate(full.sample_scene) if sc == scene]
        maps = [gen.sample_map(full.detections, i, len(tokens)) for i in idx]
        worst_i = idx[min(range(len(idx)), key=lambda k: (maps[k] != maps[k], maps[k]))]
        token = tokens[worst_i]
        entry = {
            "set": name,
            "scene": scene,
            "mAP": {full.size: value},
            "sample": token,
            "sample_mAP": round(maps[idx.index(worst_i)], 2),
            "pictures": {},
        }
        if scene in set(low.sample_scene):
            low_maps = next(x for x in sets if x["name"] == name)["sizes"][low.size]["scene_mAP"]
            entry["mAP"][low.size] = low_maps[scene]
        if args.pictures is not None:
            for run in (full, low):
                if token not in run.split.gts:
                    continue
                record = next(r for r in run.split.records if r.sample_token == token)
                out_dir = args.pictures / f"{name.replace(' ', '')}_{scene}_{run.size}"
                written = plots.save_sample_pictures(
                    out_dir,
                    token,
                    run.split.preds[token],
                    run.split.gts[token],
                    record=record if run is full else None,
                )
                entry["pictures"][run.size] = [_shown(p) for p in written]
        out.append(entry)
    return out


def _shown(path: Path) -> str:
    path = path.resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--checkpoint", type=Path, default=ROOT / "models" / "maptr_default.pt")
    parser.add_argument(
        "--roots",
        type=Path,
        nargs="+",
        required=True,
        help="fresh datasets at 1600 x 900, one per seed",
    )
    parser.add_argument("--seeds", type=int, nargs="+", required=True, help="their seeds")
    parser.add_argument(
        "--low-roots",
        type=Path,
        nargs="+",
        help="the same seeds rendered at --low-scale, in the same order",
    )
    parser.add_argument(
        "--make-low",
        type=Path,
        metavar="DIR",
        help="render the --low-scale datasets here where missing",
    )
    parser.add_argument("--low-scale", type=float, default=0.2)
    parser.add_argument("--synth-workers", type=int, default=1)
    parser.add_argument("--version", default=VERSION)
    parser.add_argument("--scenes", type=int, help="only the first N scenes of each root")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--precision", default="fp32")
    parser.add_argument("--batch-size", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2, help="data-loader workers")
    parser.add_argument("--subset-size", type=int, default=6, help="scenes of the worst set")
    parser.add_argument("--replicates", type=int, default=1000, help="bootstrap draws")
    parser.add_argument("--worst", type=int, default=3, help="worst scenes to name and draw")
    parser.add_argument("--stages", type=Path, default=STAGES, help="refuse seeds used here")
    parser.add_argument("--json", type=Path, help="write the figures here (docs/model/...)")
    parser.add_argument("--pictures", type=Path, help="BEV pictures of the worst scenes here")
    return parser


def evaluate_seeds(args: argparse.Namespace) -> dict:
    counts = {len(args.roots), len(args.seeds), len(args.low_roots or args.roots)}
    if len(counts) != 1:
        msg = "--roots, --seeds and --low-roots need one entry per seed"
        raise EvalError(msg)
    used = used_seeds(args.stages) & set(args.seeds)
    if used:
        msg = f"seeds {sorted(used)} are training or selection data ({args.stages.name})"
        raise EvalError(msg)
    settings = InferenceSettings(
        device=args.device,
        precision=args.precision,
        batch_size=args.batch_size,
        workers=args.workers,
        scenes=args.scenes,
    )
    sets, runs = [], {}
    for i, (seed, root) in enumerate(zip(args.seeds, args.roots, strict=True)):
        name = f"seed {seed}"
        full = run_set(args, root, settings)
        small = low_root(args, i, seed, root)
        low = run_set(args, small, settings)
        runs[name] = (full, low)
        entry = {
            "name": name,
            "seed": seed,
            "roots": [str(root), str(small)],
            "scenes": len(set(full.sample_scene)),
            "full_size": full.size,
            "low_size": low.size,
            "sizes": {},
        }
        for run in (full, low):
            figures = gen.set_figures(
                run.detections, run.sample_scene, args.subset_size, args.replicates
            )
            entry["sizes"][run.size] = figures.to_dict()
        entry["difference"] = compare_sizes(args, full, low)
        sets.append(entry)
        print(f"{name}: " + ", ".join(f"{k} {v['mAP']:.1f}" for k, v in entry["sizes"].items()))
    names = [s["name"] for s in sets]
    all_full = pooled([runs[n][0] for n in names], names)
    all_low = pooled([runs[n][1] for n in names], names)
    pool = {"sizes": {}, "difference": compare_sizes(args, all_full, all_low)}
    for run in (all_full, all_low):
        figures = gen.set_figures(
            run.detections, run.sample_scene, args.subset_size, args.replicates
        )
        d = figures.to_dict()
        d["mean_over_sets"] = round(sum(s["sizes"][run.size]["mAP"] for s in sets) / len(sets), 2)
        d.pop("scene_mAP")  # the sets' own lists have them
        pool["sizes"][run.size] = d
    return {
        "checkpoint": _shown(args.checkpoint),
        "checkpoint_sha256": _sha256(args.checkpoint),
        "protocol": f"maptr-eval --split all, {args.precision}; scene bootstrap "
        f"{args.replicates} draws, 90 % intervals; worst set: {args.subset_size} scenes",
        "sets": sets,
        "pooled": pool,
        "worst_scenes": worst_scenes(args, sets, runs),
    }


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        result = evaluate_seeds(args)
    except MaptrError as err:
        return report_error("generalisation", err)
    text = json.dumps(result, indent=2) + "\n"
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text)
        print(f"wrote {args.json}")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
