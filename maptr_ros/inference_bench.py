"""``maptr-bench``: MapTR inference time per six-camera frame, end to end and per stage
(preprocessing, backbone + neck, 2D-to-BEV encoder, decoder, post-processing), for the eager
fp32 reference and every optimised path in the same run, plus the mapper node's own overhead.

    maptr-bench                           # nano, random weights, every path this machine has
    maptr-bench --checkpoint models/maptr_default.pt --paths eager-fp32 eager-bf16
    maptr-bench --json bench.json         # the figures for machines as well

Figures are medians over ``--repeats`` runs after ``--warmup`` runs; speed-ups are ratios to
the reference measured in the same run (the only figures worth comparing on a shared
machine).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from maptr_ros.bag.replay import replay
from maptr_ros.checkpoint import CheckpointError, model_payload, save_checkpoint
from maptr_ros.model import build_model, get_config
from maptr_ros.model.config import CONFIGS
from maptr_ros.model.inference import cpu_supports_bf16
from maptr_ros.model.postprocess import postprocess
from maptr_ros.nuscenes_rig import NUSCENES_CAMERAS, NUSCENES_LIDAR, T_camera_from_bev
from maptr_ros.predictor import CameraView, Predictor, PredictorError

STAGES: tuple[str, ...] = ("preprocess", "backbone+neck", "encoder", "decoder", "postprocess")
#: The sample bag the node overhead is measured with (source tree only).
SAMPLE_BAG = Path(__file__).resolve().parents[1] / "test" / "data" / "sample_scene"


@dataclass(frozen=True)
class PathSpec:
    """One execution path: the ``Predictor`` arguments that select it."""

    name: str
    backend: str
    precision: str
    device: str


@dataclass
class PathResult:
    """Median milliseconds per frame, per stage and end to end, of one path."""

    name: str
    stages_ms: dict[str, float] = field(default_factory=dict)
    total_ms: float = 0.0
    fps: float = 0.0
    speedup: float = 1.0
    setup_s: float = 0.0
    max_abs_pts_diff: float = 0.0
    error: str | None = None


def available_paths(device: str) -> list[PathSpec]:
    """The paths worth timing on ``device``; the first is the reference."""
    if device.startswith("cuda"):
        paths = [PathSpec("cuda-fp32", "reference", "fp32", device)]
        paths.append(PathSpec("cuda-fp32-opt", "eager", "fp32", device))
        if torch.cuda.is_bf16_supported():
            paths.append(PathSpec("cuda-bf16", "eager", "bf16", device))
        paths.append(PathSpec("cuda-fp16", "eager", "fp16", device))
        paths.append(PathSpec("cuda-compile-fp16", "compile", "fp16", device))
        return paths
    paths = [
        PathSpec("eager-fp32", "reference", "fp32", "cpu"),
        PathSpec("eager-fp32-opt", "eager", "fp32", "cpu"),
    ]
    if cpu_supports_bf16():
        paths.append(PathSpec("eager-bf16", "eager", "bf16", "cpu"))
    paths.append(PathSpec("compile-fp32", "compile", "fp32", "cpu"))
    if cpu_supports_bf16():
        paths.append(PathSpec("compile-bf16", "compile", "bf16", "cpu"))
    paths.append(PathSpec("onnxruntime-fp32", "onnxruntime", "fp32", "cpu"))
    return paths


def benchmark_inputs(predictor: Predictor, seed: int = 0) -> dict[str, CameraView]:
    """Six 1600x900 camera images (smooth random texture) with the nuScenes rig's matrices,
    by camera name."""
    rng = np.random.default_rng(seed)
    views = {}
    for name in predictor.camera_names:
        coarse = rng.integers(0, 256, (9, 16, 3), dtype=np.uint8)
        image = np.repeat(np.repeat(coarse, 100, 0), 100, 1)
        camera = NUSCENES_CAMERAS[name]
        T = T_camera_from_bev(camera, NUSCENES_LIDAR)
        views[name] = CameraView(image, camera.camera_matrix, T)
    return views


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _median_ms(fn: Callable[[], object], device: torch.device, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        _sync(device)
        start = time.perf_counter()
        fn()
        _sync(device)
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def time_path(
    checkpoint: Path, spec: PathSpec, repeats: int, warmup: int, reference_pts: np.ndarray | None
) -> tuple[PathResult, np.ndarray]:
    """Time one path per stage and end to end; also its final-layer points (for checking)."""
    start = time.perf_counter()
    predictor = Predictor(
        checkpoint, device=spec.device, precision=spec.precision, backend=spec.backend
    )
    views = benchmark_inputs(predictor)
    inputs = predictor.preprocess(views)
    stages = predictor.runner.stages
    images, lidar2img, mask = inputs
    for _ in range(max(warmup, 1)):  # the compile path compiles here
        predictor.predict(views)
    setup_s = time.perf_counter() - start
    features = stages["features"](images, mask)
    bev = stages["bev"](features, lidar2img, mask)
    cls_logits, pts = stages["decode"](bev)
    pc_range, top_k = predictor.config.pc_range, predictor.top_k
    device = predictor.device
    result = PathResult(spec.name, setup_s=round(setup_s, 2))
    timed: dict[str, Callable[[], object]] = {
        "preprocess": lambda: predictor.preprocess(views),
        "backbone+neck": lambda: stages["features"](images, mask),
        "encoder": lambda: stages["bev"](features, lidar2img, mask),
        "decoder": lambda: stages["decode"](bev),
        "postprocess": lambda: postprocess(cls_logits.float(), pts.float(), pc_range, top_k),
    }
    for name in STAGES:
        result.stages_ms[name] = round(_median_ms(timed[name], device, repeats), 2)
    result.total_ms = round(_median_ms(lambda: predictor.predict(views), device, repeats), 2)
    result.fps = round(1e3 / result.total_ms, 1)
    final_pts = predictor.forward(*inputs)[1][-1].cpu().numpy()
    if reference_pts is not None:
        result.max_abs_pts_diff = float(np.abs(final_pts - reference_pts).max())
    return result, final_pts


def node_overhead(checkpoint: Path, spec: PathSpec, bag: Path) -> dict[str, float] | None:
    """The mapper node's overhead (newest image in to result out, minus the predictor's time
    and any wait for the busy worker) over a replay of ``bag`` at its recorded rate, on an
    isolated localhost ROS graph."""
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(100, 200)))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    params = {
        "device": spec.device,
        "precision": spec.precision,
        "backend": spec.backend,
        "input_qos": "reliable",
        "diagnostics_period": 0.5,
    }
    summary = replay(bag, start_node=True, checkpoint=str(checkpoint), node_params=params)
    diag = summary.diagnostics or {}
    keys = (
        "overhead_ms_p50",
        "overhead_ms_p99",
        "queued_ms_p50",
        "inference_ms_p50",
        "end_to_end_ms_p50",
    )
    if not all(k in diag for k in keys):
        return None
    out = {k: float(diag[k]) for k in keys}
    out["sets_processed"] = float(diag.get("sets_processed", 0))
    return out


def cpu_name() -> str:
    """The CPU model as the kernel reports it."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def format_table(results: Sequence[PathResult]) -> str:
    """The per-path table: stage medians, total, FPS and speed-up over the reference."""
    head = f"{'path':<18}" + "".join(f"{s:>15}" for s in STAGES)
    head += f"{'total ms':>10}{'FPS':>7}{'speed-up':>10}{'max |dpts|':>12}"
    lines = [head, "-" * len(head)]
    for r in results:
        if r.error:
            lines.append(f"{r.name:<18}  failed: {r.error}")
            continue
        row = f"{r.name:<18}" + "".join(f"{r.stages_ms[s]:>15.1f}" for s in STAGES)
        row += f"{r.total_ms:>10.1f}{r.fps:>7.1f}{r.speedup:>9.2f}x{r.max_abs_pts_diff:>12.1e}"
        lines.append(row)
    return "\n".join(lines)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="maptr-bench", description=__doc__.splitlines()[0].strip("`: ")
    )
    parser.add_argument("--config", default="nano", choices=list(CONFIGS))
    parser.add_argument("--checkpoint", type=Path, help="trained weights (default: random)")
    parser.add_argument("--device", default="auto", help="auto (CUDA if present), cpu, cuda")
    parser.add_argument("--paths", nargs="+", help="path names to run (default: all)")
    parser.add_argument("--repeats", type=int, default=20, help="timed runs per figure (20)")
    parser.add_argument("--warmup", type=int, default=3, help="untimed runs first (3)")
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: all cores)")
    parser.add_argument(
        "--node",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also measure the node's overhead over the sample bag (default on)",
    )
    parser.add_argument("--json", type=Path, help="write the figures as JSON")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``maptr-bench``."""
    args = _parser().parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = "cuda" if args.device == "auto" and torch.cuda.is_available() else args.device
    device = "cpu" if device == "auto" else device
    with tempfile.TemporaryDirectory(prefix="maptr-bench-") as tmp:
        checkpoint = args.checkpoint
        if checkpoint is None:
            torch.manual_seed(0)
            checkpoint = Path(tmp) / f"{args.config}-random.pt"
            save_checkpoint(
                checkpoint, model_payload(build_model(args.config), get_config(args.config))
            )
        try:
            config_name = Predictor(checkpoint, device="cpu", backend="reference").config.name
        except (CheckpointError, PredictorError) as exc:
            print(f"maptr-bench: {exc}", file=sys.stderr)
            return 2
        specs = available_paths(device)
        if args.paths:
            unknown = set(args.paths) - {s.name for s in specs}
            if unknown:
                names = ", ".join(s.name for s in specs)
                msg = f"maptr-bench: unknown path(s) {sorted(unknown)}; here: {names}"
                print(msg, file=sys.stderr)
                return 2
            specs = [specs[0]] + [s for s in specs[1:] if s.name in args.paths]
        hardware = torch.cuda.get_device_name(device) if device.startswith("cuda") else cpu_name()
        threads = torch.get_num_threads()
        print(
            f"maptr-bench: {config_name}, {hardware}, {threads} threads, torch {torch.__version__}"
        )
        results, reference_pts = [], None
        for spec in tqdm(specs, desc="paths", unit="path"):
            try:
                result, pts = time_path(checkpoint, spec, args.repeats, args.warmup, reference_pts)
            except Exception as exc:  # a path this machine cannot run is reported, not fatal
                results.append(PathResult(spec.name, error=f"{type(exc).__name__}: {exc}"))
                continue
            if reference_pts is None:
                reference_pts = pts
            results.append(result)
        ref = results[0]
        for r in results:
            if not r.error and not ref.error:
                r.speedup = round(ref.total_ms / r.total_ms, 2)
        print(format_table(results))
        default = Predictor(checkpoint, device=device)
        print(f"Predictor default here: backend {default.backend}, precision {default.precision}")
        overhead = None
        if args.node and SAMPLE_BAG.exists():
            spec = next((s for s in specs if s.backend == default.backend
                         and s.precision == default.precision), specs[0])  # fmt: skip
            overhead = node_overhead(checkpoint, spec, SAMPLE_BAG)
            if overhead is None:
                print("node overhead: the node reported no latencies (see the replay's output)")
            else:
                print(
                    f"node overhead ({spec.name}, {overhead['sets_processed']:.0f} sets of the "
                    f"sample bag): p50 {overhead['overhead_ms_p50']:.2f} ms, "
                    f"p99 {overhead['overhead_ms_p99']:.2f} ms (inference p50 "
                    f"{overhead['inference_ms_p50']:.0f} ms, queued p50 "
                    f"{overhead['queued_ms_p50']:.0f} ms, not counted)"
                )
        elif args.node:
            print("node overhead: skipped (the sample bag is only in the source tree)")
    if args.json:
        report = {
            "config": config_name,
            "hardware": hardware,
            "threads": threads,
            "torch": torch.__version__,
            "paths": [asdict(r) for r in results],
            "node_overhead": overhead,
        }
        args.json.write_text(json.dumps(report, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
