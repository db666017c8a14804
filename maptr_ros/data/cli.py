"""Command-line entry points of the data tools.

``maptr-gt``: the ground truth of a nuScenes-format dataset in the reference's JSON layout.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from maptr_ros.data.nuscenes import ALL_SPLIT, DatasetError, NuScenesReader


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
    from maptr_ros.evaluation.io import save_gt_json

    args = _gt_parser().parse_args(argv)
    verbose = not args.quiet
    try:
        reader = NuScenesReader(
            args.dataroot, args.version, args.split, camera_names=(), verbose=verbose
        )
        gt = reader.ground_truth(progress=verbose)
        save_gt_json(args.out, gt)
    except (DatasetError, FileNotFoundError, OSError) as err:
        print(f"maptr-gt: error: {err}", file=sys.stderr)
        return 2
    if verbose:
        count = sum(len(v) for v in gt.values())
        print(f"wrote {len(gt)} samples, {count} elements to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(gt_main())
