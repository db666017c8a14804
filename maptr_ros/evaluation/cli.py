"""``maptr-eval``: Chamfer AP of a checkpoint on a dataset, or of a results file.

Two routes:

- ``maptr-eval --pred results.json --gt gt.json``: both files in the reference layouts
  (``maptr_ros.formats.reference_json``), paired by ``sample_token``.
- ``maptr-eval --checkpoint C --dataroot D --version V --split val``: runs the network
  (``maptr_ros.runtime.predictor.Predictor``) over the split's key frames, with a progress bar, and
  evaluates against the split's ground truth; ``--save-results`` / ``--save-gt`` keep the
  JSON files for the reference's tools.

Either prints the table (AP per class at each threshold, AP per class, mAP, in percent) and,
with ``--json OUT``, writes it. Where the samples' scenes and ego poses are known (the
checkpoint route, or the file route with ``--dataroot`` and ``--version``), it also gives the
temporal figures (``maptr_ros.evaluation.temporal``: frame-to-frame consistency, id switches
per 100 frames, C-mAP), printed and under ``"temporal"`` in the JSON; ``--no-temporal``
leaves them out. ``--pr-plot``, ``--vis-dir`` and ``--video`` draw pictures
(``maptr_ros.evaluation.plots``).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from maptr_ros.data.sample_record import SampleRecord
from maptr_ros.elements import SCORE_THRESHOLD, MapElement
from maptr_ros.errors import MaptrError, report_error
from maptr_ros.evaluation import plots
from maptr_ros.evaluation.compare import sample_records
from maptr_ros.evaluation.evaluator import THRESHOLDS, EvalError, EvalResult, evaluate
from maptr_ros.evaluation.temporal import (
    TemporalParams,
    TemporalResult,
    frames_from_records,
    temporal_figures,
)
from maptr_ros.formats.reference_json import (
    load_gt_json,
    load_results_json,
    save_gt_json,
    save_results_json,
)
from maptr_ros.runtime.device_policy import PRECISION_CHOICES

ElementsByToken = dict[str, list[MapElement]]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="maptr-eval",
        description="Chamfer AP (MapTR reference protocol) of predictions against ground "
        "truth: from two JSON files, or by running a checkpoint over a dataset split.",
    )
    files = parser.add_argument_group("from JSON files (reference layouts)")
    files.add_argument("--pred", type=Path, help="results JSON ({'meta', 'results': [...]})")
    files.add_argument("--gt", type=Path, help="ground-truth JSON ({'GTs': [...]})")

    model = parser.add_argument_group("from a checkpoint and a dataset")
    model.add_argument("--checkpoint", type=Path, help="checkpoint written by maptr-train")
    model.add_argument(
        "--dataroot",
        type=Path,
        help="nuScenes-format dataset folder (with --pred/--gt: for the temporal figures)",
    )
    model.add_argument("--version", help="table folder, e.g. v1.0-trainval or v1.0-mini")
    model.add_argument("--split", default="val", help="split name or 'all' (default: val)")
    model.add_argument("--device", default="auto", help="cpu, cuda, cuda:1 or auto")
    model.add_argument(
        "--precision",
        default="fp32",
        choices=PRECISION_CHOICES,
        help="inference dtype (default fp32; auto: the node's default, bf16 where native)",
    )
    model.add_argument(
        "--backend",
        default="reference",
        choices=("reference", "eager", "int8", "compile", "onnxruntime", "auto"),
        help="execution path (default: the unmodified eager network; auto: the node's)",
    )
    model.add_argument("--batch-size", type=int, default=1, help="samples per forward pass")
    model.add_argument("--workers", type=int, default=2, help="data-loader worker processes")
    model.add_argument("--limit", type=int, help="evaluate only the first N samples")
    model.add_argument("--save-results", type=Path, help="write the predictions as results JSON")
    model.add_argument("--save-gt", type=Path, help="write the split's ground truth as GT JSON")

    ev = parser.add_argument_group("evaluation")
    ev.add_argument(
        "--thresholds",
        type=float,
        nargs="+",
        default=list(THRESHOLDS),
        help="Chamfer thresholds in metres (default: 0.5 1.0 1.5)",
    )
    ev.add_argument("--json", type=Path, help="write the table as JSON here")
    ev.add_argument(
        "--no-temporal",
        action="store_true",
        help="leave out the temporal figures (consistency, id switches, C-mAP)",
    )
    ev.add_argument(
        "--score-threshold",
        type=float,
        help="leave out predictions scoring below this: from the pictures (default "
        f"{SCORE_THRESHOLD}) and, when given, from the evaluation (default: none left out)",
    )

    pics = parser.add_argument_group("pictures")
    pics.add_argument("--pr-plot", type=Path, help="precision-recall plot per class (PNG)")
    pics.add_argument(
        "--vis-dir", type=Path, help="BEV (and, from a checkpoint, camera) pictures here"
    )
    pics.add_argument(
        "--vis-samples",
        nargs="+",
        default=["4"],
        help="which samples to draw: tokens, or one number N for the first N (default: 4)",
    )
    pics.add_argument(
        "--video", type=Path, help="MP4 of BEV predictions over GT for --video-scene"
    )
    pics.add_argument(
        "--video-scene", help="scene name for --video (default: the first scene evaluated)"
    )
    pics.add_argument("--fps", type=float, default=2.0, help="video frame rate (key frames: 2)")
    return parser


def _check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> str:
    from_files = args.pred is not None or args.gt is not None
    from_model = args.checkpoint is not None
    if from_files == from_model:
        parser.error("give either --pred and --gt, or --checkpoint with --dataroot and --version")
    if from_files:
        if args.pred is None or args.gt is None:
            parser.error("--pred and --gt go together")
        if (args.dataroot is None) != (args.version is None):
            parser.error("--dataroot and --version go together")
        return "files"
    if args.dataroot is None or args.version is None:
        parser.error("--checkpoint needs --dataroot and --version")
    return "model"


def _predict_with_checkpoint(
    args: argparse.Namespace,
) -> tuple[ElementsByToken, ElementsByToken, list[SampleRecord]]:
    # Imported here: the checkpoint route needs torch (seconds to import), the file route not.
    from maptr_ros.evaluation.split_inference import InferenceSettings, predict_split

    settings = InferenceSettings(
        device=args.device,
        precision=args.precision,
        backend=args.backend,
        batch_size=args.batch_size,
        workers=args.workers,
        limit=args.limit,
        score_threshold=args.score_threshold or 0.0,
    )
    run = predict_split(args.checkpoint, args.dataroot, args.version, args.split, settings)
    return run.preds, run.gts, run.records


def _temporal(
    args: argparse.Namespace,
    preds: ElementsByToken,
    gts: ElementsByToken,
    records: list[SampleRecord] | None,
) -> TemporalResult | None:
    """The temporal figures, where the samples' scenes and poses are known."""
    if args.no_temporal:
        return None
    if records is None:
        print("temporal figures: need the samples' scenes and ego poses (--dataroot, --version)")
        return None
    params = TemporalParams(
        thresholds=tuple(args.thresholds), score_threshold=_picture_threshold(args)
    )
    return temporal_figures(frames_from_records(records), preds, gts, params)


def _vis_tokens(spec: Sequence[str], tokens: Sequence[str]) -> list[str]:
    if len(spec) == 1 and spec[0].isdigit():
        return list(tokens[: int(spec[0])])
    unknown = [t for t in spec if t not in set(tokens)]
    if unknown:
        msg = f"--vis-samples: no sample {unknown[0]!r} in the evaluated set"
        raise EvalError(msg)
    return list(spec)


def _picture_threshold(args: argparse.Namespace) -> float:
    """The pictures' score threshold: ``--score-threshold``, else ``SCORE_THRESHOLD``."""
    return SCORE_THRESHOLD if args.score_threshold is None else args.score_threshold


def _pictures(
    args: argparse.Namespace,
    result: EvalResult,
    preds: ElementsByToken,
    gts: ElementsByToken,
    records: list[SampleRecord] | None,
) -> None:
    if args.pr_plot is not None:
        plots.save_pr_curves(args.pr_plot, result)
        print(f"wrote {args.pr_plot}")
    if args.vis_dir is not None:
        tokens = _vis_tokens(args.vis_samples, list(gts))
        by_token = {r.sample_token: r for r in records or []}
        for token in tokens:
            written = plots.save_sample_pictures(
                args.vis_dir,
                token,
                preds.get(token, []),
                gts[token],
                record=by_token.get(token),
                score_threshold=_picture_threshold(args),
            )
            for path in written:
                print(f"wrote {path}")
    if args.video is not None:
        if not records:
            msg = "--video needs the dataset's scene order: use it with --checkpoint"
            raise EvalError(msg)
        scene = args.video_scene or records[0].scene_name
        frames = [r for r in records if r.scene_name == scene]
        if not frames:
            msg = f"--video-scene: no evaluated sample of scene {scene!r}"
            raise EvalError(msg)
        plots.save_scene_video(
            args.video, frames, preds, gts, fps=args.fps, score_threshold=_picture_threshold(args)
        )
        print(f"wrote {args.video} ({len(frames)} frames of {scene})")


def main(argv: Sequence[str] | None = None) -> int:
    """``maptr-eval``: print (and save) the Chamfer-AP table."""
    parser = _parser()
    args = parser.parse_args(argv)
    route = _check_args(parser, args)
    records = None
    try:
        if route == "files":
            preds, gts = load_results_json(args.pred), load_gt_json(args.gt)
        else:
            preds, gts, records = _predict_with_checkpoint(args)
            if args.save_results is not None:
                save_results_json(args.save_results, preds, {"checkpoint": str(args.checkpoint)})
            if args.save_gt is not None:
                save_gt_json(args.save_gt, gts)
        if records is None and args.dataroot is not None and not args.no_temporal:
            records = sample_records(args.dataroot, args.version, list(gts))
        result = evaluate(preds, gts, thresholds=args.thresholds)
        print(result.format_table())
        temporal = _temporal(args, preds, gts, records)
        if temporal is not None:
            print(temporal.format())
        if args.json is not None:
            table = result.to_dict()
            if temporal is not None:
                table["temporal"] = temporal.to_dict()
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(table, indent=2) + "\n")
        _pictures(args, result, preds, gts, records)
    except MaptrError as err:
        return report_error("maptr-eval", err)
    return 0


if __name__ == "__main__":
    sys.exit(main())
