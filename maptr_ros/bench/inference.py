"""``maptr-bench``: MapTR inference time per camera set (nuScenes' six cameras, or a rig's:
``--rig``), end to end and per stage (preprocessing, backbone + neck, 2D-to-BEV encoder,
decoder, post-processing), for the eager fp32 reference and every optimised path in the
same run, against the machine's own peaks, plus the mapper node's own overhead.

    maptr-bench                           # nano, random weights, every path this machine has
    maptr-bench --checkpoint models/maptr_default.pt --paths eager-fp32 int8-bf16
    maptr-bench --json bench.json         # the figures for machines as well

Method. The CPU model and its matrix extensions come from ``/proc/cpuinfo``. The machine's
peaks (fp32, bf16 and int8 GEMM and convolution, ``maptr_ros.bench.machine_peaks``) are measured
first, in this process, on the threads the network uses. Each path then runs ``--warmup``
untimed calls and ``--repeats`` timed calls of ``Predictor.predict`` with a ``StageTimer``:
sequential timers around the stages of the same call (synchronised on CUDA), so the stages
of a call add up to that call (the small rest is Python glue between stages). The paths
are timed in interleaved rounds (one call of each per round), so that load from other
work falls on all of them alike. The table
gives per-stage medians and the median total; speed-ups are ratios to the reference measured
in the same run (the only figures worth comparing on a shared machine). The roofline table
divides each network stage's FLOPs (``maptr_ros.bench.flops.count_flops``) by its median
time and by the matching peak (``maptr_ros.bench.roofline``).

Fused kernels. Where the fused CPU sampling kernels are built (``maptr_ros.model.kernels``),
the eager and int8 CPU paths run with them, and each also runs as ``<path>-pt`` with the
PyTorch sampling, in the same rounds; the reference ``eager-fp32`` always runs the PyTorch
sampling (the network as it was before the kernels). After the timing, one profiled call
per path gives its top operators by self CPU time (``--top-ops``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.profiler import ProfilerActivity, profile
from tqdm import tqdm

from maptr_ros.bag.replay import replay
from maptr_ros.bench.flops import count_flops
from maptr_ros.bench.machine_peaks import Peak, format_peaks, measure_peaks
from maptr_ros.bench.roofline import (
    StageRate,
    format_rates,
    rates_header,
    stage_precisions,
    stage_rates,
)
from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES
from maptr_ros.camera.rig_calibration import load_rig
from maptr_ros.checkpoint import model_payload, save_checkpoint
from maptr_ros.data.calibration_frames import RENDERED_FRAMES
from maptr_ros.errors import MaptrError, report_error
from maptr_ros.model import build_model, get_config
from maptr_ros.model.config import CONFIGS
from maptr_ros.model.kernels import extension, pytorch_sampling, unavailable_reason
from maptr_ros.ros.graph_isolation import isolate_graph
from maptr_ros.runtime.cpu_features import CpuFeatures, detect_cpu_features
from maptr_ros.runtime.device_policy import cuda_supports_bf16, resolve_device
from maptr_ros.runtime.predictor import CameraView, Predictor, resolve_path
from maptr_ros.runtime.quantize import int8_available
from maptr_ros.runtime.stage_timer import StageTimer

STAGES: tuple[str, ...] = ("preprocess", "backbone+neck", "encoder", "decoder", "postprocess")
#: The sample bag the node overhead is measured with (source tree only).
SAMPLE_BAG = Path(__file__).resolve().parents[2] / "test" / "data" / "sample_scene"


@dataclass(frozen=True)
class PathSpec:
    """One execution path: the ``Predictor`` arguments that select it, and whether it may
    use the fused CPU kernels (False: the PyTorch sampling)."""

    name: str
    backend: str
    precision: str
    device: str
    kernels: bool = True


@dataclass
class PathResult:
    """Median milliseconds per frame, per stage and end to end, of one path; the achieved
    GFLOP/s and fraction of the matching peak of each network stage."""

    name: str
    backend: str = ""
    precision: str = ""
    stages_ms: dict[str, float] = field(default_factory=dict)
    stages_sum_ms: float = 0.0
    total_ms: float = 0.0
    fps: float = 0.0
    speedup: float = 1.0
    setup_s: float = 0.0
    max_abs_pts_diff: float = 0.0
    rates: dict[str, dict] = field(default_factory=dict)
    kernels: bool = False
    top_ops: list[tuple[str, float]] = field(default_factory=list)
    error: str | None = None


def available_paths(
    device: str, features: CpuFeatures | None = None, kernels: bool | None = None
) -> list[PathSpec]:
    """The paths worth timing on ``device`` (CPU: given its ``features``, default this
    machine's); the first is the reference. With the fused CPU kernels (``kernels``, default:
    whether they are built) each eager and int8 CPU path comes twice: with them, and as
    ``<name>-pt`` with the PyTorch sampling."""
    if device.startswith("cuda"):
        paths = [PathSpec("cuda-fp32", "reference", "fp32", device)]
        paths.append(PathSpec("cuda-fp32-opt", "eager", "fp32", device))
        if cuda_supports_bf16(torch.device(device)):
            paths.append(PathSpec("cuda-bf16", "eager", "bf16", device))
        paths.append(PathSpec("cuda-fp16", "eager", "fp16", device))
        paths.append(PathSpec("cuda-compile-fp16", "compile", "fp16", device))
        return paths
    features = features or detect_cpu_features()
    kernels = extension(warn=False) is not None if kernels is None else kernels
    sampled = [PathSpec("eager-fp32-opt", "eager", "fp32", "cpu")]
    if features.native_bf16:
        sampled.append(PathSpec("eager-bf16", "eager", "bf16", "cpu"))
    if int8_available():
        sampled.append(PathSpec("int8-fp32", "int8", "fp32", "cpu"))
        if features.native_bf16:
            sampled.append(PathSpec("int8-bf16", "int8", "bf16", "cpu"))
    paths = [PathSpec("eager-fp32", "reference", "fp32", "cpu", kernels=False)]
    for spec in sampled:
        paths.append(spec if kernels else dataclasses.replace(spec, kernels=False))
        if kernels:
            paths.append(dataclasses.replace(spec, name=f"{spec.name}-pt", kernels=False))
    paths.append(PathSpec("compile-fp32", "compile", "fp32", "cpu"))
    if features.native_bf16:
        paths.append(PathSpec("compile-bf16", "compile", "bf16", "cpu"))
    paths.append(PathSpec("onnxruntime-fp32", "onnxruntime", "fp32", "cpu"))
    return paths


def benchmark_inputs(predictor: Predictor, seed: int = 0) -> dict[str, CameraView]:
    """One camera image per camera of the model's rig (nuScenes': six of 1600x900), smooth
    random texture at the rig's resolution, with the rig's matrices, by camera name."""
    rng = np.random.default_rng(seed)
    rig = predictor.rig
    views = {}
    for name in predictor.camera_names:
        camera = rig.cameras[name]
        w, h = camera.width, camera.height
        coarse = rng.integers(0, 256, (-(-h // 100), -(-w // 100), 3), dtype=np.uint8)
        image = np.repeat(np.repeat(coarse, 100, 0), 100, 1)[:h, :w]
        views[name] = CameraView(image, camera.camera_matrix, rig.T_camera_from_bev(name))
    return views


@dataclass
class PreparedPath:
    """A path ready to time: its predictor, the benchmark inputs, the samples so far."""

    spec: PathSpec
    predictor: Predictor
    views: dict[str, CameraView]
    setup_s: float
    stage_samples: dict[str, list[float]] = field(default_factory=dict)
    totals: list[float] = field(default_factory=list)


def prepare_path(checkpoint: Path, spec: PathSpec, warmup: int) -> PreparedPath:
    """Build the path's predictor and run ``warmup`` untimed calls (at least one: the
    ``compile`` path compiles, the ``int8`` path is calibrated when it is built)."""
    start = time.perf_counter()
    path = {"device": spec.device, "precision": spec.precision, "backend": spec.backend}
    with _sampling(spec):
        predictor = Predictor(checkpoint, **path, calibration_frames=RENDERED_FRAMES)
        views = benchmark_inputs(predictor)
        for _ in range(max(warmup, 1)):  # the same call as the timed ones, timer included
            predictor.predict(views, timer=StageTimer(predictor.device))
    prepared = PreparedPath(spec, predictor, views, round(time.perf_counter() - start, 2))
    prepared.stage_samples = {name: [] for name in STAGES}
    return prepared


def _sampling(spec: PathSpec):
    """The context a path runs in: the PyTorch sampling unless it uses the kernels."""
    return pytorch_sampling(active=not spec.kernels)


def time_once(prepared: PreparedPath) -> None:
    """One timed ``Predictor.predict``, its stages timed inside the call."""
    timer = StageTimer(prepared.predictor.device)
    with _sampling(prepared.spec):
        prepared.predictor.predict(prepared.views, timer=timer)
    prepared.totals.append(timer.elapsed_ms())
    for name in STAGES:
        prepared.stage_samples[name].append(timer.ms[name])


def summarise(
    prepared: PreparedPath,
    reference_pts: np.ndarray | None,
    flops: dict[str, int] | None = None,
    peaks: dict[str, Peak] | None = None,
) -> tuple[PathResult, np.ndarray]:
    """Medians of a path's samples, its final-layer points (for checking against the
    reference's) and, given ``flops`` and ``peaks``, the stage rates."""
    predictor = prepared.predictor
    result = PathResult(prepared.spec.name, predictor.backend, predictor.precision)
    result.setup_s = prepared.setup_s
    result.stages_ms = {
        n: round(statistics.median(v), 2) for n, v in prepared.stage_samples.items()
    }
    result.stages_sum_ms = round(sum(result.stages_ms.values()), 2)
    result.total_ms = round(statistics.median(prepared.totals), 2)
    result.fps = round(1e3 / result.total_ms, 1)
    if flops is not None and peaks is not None:
        precisions = stage_precisions(predictor.backend, predictor.precision)
        rates = stage_rates(result.stages_ms, flops, precisions, peaks)
        result.rates = {
            name: {
                "gflops": r.gflops,
                "peak": r.peak_key,
                "peak_gflops": r.peak_gflops,
                "fraction": r.fraction,
            }
            for name, r in rates.items()
        }
    result.kernels = prepared.spec.kernels and prepared.spec.device == "cpu"
    with _sampling(prepared.spec):
        final_pts = predictor.forward(*predictor.preprocess(prepared.views))[1][-1]
    final_pts = final_pts.cpu().numpy()
    if reference_pts is not None:
        result.max_abs_pts_diff = float(np.abs(final_pts - reference_pts).max())
    return result, final_pts


def node_overhead(checkpoint: Path, spec: PathSpec, bag: Path) -> dict[str, float] | None:
    """The mapper node's overhead over a replay of ``bag`` at its recorded rate, on an
    isolated localhost ROS graph: wall clock (newest image in to result out, minus the
    predictor's time and any wait for the busy worker), which includes waiting for the
    cores the replayer and the network share, and the node's own CPU time per set (thread
    CPU time of its callbacks and of its worker around the network), which does not."""
    isolate_graph()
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
        "node_cpu_ms_p50",
        "node_cpu_ms_p99",
        "node_path_cpu_ms_p50",
        "node_path_cpu_ms_p99",
        "queued_ms_p50",
        "inference_ms_p50",
        "end_to_end_ms_p50",
    )
    if not all(k in diag for k in keys):
        return None
    out = {k: float(diag[k]) for k in keys}
    out["sets_processed"] = float(diag.get("sets_processed", 0))
    out.update({f"delivered_{c}": r for c, r in delivery_ratios(summary.published, diag).items()})
    return out


def delivery_ratios(
    published: Mapping[str, int], diagnostics: Mapping[str, Any]
) -> dict[str, float]:
    """Per camera, the share of its published images the node says it received
    (``images_<camera>`` of its diagnostics): what the transport delivered on this machine
    under its load at the time, a figure to report beside the CPU, not a property of the
    node."""
    ratios = {}
    for topic, count in sorted(published.items()):
        camera = topic.strip("/").split("/")[0]
        key = f"images_{camera}"
        if topic.endswith(("/image_raw", "/compressed")) and count and key in diagnostics:
            ratios[camera] = round(int(diagnostics[key]) / count, 4)
    return ratios


def top_ops(prepared: PreparedPath, count: int) -> list[tuple[str, float]]:
    """The ``count`` operators with the most self CPU time in one profiled
    ``Predictor.predict`` of the path, as ``(name, ms)``."""
    with _sampling(prepared.spec), profile(activities=[ProfilerActivity.CPU]) as prof:
        prepared.predictor.predict(prepared.views)
    events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    return [(e.key, round(e.self_cpu_time_total / 1e3, 2)) for e in events[:count]]


def format_top_ops(results: Sequence[PathResult]) -> str:
    """One line per path: its top operators by self CPU time (ms in one call)."""
    lines = ["top operators by self CPU time (ms in one profiled call; profiler overhead in)"]
    for r in results:
        if r.top_ops:
            ops = ", ".join(f"{name} {ms:.1f}" for name, ms in r.top_ops)
            lines.append(f"{r.name:<18}{ops}")
    return "\n".join(lines)


def format_table(results: Sequence[PathResult]) -> str:
    """The per-path table: stage medians, their sum, total, FPS, speed-up over the
    reference, and which sampling it ran (fused kernels or PyTorch)."""
    head = f"{'path':<18}" + "".join(f"{s:>14}" for s in STAGES)
    head += f"{'sum':>9}{'total ms':>10}{'FPS':>7}{'speed-up':>10}{'max |dpts|':>12}{'kernels':>9}"
    lines = [head, "-" * len(head)]
    for r in results:
        if r.error:
            lines.append(f"{r.name:<18}  failed: {r.error}")
            continue
        row = f"{r.name:<18}" + "".join(f"{r.stages_ms[s]:>14.1f}" for s in STAGES)
        row += f"{r.stages_sum_ms:>9.1f}{r.total_ms:>10.1f}{r.fps:>7.1f}{r.speedup:>9.2f}x"
        row += f"{r.max_abs_pts_diff:>12.1e}{'fused' if r.kernels else 'pytorch':>9}"
        lines.append(row)
    return "\n".join(lines)


def format_roofline(results: Sequence[PathResult]) -> str:
    """Per path and network stage: achieved GFLOP/s and its share of the matching peak."""
    lines = [rates_header()]
    for r in results:
        if r.error or not r.rates:
            continue
        rates = {
            name: StageRate(float(v["gflops"]), str(v["peak"]), v["peak_gflops"])
            for name, v in r.rates.items()
        }
        lines.append(format_rates(r.name, rates))
    return "\n".join(lines)


def machine_line(features: CpuFeatures) -> str:
    """CPU model, matrix extensions, torch's kernel level and the load average."""
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    return (
        f"CPU: {features.describe()}; torch kernels {torch.backends.cpu.get_cpu_capability()}; "
        f"load average {load}"
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="maptr-bench", description=__doc__.splitlines()[0].strip("`: ")
    )
    parser.add_argument("--config", default="nano", choices=list(CONFIGS))
    parser.add_argument("--checkpoint", type=Path, help="trained weights (default: random)")
    parser.add_argument(
        "--rig",
        type=Path,
        help="random weights for this rig file's cameras (default: nuScenes' six); a "
        "checkpoint brings its own rig",
    )
    parser.add_argument("--device", default="auto", help="auto (CUDA if present), cpu, cuda")
    parser.add_argument("--paths", nargs="+", help="path names to run (default: all)")
    parser.add_argument("--repeats", type=int, default=20, help="timed runs per figure (20)")
    parser.add_argument("--warmup", type=int, default=3, help="untimed runs first (3)")
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: all cores)")
    parser.add_argument(
        "--peak-budget",
        type=float,
        default=0.3,
        help="seconds per kernel for the machine's peaks (0.3); 0 skips them",
    )
    parser.add_argument(
        "--node",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also measure the node's overhead over the sample bag (default on)",
    )
    parser.add_argument(
        "--top-ops",
        type=int,
        default=6,
        help="profile one call per path and print its N top operators (6); 0 skips it",
    )
    parser.add_argument("--json", type=Path, help="write the figures as JSON")
    return parser


def _random_checkpoint(config: str, folder: Path, rig_file: Path | None = None) -> Path:
    torch.manual_seed(0)
    checkpoint = folder / f"{config}-random.pt"
    net = get_config(config)
    if rig_file is None:
        save_checkpoint(checkpoint, model_payload(build_model(net), net))
        return checkpoint
    rig = load_rig(rig_file)
    net = net.for_rig(rig.camera_names)
    save_checkpoint(checkpoint, model_payload(build_model(net), net, rig.bev, rig))
    return checkpoint


class BenchError(MaptrError, ValueError):
    """A benchmark asked for something this machine does not have (an unknown path)."""


def _select(specs: list[PathSpec], names: Sequence[str] | None) -> list[PathSpec]:
    """The reference plus the named paths; BenchError for a name not available here."""
    if not names:
        return specs
    unknown = set(names) - {s.name for s in specs}
    if unknown:
        here = ", ".join(s.name for s in specs)
        msg = f"unknown path(s) {sorted(unknown)}; here: {here}"
        raise BenchError(msg)
    return [specs[0]] + [s for s in specs[1:] if s.name in names]


def run_paths(
    checkpoint: Path,
    specs: Sequence[PathSpec],
    args: argparse.Namespace,
    flops: dict[str, int],
    peaks: dict[str, Peak],
) -> list[PathResult]:
    """Every path prepared, then timed in interleaved rounds (one call of each path per
    round, the order rotating), so that a change of the machine's load falls on all paths
    alike; the first path is the reference of the speed-ups."""
    prepared: list[PreparedPath | PathResult] = []
    for spec in tqdm(specs, desc="preparing", unit="path"):
        try:
            prepared.append(prepare_path(checkpoint, spec, args.warmup))
        except Exception as exc:  # a path this machine cannot run is reported, not fatal
            prepared.append(PathResult(spec.name, error=f"{type(exc).__name__}: {exc}"))
    ready = [p for p in prepared if isinstance(p, PreparedPath)]
    for round_index in tqdm(range(args.repeats), desc="timing", unit="round"):
        shift = round_index % max(len(ready), 1)
        for path in ready[shift:] + ready[:shift]:
            time_once(path)
    results, reference_pts = [], None
    for item in prepared:
        if isinstance(item, PathResult):
            results.append(item)
            continue
        result, pts = summarise(item, reference_pts, flops, peaks)
        if args.top_ops > 0:
            result.top_ops = top_ops(item, args.top_ops)
        reference_pts = pts if reference_pts is None else reference_pts
        results.append(result)
    ref = results[0]
    for r in results:
        if not r.error and not ref.error:
            r.speedup = round(ref.total_ms / r.total_ms, 2)
    return results


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``maptr-bench``."""
    args = _parser().parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = str(resolve_device(args.device))
    features = detect_cpu_features()
    with tempfile.TemporaryDirectory(prefix="maptr-bench-") as tmp:
        try:
            checkpoint = args.checkpoint or _random_checkpoint(args.config, Path(tmp), args.rig)
            config = Predictor(checkpoint, device="cpu", backend="reference").config
            specs = _select(available_paths(device, features), args.paths)
        except MaptrError as exc:
            return report_error("maptr-bench", exc)
        threads = torch.get_num_threads()
        hardware = torch.cuda.get_device_name(device) if device.startswith("cuda") else ""
        print(f"maptr-bench: {config.name}, {threads} threads, torch {torch.__version__}")
        print(machine_line(features) + (f"; GPU: {hardware}" if hardware else ""))
        why = unavailable_reason()
        print("fused CPU kernels: " + (f"not available ({why})" if why else "built"))
        peaks = measure_peaks(args.peak_budget) if args.peak_budget > 0 else {}
        if peaks:
            print(format_peaks(peaks, threads))
        flops = count_flops(config)
        print(
            "GFLOPs per frame: "
            + ", ".join(f"{k} {v / 1e9:.1f}" for k, v in flops.items() if k != "total")
            + f"; total {flops['total'] / 1e9:.1f}"
        )
        results = run_paths(checkpoint, specs, args, flops, peaks)
        print(format_table(results))
        if peaks:
            print(format_roofline(results))
        if args.top_ops > 0:
            print(format_top_ops(results))
        chosen = resolve_path("auto", "auto", torch.device(device), features)
        print(f"Predictor default here: backend {chosen.backend}, precision {chosen.precision}")
        print(machine_line(features).split("; ")[-1] + " (after the paths)")
        overhead = None
        nuscenes = tuple(config.camera_names) == CAMERA_NAMES  # the sample bag's cameras
        if args.node and not nuscenes:
            print("node overhead: skipped (the sample bag has nuScenes' cameras, not the rig's)")
        if args.node and nuscenes and SAMPLE_BAG.exists():
            spec = next((s for s in specs if s.backend == chosen.backend
                         and s.precision == chosen.precision), specs[0])  # fmt: skip
            overhead = node_overhead(checkpoint, spec, SAMPLE_BAG)
            _print_overhead(spec, overhead)
            _print_delivery(overhead, machine_line(features))
        elif args.node:
            print("node overhead: skipped (the sample bag is only in the source tree)")
    if args.json:
        report = {
            "config": config.name,
            "cpu": {"model": features.model, "extensions": features.matrix_extensions()},
            "gpu": hardware or None,
            "threads": threads,
            "torch": torch.__version__,
            "load_average": list(os.getloadavg()),
            "peaks_gflops": {k: p.gflops for k, p in peaks.items()},
            "flops": flops,
            "paths": [asdict(r) for r in results],
            "auto": {"backend": chosen.backend, "precision": chosen.precision},
            "kernels": not unavailable_reason(),
            "node_overhead": overhead,
        }
        args.json.write_text(json.dumps(report, indent=2))
        print(f"wrote {args.json}")
    return 0


def _print_overhead(spec: PathSpec, overhead: dict[str, float] | None) -> None:
    if overhead is None:
        print("node overhead: the node reported no latencies (see the replay's output)")
        return
    o = overhead
    print(
        f"node overhead ({spec.name}, {o['sets_processed']:.0f} sets of the sample bag): "
        f"wall clock p50 {o['overhead_ms_p50']:.2f} ms, p99 {o['overhead_ms_p99']:.2f} ms; "
        f"the node's own CPU time on the latency path (completing image's callback and the "
        f"worker around the network) p50 {o['node_path_cpu_ms_p50']:.2f} ms, p99 "
        f"{o['node_path_cpu_ms_p99']:.2f} ms; in all per set (six image callbacks "
        f"included) p50 {o['node_cpu_ms_p50']:.2f} ms, p99 {o['node_cpu_ms_p99']:.2f} ms "
        f"(inference p50 {o['inference_ms_p50']:.0f} ms, queued p50 "
        f"{o['queued_ms_p50']:.0f} ms, not counted)"
    )


def _print_delivery(overhead: dict[str, float] | None, machine: str) -> None:
    delivered = {k.removeprefix("delivered_"): v for k, v in (overhead or {}).items()
                 if k.startswith("delivered_")}  # fmt: skip
    if delivered:
        shares = ", ".join(f"{c} {100 * r:.0f}%" for c, r in delivered.items())
        print(f"images delivered to the node per camera (replay, reliable): {shares}; {machine}")


if __name__ == "__main__":
    raise SystemExit(main())
