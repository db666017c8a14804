"""``make demo``: a synthetic drive replayed through the real ``mapper`` node over DDS.

Steps: start the node with the shipped model (or ``--checkpoint``), replay the sample bag
(one synthetic scene the model never saw: 40 key frames, six cameras) at its recorded rate
while recording the node's outputs, score them against the bag's ground truth, and draw them.
Writes into ``--out`` (default ``out/demo``):

- ``output_bag/``: the node's ``/hd_map/elements``, ``/hd_map/markers`` and ``/diagnostics``;
- ``demo.mp4``: six cameras with the predictions projected, beside the BEV map of
  predictions over the ground truth; ``frame_*.png``: a few of its frames;
- ``map.json``: the mAP table, also printed at the end.

The ROS graph is isolated (a claimed ``ROS_DOMAIN_ID``, localhost discovery) unless those
variables are set already.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from maptr_ros.bag.output_video import render_outputs
from maptr_ros.bag.regress import regress
from maptr_ros.bag.replay import replay
from maptr_ros.errors import MaptrError, report_error
from maptr_ros.ros.graph_isolation import isolate_graph
from maptr_ros.runtime.predictor import default_checkpoint

SAMPLE_BAG = Path(__file__).resolve().parents[1] / "test" / "data" / "sample_scene"


def run_demo(
    out: Path, checkpoint: Path, bag: Path, rate: float = 1.0, pictures: int = 3
) -> dict[str, object]:
    """Replay, score and draw; returns the regression report as a dict."""
    out.mkdir(parents=True, exist_ok=True)
    recorded = out / "output_bag"
    if recorded.exists():
        shutil.rmtree(recorded)
    for old in out.glob("frame_*.png"):
        old.unlink()
    print(f"[1/3] replaying {bag} through the mapper node ({checkpoint.name}) ...", flush=True)
    summary = replay(
        bag,
        rate=rate,
        record=recorded,
        start_node=True,
        checkpoint=str(checkpoint),
        node_params={"input_qos": "reliable"},
        node_log=out / "mapper.log",
    )
    diag = summary.diagnostics or {}
    print(
        f"      node: {diag.get('sets_processed', 0)} camera sets answered, "
        f"{diag.get('sets_dropped', 0)} dropped, inference p50 "
        f"{diag.get('inference_ms_p50', float('nan'))} ms"
    )
    for problem in summary.problems:
        print(f"      problem: {problem}", file=sys.stderr)
    print("[2/3] drawing the outputs ...", flush=True)
    render = render_outputs(recorded, bag, out, pictures=pictures)
    print("[3/3] scoring against the ground truth ...", flush=True)
    report = regress(recorded, bag)
    result = report.to_dict()
    (out / "map.json").write_text(json.dumps(result, indent=2))
    print(report.format())
    print(f"\nwrote {out}/: output_bag/, {render.video.name}, ", end="")
    print(", ".join(p.name for p in render.pictures) + ", map.json, mapper.log")
    return result


def main(argv: Sequence[str] | None = None) -> int:
    """Command line of ``make demo``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0].strip("`: "))
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    parser.add_argument("--checkpoint", type=Path, help="model (default: the shipped one)")
    parser.add_argument("--bag", type=Path, default=SAMPLE_BAG, help="input bag (sample)")
    parser.add_argument("--rate", type=float, default=1.0, help="replay speed factor (1)")
    args = parser.parse_args(argv)
    checkpoint = args.checkpoint or default_checkpoint()
    if not checkpoint.exists():
        print(f"demo: no model at {checkpoint}; train one or pass --checkpoint", file=sys.stderr)
        return 2
    if not args.bag.exists():
        print(f"demo: no input bag at {args.bag}", file=sys.stderr)
        return 2
    isolate_graph()
    start = time.monotonic()
    try:
        run_demo(args.out, checkpoint, args.bag, args.rate)
    except MaptrError as exc:
        return report_error("demo", exc, status=1)
    print(f"demo took {time.monotonic() - start:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
