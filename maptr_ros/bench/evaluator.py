"""Random but plausible evaluation data, and the evaluator benchmark.

``random_dataset`` builds ground truth shaped like nuScenes maps around the ego vehicle
(dividers and boundaries running roughly along y, rectangular pedestrian crossings) and
model-like predictions (noisy copies of most GT elements with high scores, weaker duplicates,
low-score clutter; 20 points each). The tests use it for the fast-versus-loop comparison.

Run ``python -m maptr_ros.bench.evaluator`` to time ``maptr-eval --pred --gt`` on
nuScenes val size (6019 samples x 50 predictions) and the loop reference on a subset.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from maptr_ros.classes import MapClass
from maptr_ros.elements import MapElement
from maptr_ros.evaluation.evaluator import evaluate
from maptr_ros.evaluation.reference_loop import evaluate_loop
from maptr_ros.formats.reference_json import save_gt_json, save_results_json
from maptr_ros.geometry import NUM_POINTS, resample_polyline, signed_area

_X_HALF, _Y_HALF = 15.0, 30.0


def _clip(pts: np.ndarray) -> np.ndarray:
    return np.clip(pts, [-_X_HALF, -_Y_HALF], [_X_HALF, _Y_HALF])


def _lane_line(rng: np.random.Generator) -> np.ndarray:
    """A polyline running roughly along y, gently curved, 2 to 12 vertices."""
    y0 = rng.uniform(-_Y_HALF, _Y_HALF - 5.0)
    length = rng.uniform(5.0, 60.0)
    y = np.linspace(y0, min(y0 + length, _Y_HALF), int(rng.integers(2, 13)))
    x = (
        rng.uniform(-_X_HALF, _X_HALF)
        + rng.normal(0, 0.05) * (y - y0)
        + rng.normal(0, 0.002) * (y - y0) ** 2
    )
    pts = _clip(np.stack([x, y], axis=1))
    return pts if rng.random() < 0.5 else pts[::-1]


def _crossing(rng: np.random.Generator) -> np.ndarray:
    """A closed clockwise rectangle of 3-5 m by 8-15 m, any heading."""
    w, h = rng.uniform(3.0, 5.0), rng.uniform(8.0, 15.0)
    corners = np.array([[-w, -h], [-w, h], [w, h], [w, -h]]) / 2
    a = rng.uniform(0, np.pi)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    ring = corners @ rot.T + rng.uniform([-12, -26], [12, 26])
    if signed_area(ring) > 0:
        ring = ring[::-1]
    return np.concatenate([ring, ring[:1]])


def random_sample_gt(rng: np.random.Generator) -> list[MapElement]:
    """GT elements of one plausible sample (raw vertices)."""
    out = [MapElement(MapClass.DIVIDER, _lane_line(rng)) for _ in range(rng.poisson(6))]
    out += [
        MapElement(MapClass.PED_CROSSING, _crossing(rng), closed=True)
        for _ in range(rng.poisson(2))
    ]
    out += [MapElement(MapClass.BOUNDARY, _lane_line(rng)) for _ in range(rng.poisson(4))]
    return out


def random_sample_preds(
    rng: np.random.Generator, gt: list[MapElement], num_preds: int = 50
) -> list[MapElement]:
    """Model-like predictions for one sample: ``num_preds`` elements of 20 points."""
    preds: list[MapElement] = []
    for e in gt:
        base = resample_polyline(e.pts_bev, NUM_POINTS)
        for sigma, p_keep, lo, hi in ((0.4, 0.75, 0.3, 1.0), (0.8, 0.35, 0.05, 0.6)):
            if rng.random() < p_keep:
                pts = base + rng.normal(0, sigma, 2) + rng.normal(0, sigma / 2, base.shape)
                if e.closed:
                    pts[-1] = pts[0]
                preds.append(MapElement(e.class_id, pts, float(rng.uniform(lo, hi)), e.closed))
    while len(preds) < num_preds:
        start = rng.uniform([-_X_HALF, -_Y_HALF], [_X_HALF, _Y_HALF])
        steps = rng.normal(0, 1.0, (NUM_POINTS - 1, 2)) + rng.normal(0, 1.0, 2)
        pts = _clip(np.concatenate([start[None], start + np.cumsum(steps, axis=0)]))
        preds.append(MapElement(int(rng.integers(0, 3)), pts, float(rng.uniform(0, 0.4))))
    preds.sort(key=lambda e: -e.score)
    keep = preds[:num_preds]
    order = rng.permutation(len(keep))  # files list predictions in no particular order
    return [keep[i] for i in order]


def random_dataset(
    num_samples: int, num_preds: int = 50, seed: int = 0
) -> tuple[dict[str, list[MapElement]], dict[str, list[MapElement]]]:
    """``(preds, gts)`` keyed by made-up sample tokens."""
    rng = np.random.default_rng(seed)
    preds, gts = {}, {}
    for i in range(num_samples):
        token = f"{i:032x}"
        gts[token] = random_sample_gt(rng)
        preds[token] = random_sample_preds(rng, gts[token], num_preds)
    return preds, gts


def _children_cpu() -> float:
    import resource

    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def main(argv: list[str] | None = None) -> int:
    """Time ``maptr-eval --pred --gt`` at val size and the loop reference on a subset."""
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--samples", type=int, default=6019, help="samples (nuScenes val: 6019)")
    parser.add_argument("--preds", type=int, default=50, help="predictions per sample")
    parser.add_argument("--loop-samples", type=int, default=100, help="subset for the loop")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    load = os.getloadavg()[0]
    print(f"{os.cpu_count()} CPU cores, load average {load:.1f} (other work slows every figure)")
    t0 = time.perf_counter()
    preds, gts = random_dataset(args.samples, args.preds, args.seed)
    print(
        f"generated {args.samples} samples x {args.preds} predictions "
        f"({sum(map(len, gts.values()))} GT) in {time.perf_counter() - t0:.1f} s"
    )
    with tempfile.TemporaryDirectory() as tmp:
        gt_path = Path(tmp) / "gt.json"
        save_gt_json(gt_path, gts)
        for decimals in (None, 4):
            pred_path = Path(tmp) / f"results_{decimals}.json"
            save_results_json(pred_path, preds, {"source": "bench"}, decimals=decimals)
            mb = (pred_path.stat().st_size + gt_path.stat().st_size) / 2**20
            cmd = [
                sys.executable,
                "-m",
                "maptr_ros.evaluation.cli",
                "--pred",
                str(pred_path),
                "--gt",
                str(gt_path),
                "--json",
                str(Path(tmp) / "metrics.json"),
            ]
            cpu0 = _children_cpu()
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
            t_cli = time.perf_counter() - t0
            cpu = _children_cpu() - cpu0
            digits = "full precision" if decimals is None else f"{decimals} decimals"
            print(
                f"maptr-eval --pred --gt, {args.samples} samples, {mb:.0f} MB of JSON "
                f"({digits}): {t_cli:.2f} s wall, {cpu:.2f} s CPU (interpreter start, JSON "
                "parsing, evaluation)"
            )

    t0, c0 = time.perf_counter(), time.process_time()
    fast_all = evaluate(preds, gts)
    t_fast, c_fast = time.perf_counter() - t0, time.process_time() - c0
    print(f"evaluate() in memory, {args.samples} samples: {t_fast:.2f} s wall, {c_fast:.2f} s CPU")

    subset = list(gts)[: args.loop_samples]
    sub_gts = {t: gts[t] for t in subset}
    sub_preds = {t: preds[t] for t in subset}
    t0 = time.perf_counter()
    fast = evaluate(sub_preds, sub_gts)
    t_fast_sub = time.perf_counter() - t0
    t0 = time.perf_counter()
    loop = evaluate_loop(sub_preds, sub_gts)
    t_loop = time.perf_counter() - t0
    diff = np.abs(fast.ap_pct / 100 - loop).max()
    print(
        f"subset of {len(subset)} samples: fast {t_fast_sub:.2f} s, loop reference "
        f"{t_loop:.2f} s ({t_loop / max(t_fast_sub, 1e-9):.0f}x; extrapolated to "
        f"{args.samples}: {t_loop * args.samples / len(subset):.0f} s); "
        f"max |AP difference| {diff:.2e}"
    )
    print(f"full-set mAP {fast_all.map_pct:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
