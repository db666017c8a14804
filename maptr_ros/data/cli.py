"""Command-line entry points of the data tools.

``maptr-gt``: the ground truth of a nuScenes-format dataset in the reference's JSON layout.
``maptr-synth``: a synthetic dataset in the nuScenes layout, and preview pictures of a dataset;
or (``--recording``) its scenes as a user records them: a Lanelet2 map and rosbag2 bags.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from maptr_ros.bag.synth_recording import IMAGE_HZ, MAP_FILE, TF_HZ, write_recordings
from maptr_ros.camera.rig_calibration import RigCalibration, load_rig
from maptr_ros.data.nuscenes import ALL_SPLIT, NuScenesReader
from maptr_ros.data.synth.config import SynthConfig
from maptr_ros.data.synth.preview import write_previews
from maptr_ros.data.synth.writer import generate_dataset
from maptr_ros.errors import MaptrError, report_error
from maptr_ros.formats.reference_json import save_gt_json


def _gt_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="maptr-gt",
        description="Extract the ground-truth map elements of a nuScenes-format dataset "
        "(reference GT JSON: raw vertices, LiDAR/BEV frame, x right, y forward).",
    )
    data = parser.add_argument_group("dataset")
    data.add_argument("--dataroot", required=True, help="folder holding <version>/ and maps/")
    data.add_argument("--version", required=True, help="table folder, e.g. v1.0-mini")
    data.add_argument(
        "--split",
        default=ALL_SPLIT,
        help="split name (train, val, mini_train, ... or from <version>/splits.json) or 'all'",
    )
    out = parser.add_argument_group("output")
    out.add_argument("--out", required=True, help="GT JSON file to write")
    out.add_argument("--quiet", action="store_true", help="no progress output")
    return parser


def gt_main(argv: Sequence[str] | None = None) -> int:
    """``maptr-gt``: write a dataset split's ground truth as the evaluator's GT JSON."""
    args = _gt_parser().parse_args(argv)
    verbose = not args.quiet
    try:
        reader = NuScenesReader(
            args.dataroot, args.version, args.split, camera_names=(), verbose=verbose
        )
        gt = reader.ground_truth(progress=verbose)
        save_gt_json(args.out, gt)
    except MaptrError as err:
        return report_error("maptr-gt", err)
    if verbose:
        count = sum(len(v) for v in gt.values())
        print(f"wrote {len(gt)} samples, {count} elements to {args.out}")
    return 0


def _synth_parser() -> argparse.ArgumentParser:
    d = SynthConfig()
    parser = argparse.ArgumentParser(
        prog="maptr-synth",
        description="Write a synthetic dataset that nuscenes-devkit loads (tables, map expansion, "
        "camera JPEGs, splits.json), and/or preview pictures with the ground truth drawn on.",
    )
    out = parser.add_argument_group("output")
    out.add_argument("--out", required=True, help="dataset root (the devkit's dataroot)")
    out.add_argument(
        "--version", default=d.version, help="table folder name (default %(default)s)"
    )
    out.add_argument(
        "--overwrite",
        action="store_true",
        help="write over an existing dataset (in place; nothing is deleted)",
    )
    out.add_argument("--quiet", action="store_true", help="no progress output")
    gen = parser.add_argument_group("generation")
    gen.add_argument("--scenes", type=int, default=d.scenes, help="number of scenes")
    gen.add_argument("--seed", type=int, default=d.seed, help="master seed (same seed, same data)")
    gen.add_argument("--val-scenes", type=int, default=d.val_scenes, help="scenes put in 'val'")
    gen.add_argument(
        "--rig",
        metavar="RIG.yaml",
        help="render this rig's cameras (names, mountings, intrinsics, resolution; "
        "config/rigs/four_cam_robot.yaml, or maptr-bag calibration's file) instead of "
        "nuScenes' six",
    )
    gen.add_argument(
        "--image-scale",
        type=float,
        default=d.image_scale,
        help="written image size relative to 1600x900, or to the rig's resolution "
        "(intrinsics follow)",
    )
    gen.add_argument(
        "--render-scale",
        type=float,
        help="render at this scale, then area-average to --image-scale before the JPEG "
        "(a camera of the written size; default: render at --image-scale)",
    )
    gen.add_argument("--scene-seconds", type=float, default=d.scene_seconds, help="scene length")
    gen.add_argument(
        "--night-fraction", type=float, default=d.night_fraction, help="share of low-light scenes"
    )
    gen.add_argument("--jpeg-quality", type=int, default=d.jpeg_quality, help="JPEG quality")
    gen.add_argument(
        "--lidar-azimuths",
        type=int,
        default=d.lidar_azimuths,
        help="LIDAR_TOP firings per turn of each of its 32 beams (default %(default)s)",
    )
    gen.add_argument("--workers", type=int, default=1, help="processes rendering scenes")
    rec = parser.add_argument_group("recording")
    rec.add_argument(
        "--recording",
        action="store_true",
        help=f"write --out as recordings instead: {MAP_FILE} (Lanelet2) and one rosbag2 bag "
        f"per scene (/tf {TF_HZ:.0f} Hz, JPEGs and camera_info {IMAGE_HZ:.0f} Hz), the inputs "
        "of maptr-bag dataset",
    )
    rec.add_argument(
        "--recording-rig",
        metavar="RIG.yaml",
        help="the rig the recordings are rendered from (as --rig): its cameras' names, frame "
        "ids, mountings, intrinsics and resolution, its BEV frame as LIDAR_TOP",
    )
    prev = parser.add_argument_group("preview")
    prev.add_argument("--preview", metavar="DIR", help="also write preview PNGs to DIR")
    prev.add_argument("--preview-samples", type=int, default=3, help="how many previews")
    prev.add_argument(
        "--preview-only",
        action="store_true",
        help="only write previews of the existing dataset at --out",
    )
    return parser


def _synth_args_problem(args: argparse.Namespace) -> str | None:
    """What is wrong with ``maptr-synth``'s arguments, or None."""
    checks = (
        (args.scenes >= 1, "--scenes must be at least 1"),
        (0 <= args.val_scenes <= args.scenes, "--val-scenes must be in [0, --scenes]"),
        (0.05 <= args.image_scale <= 1.0, "--image-scale must be in [0.05, 1]"),
        (
            args.render_scale is None or args.image_scale <= args.render_scale <= 1.0,
            "--render-scale must be in [--image-scale, 1]",
        ),
        (args.scene_seconds > 0, "--scene-seconds must be positive"),
        (1 <= args.jpeg_quality <= 100, "--jpeg-quality must be in [1, 100]"),
        (0.0 <= args.night_fraction <= 1.0, "--night-fraction must be in [0, 1]"),
        (args.workers >= 1, "--workers must be at least 1"),
        (args.lidar_azimuths >= 8, "--lidar-azimuths must be at least 8"),
        (bool(args.preview) or not args.preview_only, "--preview-only needs --preview DIR"),
        (args.recording or not args.recording_rig, "--recording-rig needs --recording"),
        (not (args.rig and args.recording_rig), "give --rig or --recording-rig, not both"),
        (not (args.recording and args.preview), "--recording writes no dataset to preview"),
    )
    return next((msg for ok, msg in checks if not ok), None)


def synth_main(argv: Sequence[str] | None = None) -> int:
    """``maptr-synth``: generate a synthetic nuScenes-format dataset and/or its previews."""
    parser = _synth_parser()
    args = parser.parse_args(argv)
    prog = "maptr-synth: error:"
    problem = _synth_args_problem(args)
    if problem:
        print(f"{prog} {problem}", file=sys.stderr)
        return 2
    root = Path(args.out)
    try:
        if args.recording:
            return _write_recordings(args)
        rig = load_rig(args.rig) if args.rig else None
        if not args.preview_only:
            if (root / args.version / "scene.json").exists() and not args.overwrite:
                print(f"{prog} {root / args.version} exists (use --overwrite)", file=sys.stderr)
                return 2
            config = _config(args, rig)
            generate_dataset(root, config, workers=args.workers, progress=not args.quiet)
            if not args.quiet:
                n = config.scenes * config.samples_per_scene
                cams = f"{len(config.camera_names)} cameras" + (f" of {args.rig}" if rig else "")
                print(f"wrote {config.scenes} scenes, {n} samples ({cams}) to {root}")
        if args.preview:
            cameras = SynthConfig(rig=rig).camera_names
            paths = write_previews(
                root, args.version, args.preview, args.preview_samples, camera_names=cameras
            )
            if not args.quiet:
                print(f"wrote {len(paths)} previews to {args.preview}")
    except MaptrError as err:
        return report_error("maptr-synth", err)
    return 0


def _config(args: argparse.Namespace, rig: RigCalibration | None) -> SynthConfig:
    return SynthConfig(
        scenes=args.scenes,
        seed=args.seed,
        val_scenes=args.val_scenes,
        image_scale=args.image_scale,
        render_scale=args.render_scale,
        version=args.version,
        scene_seconds=args.scene_seconds,
        jpeg_quality=args.jpeg_quality,
        night_fraction=args.night_fraction,
        lidar_azimuths=args.lidar_azimuths,
        rig=rig,
    )


def _write_recordings(args: argparse.Namespace) -> int:
    rig_file = args.recording_rig or args.rig
    rig = load_rig(rig_file) if rig_file else None
    bags = write_recordings(args.out, _config(args, rig), progress=not args.quiet)
    if not args.quiet:
        flags = " ".join(f"--bag {b}" for b in bags)
        print(f"wrote {len(bags)} bags and {Path(args.out) / MAP_FILE}; make a dataset with:")
        print(f"  maptr-bag dataset {flags} --map {Path(args.out) / MAP_FILE} --out DATASET")
    return 0


if __name__ == "__main__":
    sys.exit(gt_main())
