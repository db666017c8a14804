"""The run's metrics log (JSON lines) and its loss-curve plot."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

METRICS_FILE = "metrics.jsonl"
PLOT_FILE = "loss_curve.png"


class MetricsLog:
    """Appends one JSON object per line to ``<run>/metrics.jsonl``.

    Lines carry a ``kind``: ``train`` (step averages of the losses, lr, grad norm) or
    ``val`` (mAP and per-class AP after an epoch); both carry ``train_hours``, the run's
    training wall-clock time so far (``TrainState.train_seconds``).
    """

    def __init__(self, run_dir: str | Path) -> None:
        self.path = Path(run_dir) / METRICS_FILE

    def write(self, kind: str, **values: Any) -> None:
        """Append one record."""
        with self.path.open("a", encoding="utf-8") as f:
            f.write(json.dumps({"kind": kind, **values}) + "\n")

    def truncate_after(self, step: int) -> None:
        """Drop records past ``step`` (a resumed run re-does them)."""
        if not self.path.is_file():
            return
        keep = [r for r in read_metrics(self.path) if r.get("step", 0) <= step]
        with self.path.open("w", encoding="utf-8") as f:
            f.writelines(json.dumps(r) + "\n" for r in keep)


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    """All records of a metrics file (skips a torn last line)."""
    records = []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return records


def plot_loss_curve(run_dir: str | Path) -> Path | None:
    """Draw training loss (log scale) and validation mAP over steps into ``loss_curve.png``,
    and beside it validation mAP over training hours where the log has them."""
    run_dir = Path(run_dir)
    metrics = run_dir / METRICS_FILE
    if not metrics.is_file():
        return None
    records = read_metrics(metrics)
    train = [r for r in records if r.get("kind") == "train"]
    val = [r for r in records if r.get("kind") == "val" and r.get("mAP") is not None]
    if not train:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    timed = [r for r in val if r.get("train_hours") is not None]
    if timed:
        fig, (ax, ax_time) = plt.subplots(1, 2, figsize=(13, 4.5), width_ratios=(8, 5))
        hours, maps = [r["train_hours"] for r in timed], [r["mAP"] for r in timed]
        ax_time.plot(hours, maps, "o-", color="tab:green")
        ax_time.set_xlabel("training wall-clock hours (validation and saving not counted)")
        ax_time.set_ylabel("val mAP (%)")
        ax_time.grid(True, alpha=0.3)
    else:
        fig, ax = plt.subplots(figsize=(8, 4.5))
    steps = [r["step"] for r in train]
    ax.plot(steps, [r["loss"] for r in train], label="total", color="black")
    for key, color in (("loss_cls", "tab:blue"), ("loss_pts", "tab:orange")):
        if key in train[0]:
            ax.plot(steps, [r[key] for r in train], label=key, color=color, lw=0.8)
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("loss (final layer terms unweighted)")
    ax.set_yscale("log")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left")
    if val:
        ax2 = ax.twinx()
        ax2.plot([r["step"] for r in val], [r["mAP"] for r in val], "o-", color="tab:green")
        ax2.set_ylabel("val mAP (%)", color="tab:green")
    fig.tight_layout()
    out = run_dir / PLOT_FILE
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
