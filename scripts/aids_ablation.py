"""MapTRv2's training aids on synthetic data at an equal wall-clock budget per arm.

    .venv/bin/python scripts/aids_ablation.py DATA RUNS [--base-steps 1280] [--arms all baseline]

1. Measures, on this machine and in one interleaved run, the time of one training step of
   every arm (real batches of DATA, dense targets included) and keeps it in
   ``RUNS/step_costs.json`` (measured once; delete the file to measure again).
2. Gives every arm the same wall-clock budget: ``--base-steps`` steps of the baseline, so an
   arm whose step costs twice as much trains half as many steps (its schedule spans them).
3. Trains each arm with ``maptr-train --max-steps`` (resumable: run the script again),
   evaluates it on the validation split (``maptr-eval``) and compares every arm with the
   baseline (``maptr-compare``: paired scene-bootstrap intervals), then prints the table.

Every arm trains ``small`` from scratch with the shipped model's recipe (seed 0; warm-up the
same share of its steps). ``--threads 1`` runs each arm on one core, so that two instances
with different ``--arms`` and ``--no-table`` train side by side under the same load; a last
run without ``--no-table`` then prints the table (trained arms are skipped).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = ROOT / ".venv" / "bin"
COMMON = [
    "--config", "small", "--version", "v1.0-synth", "--lr", "2e-3", "--backbone-lr-mult", "1.0",
    "--batch-size", "4", "--workers", "1", "--ckpt-every", "200",
    "--val-split", "", "--seed", "0",
]  # fmt: skip
#: Warm-up as a share of each arm's steps: the shipped model's 300 of 5120.
WARMUP_FRACTION = 300 / 5120
#: Arm name -> the maptr-train switches of its aids.
ARMS: dict[str, list[str]] = {
    "baseline": [],
    "one2many": ["--one2many", "150", "--one2many-k", "3"],
    "decoupled": ["--decoupled-attn"],
    "bev-seg": ["--bev-seg-weight", "1"],
    "pv-seg": ["--pv-seg-weight", "2"],
    "depth": ["--depth-weight", "3"],
    "all": [
        "--one2many", "150", "--one2many-k", "3", "--decoupled-attn",
        "--bev-seg-weight", "1", "--pv-seg-weight", "2", "--depth-weight", "3",
    ],
}  # fmt: skip


def step_costs(
    data: str, arms: list[str], rounds: int = 3, steps: int = 4, threads: int = 0
) -> dict[str, float]:
    """Median seconds per training step of each arm, measured interleaved (round-robin), so
    that the machine's load hits every arm alike; ``threads`` as the runs use (0: torch's
    default)."""
    import torch

    if threads:
        torch.set_num_threads(threads)

    from maptr_ros.data.dataset import collate
    from maptr_ros.model import build_model
    from maptr_ros.model.losses import build_criterion
    from maptr_ros.training.cli import build_parser, config_from_args
    from maptr_ros.training.engine import StepSettings, move_batch, resolve_amp, train_step
    from maptr_ros.training.optim import build_optimizer
    from maptr_ros.training.trainer import build_datasets, resolve_model_config

    device = torch.device("cpu")
    setups = {}
    for arm in arms:
        args = build_parser().parse_args([*COMMON, *ARMS[arm], "--dataroot", data, "--out", "x"])
        cfg, _ = config_from_args(args)
        mcfg = resolve_model_config(cfg, None, None)
        train_set, _ = build_datasets(cfg, mcfg)
        batch = move_batch(collate([train_set[i] for i in range(cfg.batch_size)]), device)
        torch.manual_seed(0)
        model = build_model(mcfg).train()
        criterion = build_criterion(
            mcfg.num_classes,
            mcfg.pc_range,
            one2many_weight=1.0 if mcfg.num_one2many else 0.0,
            one2many_k=cfg.one2many_k,
            dense_weights=cfg.dense_weights,
        )
        optimizer = build_optimizer(model, 1e-4, cfg.weight_decay, 1.0)
        settings = StepSettings(
            1e-4, 100, 0, 1.0, 1e-3, 50.0, 1, resolve_amp("auto", device), device
        )
        setups[arm] = (model, criterion, optimizer, settings, batch)
        train_step(model, criterion, [batch], optimizer, None, settings)  # warm-up
    times: dict[str, list[float]] = {arm: [] for arm in arms}
    for _ in range(rounds):
        for arm, (model, criterion, optimizer, settings, batch) in setups.items():
            for _ in range(steps):
                start = time.perf_counter()
                train_step(model, criterion, [batch], optimizer, None, settings)
                times[arm].append(time.perf_counter() - start)
    return {arm: statistics.median(t) for arm, t in times.items()}


def trained_steps(run: Path) -> int:
    """The optimiser steps in ``run/last.pt`` (0 without one)."""
    from maptr_ros.checkpoint import load_checkpoint

    last = run / "last.pt"
    return int(load_checkpoint(last)["state"]["step"]) if last.exists() else 0


def main(argv: list[str] | None = None) -> int:
    """Run the ablation; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", help="maptr-synth dataset root (with LiDAR for the depth arm)")
    parser.add_argument("runs", type=Path, help="folder of the runs")
    parser.add_argument("--base-steps", type=int, default=1280, help="baseline's steps")
    parser.add_argument("--arms", nargs="+", default=list(ARMS), choices=list(ARMS))
    parser.add_argument(
        "--threads", type=int, default=0,
        help="torch threads per run (0: all cores); 1 lets two arms train side by side",
    )  # fmt: skip
    parser.add_argument("--no-table", action="store_true", help="train and evaluate only")
    args = parser.parse_args(argv)
    # the table compares every arm with the baseline; runs side by side (--no-table) may
    # leave it to another instance
    arms = list(args.arms) if args.no_table else ["baseline", *args.arms]
    arms = list(dict.fromkeys(arms))
    args.runs.mkdir(parents=True, exist_ok=True)
    costs_path = args.runs / "step_costs.json"
    costs = json.loads(costs_path.read_text()) if costs_path.exists() else {}
    if costs.get("threads", 0) != args.threads:
        costs = {}  # measured with another thread count: not comparable
    missing = [a for a in arms if a not in costs]
    if missing:
        print(f"measuring step costs of {', '.join(missing)} ...", flush=True)
        measured = step_costs(args.data, list(ARMS), threads=args.threads)
        costs = {**measured, "threads": args.threads}
        costs_path.write_text(json.dumps(costs, indent=1))
    env = dict(os.environ)
    if args.threads:
        env["OMP_NUM_THREADS"] = str(args.threads)
    budget_s = args.base_steps * costs["baseline"]
    results = []
    for arm in arms:
        out = args.runs / arm
        steps = max(1, round(budget_s / costs[arm]))
        print(f"{arm}: {costs[arm]:.2f} s/step -> {steps} steps", flush=True)
        if not (out / "done").exists():
            resume = ["--resume"] if (out / "last.pt").exists() else []
            warmup = max(10, round(steps * WARMUP_FRACTION))
            cmd = [str(BIN / "maptr-train"), *COMMON, *ARMS[arm], "--dataroot", args.data]
            cmd += ["--warmup-steps", str(warmup)]
            cmd += ["--out", str(out), "--max-steps", str(steps), "--epochs", "1000", *resume]
            subprocess.run(cmd, check=True, env=env)
            reached = trained_steps(out)
            if reached < steps:
                # maptr-train exits 0 when stopped (SIGINT/SIGTERM) after saving: not done
                print(f"{arm}: stopped at step {reached} of {steps}; run again to resume")
                return 1
            (out / "done").touch()
        if not (out / "val.json").exists():
            subprocess.run(
                [
                    str(BIN / "maptr-eval"), "--checkpoint", str(out / "last.pt"),
                    "--dataroot", args.data, "--version", "v1.0-synth", "--split", "val",
                    "--workers", "1", "--json", str(out / "val.json"),
                    "--save-results", str(out / "val_results.json"),
                    "--save-gt", str(args.runs / "val_gt.json"),
                ],
                check=True, env=env,
            )  # fmt: skip
        results.append(f"{arm}={out / 'val_results.json'}")
    if args.no_table:
        return 0
    tables = [f"{a}={args.runs / a / 'val.json'}" for a in arms]
    subprocess.run(
        [str(BIN / "python"), str(ROOT / "scripts" / "eval_table.py"), *tables], check=True
    )
    subprocess.run(
        [
            str(BIN / "maptr-compare"), "--gt", str(args.runs / "val_gt.json"),
            "--dataroot", args.data, "--version", "v1.0-synth",
            "--json", str(args.runs / "compare.json"), "--plot", str(args.runs / "compare.png"),
            *results,
        ],
        check=True,
    )  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
