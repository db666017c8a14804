"""The run's metrics log (JSON lines) and its loss-curve plot."""

from __future__ import annotations

import json
import statistics
from dataclasses import dataclass, field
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


#: A logging window slower than this many times the run's median step time held a stop or
#: a restart (the trainer's clock of a run from before it skipped stops counts them).
STALL_FACTOR = 3.0


@dataclass
class EpochSummary:
    """One validation of a run: its step, both training clocks (hours) and the APs (%)."""

    epoch: int
    step: int
    clock_hours: float | None  # the trainer's own clock, ``train_hours``
    busy_hours: float | None  # windows slower than STALL_FACTOR x median at the median
    map_pct: float
    class_ap: dict[str, float] = field(default_factory=dict)


def epoch_history(records: list[dict[str, Any]]) -> tuple[list[EpochSummary], float | None]:
    """Per-validation summaries of a run's records, and its median seconds per step."""
    windows = sorted(
        (r["step"], r["sec_per_step"])
        for r in records
        if r.get("kind") == "train" and r.get("sec_per_step") is not None
    )
    median = statistics.median(s for _, s in windows) if windows else None
    busy_at: dict[int, float] = {}
    busy, previous = 0.0, 0
    for step, sec_per_step in windows:
        stalled = median is not None and sec_per_step > STALL_FACTOR * median
        busy += (median if stalled else sec_per_step) * (step - previous)
        previous = step
        busy_at[step] = busy / 3600.0
    history = []
    for r in records:
        if r.get("kind") != "val" or r.get("mAP") is None:
            continue
        history.append(
            EpochSummary(
                epoch=r.get("epoch", 0),
                step=r["step"],
                clock_hours=r.get("train_hours"),
                busy_hours=busy_at.get(r["step"]),
                map_pct=r["mAP"],
                class_ap={k[3:]: v for k, v in r.items() if k.startswith("AP_")},
            )
        )
    return history, median


def format_history(history: list[EpochSummary], median: float | None) -> str:
    """The history as a Markdown table (one row per validation)."""
    classes = list(history[0].class_ap) if history else []
    head = ["epoch", "step", "hours, trainer's clock", "hours, stalls at median", "mAP", *classes]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def hours(value: float | None) -> str:
        return "-" if value is None else f"{value:.2f}"

    for e in history:
        cells = [str(e.epoch), str(e.step), hours(e.clock_hours), hours(e.busy_hours)]
        cells += [f"{e.map_pct:.1f}", *(f"{e.class_ap.get(c, float('nan')):.1f}" for c in classes)]
        lines.append("| " + " | ".join(cells) + " |")
    if median is not None:
        lines.append(
            f"\nmedian {median:.2f} s per step; stalls: logging windows slower than "
            f"{STALL_FACTOR:g} x the median (a stopped process, a restart), counted at the median"
        )
    return "\n".join(lines)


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
