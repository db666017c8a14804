"""``maptr-bag``: convert nuScenes to rosbag2, replay through the node, run offline, regress,
make a training dataset from recordings and a Lanelet2 map."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from maptr_ros.bag.convert import convert
from maptr_ros.bag.dataset import SYNC_TOLERANCE_S, DatasetOptions, write_dataset
from maptr_ros.bag.errors import BagError
from maptr_ros.bag.output_video import render_outputs
from maptr_ros.bag.recorded_rig import rig_from_bag
from maptr_ros.bag.regress import regress
from maptr_ros.bag.replay import replay
from maptr_ros.camera.rig_calibration import save_calibration
from maptr_ros.data.lanelet2_map import parse_origin
from maptr_ros.elements import SCORE_THRESHOLD
from maptr_ros.errors import MaptrError, report_error
from maptr_ros.tracking import rules_from_text


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="maptr-bag",
        description="Bag tools of maptr_ros: nuScenes to rosbag2, replay through the mapper "
        "node, offline runs through the predictor, regression checks, pictures.",
    )
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="VERB")

    convert = verbs.add_parser("convert", help="a nuScenes-format dataset to a rosbag2 bag")
    convert.add_argument("--dataroot", required=True, help="dataset folder")
    convert.add_argument("--version", required=True, help="table folder, e.g. v1.0-mini")
    convert.add_argument("--scene", action="append", default=[], help="scene name (repeat)")
    convert.add_argument("--split", default="all", help="split to take scenes from")
    convert.add_argument("--out", required=True, help="bag folder to create")
    convert.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    convert.add_argument("--raw", action="store_true", help="raw rgb8 Image instead of JPEG")

    replay = verbs.add_parser("replay", help="publish a bag with its timing, record outputs")
    replay.add_argument("bag", help="input bag")
    replay.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    replay.add_argument("--record", help="bag folder to record the node's outputs into")
    replay.add_argument("--start-node", action="store_true", help="launch the mapper node")
    replay.add_argument("--checkpoint", help="checkpoint for --start-node (default: shipped)")
    replay.add_argument(
        "--param", action="append", default=[], metavar="NAME:=VALUE",
        help="extra mapper parameter for --start-node (repeat)",
    )  # fmt: skip
    replay.add_argument(
        "--lockstep", action="store_true",
        help="publish each camera set only once the node answered the one before (no drops)",
    )  # fmt: skip
    replay.add_argument("--linger", type=float, default=3.0, help="seconds to wait at the end")
    replay.add_argument("--node-log", help="file for the launched node's output")

    offline = verbs.add_parser("offline", help="the node's outputs without DDS, deterministic")
    offline.add_argument("bag", help="input bag")
    offline.add_argument("--checkpoint", help="model checkpoint (default: the shipped model)")
    offline.add_argument("--out", required=True, help="bag folder to create")
    offline.add_argument("--score-threshold", type=float, default=SCORE_THRESHOLD, help=SCORE_HELP)
    offline.add_argument("--device", default="cpu")
    offline.add_argument("--precision", default="fp32")
    offline.add_argument("--debug-offset", type=float, default=0.0, help=argparse.SUPPRESS)
    offline.add_argument(
        "--tracking-frame", default="odom", help="fixed frame of the element tracks (odom)"
    )
    offline.add_argument(
        "--tracking", action="append", default=[], metavar="RULE=VALUE",
        help="a tracker rule as the node's tracking_RULE parameter (repeatable), "
        "e.g. birth_hits=2",
    )  # fmt: skip

    regress = verbs.add_parser("regress", help="mAP against ground truth, diff against golden")
    regress.add_argument("outputs", help="bag of recorded node outputs (/hd_map/elements)")
    regress.add_argument("--gt", required=True, help="bag with /hd_map/gt (from convert)")
    regress.add_argument("--golden", help="golden output bag to compare frame by frame")
    regress.add_argument("--min-map", type=float, help="fail below this mAP (percent)")
    regress.add_argument("--tolerance", type=float, default=0.1, help="metres an element may move")
    regress.add_argument(
        "--min-consistency",
        type=float,
        help="fail below this frame-to-frame consistency of the outputs (percent)",
    )
    regress.add_argument("--json", help="write the report here")

    render = verbs.add_parser("render", help="MP4 and PNGs of recorded outputs over the input")
    render.add_argument("outputs", help="bag of recorded node outputs (/hd_map/elements)")
    render.add_argument("--bag", required=True, help="the input bag (cameras, /hd_map/gt)")
    render.add_argument("--out", required=True, help="folder for the video and pictures")
    render.add_argument("--pictures", type=int, default=3, help="PNG frames to write (3)")
    render.add_argument("--score-threshold", type=float, default=SCORE_THRESHOLD, help=SCORE_HELP)

    _add_dataset_parser(verbs)

    calib = verbs.add_parser("calibration", help="write a bag's rig calibration as YAML")
    calib.add_argument("bag", help="input bag")
    calib.add_argument("--out", required=True, help="calibration YAML to write")
    return parser


def _add_dataset_parser(verbs: argparse._SubParsersAction) -> None:
    data = verbs.add_parser(
        "dataset", help="a nuScenes-format training dataset from recorded bags and a Lanelet2 map"
    )
    data.add_argument("--bag", action="append", required=True, help="input bag (repeat)")
    data.add_argument("--map", required=True, help="Lanelet2 map (.osm)")
    data.add_argument(
        "--origin", help="LAT,LON of the map frame's origin (UTM); default: local_x/local_y tags"
    )
    data.add_argument("--out", required=True, help="dataset root to create")
    data.add_argument("--version", default="v1.0-recorded", help="table folder (%(default)s)")
    data.add_argument("--rate", type=float, default=2.0, help="samples per second (2, nuScenes')")
    data.add_argument("--map-frame", default="map", help="localisation's parent frame (map)")
    data.add_argument("--base-frame", default="base_link", help="the vehicle frame (base_link)")
    data.add_argument(
        "--cameras",
        help="comma-separated cameras to take, in this order, each NAME or NAME=CHANNEL to rename "
        "it in the dataset (e.g. cam_front=CAM_FRONT; default: every camera, names kept)",
    )
    data.add_argument("--val-fraction", type=float, default=0.0, help="share of scenes in val")
    data.add_argument("--classes", help="YAML class table overriding the default (docs/data.md)")
    data.add_argument(
        "--sync-tolerance", type=float, default=SYNC_TOLERANCE_S,
        help=f"largest image stamp distance from the sample's, s ({SYNC_TOLERANCE_S})",
    )  # fmt: skip
    data.add_argument("--quiet", action="store_true", help="no progress bar")


SCORE_HELP = f"leave out elements scoring below this (default {SCORE_THRESHOLD})"


def _params(pairs: Sequence[str]) -> dict[str, str]:
    out = {}
    for pair in pairs:
        name, sep, value = pair.partition(":=")
        if not sep or not name:
            msg = f"--param expects NAME:=VALUE, got {pair!r}"
            raise BagError(msg)
        out[name] = value
    return out


def _run(args: argparse.Namespace) -> int:
    if args.verb == "convert":
        n = convert(
            args.dataroot, args.version, args.out, args.scene, args.split, args.storage, args.raw
        )
        print(f"wrote {n} samples to {args.out}")
        return 0
    if args.verb == "replay":
        summary = replay(
            args.bag, args.rate, args.record, args.start_node, args.checkpoint,
            _params(args.param), args.linger, node_log=args.node_log, lockstep=args.lockstep,
        )  # fmt: skip
        print(f"published {sum(summary.published.values())} messages; recorded "
              f"{dict(summary.recorded)}")  # fmt: skip
        if summary.diagnostics:
            keys = ("sets_formed", "sets_processed", "sets_dropped", "sets_in_flight")
            print("node: " + ", ".join(f"{k} {summary.diagnostics.get(k, 0)}" for k in keys))
        for problem in summary.problems:
            print(f"problem: {problem}", file=sys.stderr)
        return 1 if summary.problems else 0
    if args.verb == "offline":
        return _offline(args)
    if args.verb == "regress":
        report = regress(
            args.outputs, args.gt, args.golden, args.min_map, args.tolerance,
            min_consistency=args.min_consistency,
        )  # fmt: skip
        print(report.format())
        if args.json:
            Path(args.json).write_text(json.dumps(report.to_dict(), indent=2))
        return 0 if report.passed else 1
    if args.verb == "render":
        summary = render_outputs(
            args.outputs, args.bag, args.out, pictures=args.pictures,
            score_threshold=args.score_threshold,
        )  # fmt: skip
        print(f"wrote {summary.video} ({summary.frames} frames) and {len(summary.pictures)} PNGs")
        for problem in summary.problems:
            print(f"problem: {problem}", file=sys.stderr)
        return 0
    if args.verb == "dataset":
        cameras = [c.strip() for c in (args.cameras or "").split(",") if c.strip()]
        options = DatasetOptions(
            version=args.version, rate_hz=args.rate, map_frame=args.map_frame,
            base_frame=args.base_frame,
            cameras=tuple(c.partition("=")[0] for c in cameras),
            channels={c.partition("=")[0]: c.partition("=")[2] for c in cameras if "=" in c},
            val_fraction=args.val_fraction,
            origin=parse_origin(args.origin) if args.origin else None,
            classes=args.classes, sync_tolerance_s=args.sync_tolerance,
        )  # fmt: skip
        summary = write_dataset(args.bag, args.map, args.out, options, progress=not args.quiet)
        print(summary.format())
        return 0
    save_calibration(args.out, rig_from_bag(args.bag))
    print(f"wrote {args.out}")
    return 0


def _offline(args: argparse.Namespace) -> int:
    """``maptr-bag offline``: the node's outputs for a bag, without DDS."""
    # Imported here: only this verb runs the network (torch takes seconds to import).
    from maptr_ros.bag.offline import load_predictor, run_offline

    try:
        tracking = rules_from_text(args.tracking)
    except ValueError as exc:
        raise BagError(str(exc)) from None
    predictor = load_predictor(args.checkpoint, args.device, args.precision)
    result = run_offline(
        args.bag, predictor, args.out, args.score_threshold,
        debug_offset_m=args.debug_offset, tracking=tracking,
        tracking_frame=args.tracking_frame,
    )  # fmt: skip
    print(f"wrote {result['sets_processed']} results to {args.out}")
    if result["tracking_no_tf"]:
        print(
            f"{result['tracking_no_tf']} sets tracked without ego-motion compensation "
            f"(no {args.tracking_frame} in the bag's /tf: --tracking-frame)",
            file=sys.stderr,
        )
    if result["bad_messages"]:
        print(f"bad messages skipped: {result['bad_messages']}", file=sys.stderr)
    for problem in result["problems"]:
        print(f"problem: {problem}", file=sys.stderr)
    return 1 if result["problems"] else 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``maptr-bag``."""
    args = _parser().parse_args(argv)
    try:
        return _run(args)
    except MaptrError as exc:
        return report_error(f"maptr-bag {args.verb}", exc)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
