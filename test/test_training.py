"""Training: exact resume, DDP equivalence, schedule, sampler, CLI errors."""

from __future__ import annotations

import itertools
import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import cv2
import pytest
import torch
from nuscenes_tiny import VERSION, write_dataset

from maptr_ros.checkpoint import load_checkpoint
from maptr_ros.model import MapTRConfig, build_model
from maptr_ros.training.cli import main
from maptr_ros.training.engine import steps_this_epoch
from maptr_ros.training.metrics import MetricsLog, epoch_history, plot_loss_curve, read_metrics
from maptr_ros.training.optim import lr_factor, param_groups
from maptr_ros.training.sampler import ResumableBatchSampler
from maptr_ros.training.trainer import _StepClock, _StopFlag

# Small camera images keep the small config's steps fast (120x68 pixels after scaling).
IMAGE_SIZE = (800, 450)


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("tiny"), num_samples=2, image_size=IMAGE_SIZE)


@pytest.fixture(autouse=True)
def _image_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("MAPTR_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


def _args(root: Path, out: Path, *extra: str) -> list[str]:
    return [
        "--config", "small", "--dataroot", str(root), "--version", VERSION,
        "--train-split", "all", "--val-split", "", "--out", str(out), "--device", "cpu",
        "--precision", "fp32", "--workers", "0", "--log-every", "1", "--warmup-steps", "2",
        "--lr", "1e-3", "--no-augment", *extra,
    ]  # fmt: skip


def _params(path: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(path)["model"]


def test_resume_two_plus_two_equals_four_steps(tiny_root, tmp_path):
    # batch 1 over 2 samples: 2 steps per epoch, 2 epochs. Dropout stays on (0.1), so the
    # random generator states must come back exactly on resume.
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert main(_args(tiny_root, straight, "--epochs", "2", "--batch-size", "1")) == 0
    assert main(_args(tiny_root, split, "--epochs", "2", "--batch-size", "1",
                      "--stop-after", "2")) == 0  # fmt: skip
    assert load_checkpoint(split / "last.pt")["state"]["step"] == 2
    seconds_at_2 = load_checkpoint(split / "last.pt")["state"]["train_seconds"]
    assert seconds_at_2 > 0.0
    assert main(["--out", str(split), "--resume", "--stop-after", "100"]) == 0
    a, b = _params(straight / "last.pt"), _params(split / "last.pt")
    assert load_checkpoint(split / "last.pt")["state"]["step"] == 4
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=key)
    first = load_checkpoint(straight / "last.pt")
    assert first["config"]["name"] == "small" and first["class_names"][1] == "ped_crossing"
    assert (straight / "metrics.jsonl").is_file() and (straight / "loss_curve.png").is_file()
    # Every logged step says how long it waited for data, within the step's wall time.
    records = [json.loads(line) for line in (straight / "metrics.jsonl").open()]
    steps = [r for r in records if r["kind"] == "train"]
    assert len(steps) == 4
    assert all(0.0 <= r["data_wait_s"] <= r["sec_per_step"] for r in steps)
    # The training clock grows with every step and is what the checkpoint holds; a resumed
    # run continues it.
    hours = [r["train_hours"] for r in steps]
    assert 0.0 < hours[0] < hours[1] < hours[2] < hours[3]
    assert hours[3] * 3600.0 == pytest.approx(first["state"]["train_seconds"])
    resumed = [json.loads(line) for line in (split / "metrics.jsonl").open()]
    later = [r["train_hours"] * 3600.0 for r in resumed if r["step"] > 2]
    assert len(later) == 2 and min(later) > seconds_at_2
    assert load_checkpoint(split / "last.pt")["state"]["train_seconds"] > seconds_at_2
    # Resuming a run of another config is refused with one clear line.
    assert main(["--out", str(split), "--resume", "--config", "nano"]) == 2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ddp_two_processes_equal_one_process_on_the_global_batch(tiny_root, tmp_path):
    # BatchNorm statistics are per process on CPU (SyncBatchNorm needs CUDA), so the
    # backbone's BatchNorm is frozen here, and dropout is off: then the two runs compute
    # the same function of the same global batch of 2.
    common = ("--epochs", "1", "--dropout", "0", "--freeze-bn")
    single, ddp = tmp_path / "single", tmp_path / "ddp"
    assert main(_args(tiny_root, single, *common, "--batch-size", "2")) == 0
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2",
        "--master-addr", "127.0.0.1", "--master-port", str(_free_port()),
        "-m", "maptr_ros.training.cli",
        *_args(tiny_root, ddp, *common, "--batch-size", "1"),
    ]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    _assert_same_first_step(single / "last.pt", ddp / "last.pt")


def test_gradient_accumulation_equals_the_large_batch(tiny_root, tmp_path):
    common = ("--epochs", "1", "--dropout", "0", "--freeze-bn")
    big, accum = tmp_path / "big", tmp_path / "accum"
    assert main(_args(tiny_root, big, *common, "--batch-size", "2")) == 0
    assert main(_args(tiny_root, accum, *common, "--batch-size", "1", "--accum", "2")) == 0
    _assert_same_first_step(big / "last.pt", accum / "last.pt")


def _assert_same_first_step(path_one: Path, path_two: Path) -> None:
    """Two runs after one AdamW step: same gradients, same parameters (to 1e-5)."""
    one, two = load_checkpoint(path_one), load_checkpoint(path_two)
    assert one["state"]["step"] == two["state"]["step"] == 1
    model = build_model(MapTRConfig.from_dict(one["config"]))
    groups = param_groups(model, 1e-3, 0.01)
    names = {id(p): n for n, p in model.named_parameters()}
    index_to_name = [names[id(p)] for g in groups for p in g["params"]]
    checked = nonzero = 0
    for idx, name in enumerate(index_to_name):
        # exp_avg after one AdamW step = (1 - beta1) * gradient: the gradients agree.
        grad_one = one["optimizer"]["state"][idx]["exp_avg"] / 0.1
        grad_two = two["optimizer"]["state"][idx]["exp_avg"] / 0.1
        torch.testing.assert_close(grad_one, grad_two, rtol=1e-4, atol=1e-6, msg=name)
        # Adam's first step is lr * g / (|g| + eps): where g is at rounding-noise level
        # (e.g. attention key biases, whose true gradient is 0) its sign is arbitrary, so
        # the parameters are compared where the gradient is above that level.
        sure = grad_one.abs() > 1e-7
        diff = (one["model"][name] - two["model"][name]).abs()
        if sure.any():
            assert diff[sure].max().item() < 1e-5, name
        assert diff.max().item() <= 2.1e-3, name  # never more than two lr steps apart
        checked += int(sure.sum())
        nonzero += int((grad_one != 0).sum())
    assert checked > 0.99 * nonzero


def test_lr_schedule_warmup_and_cosine():
    assert lr_factor(0, 1000, 500) == pytest.approx(1 / 3, rel=1e-3)
    assert lr_factor(500, 1000, 500) == pytest.approx(0.5005, rel=1e-3)
    assert lr_factor(1000, 1000, 500) == pytest.approx(1e-3)
    values = [lr_factor(s, 1000, 500) for s in range(0, 1001, 50)]
    peak = values.index(max(values))
    assert all(a <= b for a, b in itertools.pairwise(values[: peak + 1]))
    assert all(a >= b for a, b in itertools.pairwise(values[peak:]))


def test_progress_total_stops_where_max_steps_ends_the_schedule():
    # A 5080-batch epoch resumed at step 2081 of a 4400-step schedule has 2319 steps left.
    assert steps_this_epoch(5080 - 2081, 1, 2081, 4400) == 2319
    assert steps_this_epoch(2999, 1, 2081, 10_000) == 2999  # the epoch ends first
    assert steps_this_epoch(100, 4, 0, 1000) == 25  # batches grouped by accumulation
    assert steps_this_epoch(100, 1, 1000, 1000) == 0
    assert steps_this_epoch(None, 1, 0, 1000) is None


def test_sampler_splits_global_batches_and_resumes():
    whole = ResumableBatchSampler(10, 4, seed=3)
    ranks = [ResumableBatchSampler(10, 2, rank=r, world_size=2, seed=3) for r in (0, 1)]
    for s in (whole, *ranks):
        s.set_epoch(5)
    for batch, part0, part1 in zip(whole, *ranks, strict=True):
        assert batch == part0 + part1
    resumed = ResumableBatchSampler(10, 4, seed=3)
    resumed.set_epoch(5, start_batch=1)
    assert list(resumed) == list(whole)[1:]
    other = ResumableBatchSampler(10, 4, seed=3)
    other.set_epoch(6)
    assert list(other) != list(whole)


def test_cli_reports_bad_input_in_one_line(tmp_path, capsys):
    assert main(["--config", "small", "--out", str(tmp_path / "r")]) == 2
    assert main(["--config", "nope", "--dataroot", str(tmp_path), "--out", str(tmp_path)]) == 2
    assert main(["--out", str(tmp_path / "none"), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("maptr-train: error:") for line in err)


def test_extra_train_root_joins_the_training_set(tiny_root, tmp_path, capsys):
    other = write_dataset(tmp_path / "other", num_samples=2, yaw=0.4, image_size=IMAGE_SIZE)
    out = tmp_path / "joined"
    # Batch 2 over 2 + 2 samples: 2 steps in the epoch (1 without the second root).
    argv = _args(tiny_root, out, "--epochs", "1", "--batch-size", "2", "--dropout", "0")
    assert main([*argv, "--extra-train-root", str(other)]) == 0
    ckpt = load_checkpoint(out / "last.pt")
    assert ckpt["state"]["step"] == 2
    assert list(ckpt["train_config"]["extra_train_dataroots"]) == [str(other)]
    # A resumed run rebuilds the joined set from the checkpoint (the schedule is done).
    assert main(["--out", str(out), "--resume"]) == 0
    assert load_checkpoint(out / "last.pt")["state"]["step"] == 2
    missing = tmp_path / "missing"
    argv = _args(tiny_root, tmp_path / "bad", "--extra-train-root", str(missing))
    assert main(argv) == 2
    assert f"dataset root not found: {missing}" in capsys.readouterr().err


def test_init_weights_starts_from_a_checkpoint_and_checks_its_config(
    tiny_root, tmp_path, small_checkpoint, capsys
):
    out = tmp_path / "init"
    argv = _args(tiny_root, out, "--epochs", "1", "--batch-size", "2", "--lr", "1e-12")
    assert main([*argv, "--init-weights", str(small_checkpoint)]) == 0
    # At a negligible lr, one step leaves the weights where they started (BatchNorm
    # statistics aside, which move with every training forward).
    start, after = _params(small_checkpoint), _params(out / "last.pt")
    for key, value in start.items():
        if "running_" not in key and "num_batches" not in key:
            torch.testing.assert_close(after[key], value, atol=1e-6, rtol=0)
    nano = tmp_path / "nano.pt"
    from maptr_ros.checkpoint import model_payload, save_checkpoint
    from maptr_ros.model import build_model, get_config

    save_checkpoint(nano, model_payload(build_model("nano"), get_config("nano")))
    assert main([*_args(tiny_root, tmp_path / "bad"), "--init-weights", str(nano)]) == 2
    assert "network config differs" in capsys.readouterr().err


def test_loss_curve_shows_map_over_training_hours(tmp_path):
    def curve(run: Path, with_val: bool) -> tuple[int, ...]:
        run.mkdir()
        log = MetricsLog(run)
        for step in (10, 20, 30):
            log.write("train", step=step, loss=30.0 / step, loss_cls=1.0, loss_pts=2.0)
        if with_val:
            log.write("val", step=20, train_hours=0.5, mAP=3.0)
            log.write("val", step=30, train_hours=0.75, mAP=5.0)
        return cv2.imread(str(plot_loss_curve(run))).shape

    losses_only = curve(tmp_path / "a", with_val=False)
    with_time_panel = curve(tmp_path / "b", with_val=True)
    assert with_time_panel[0] == losses_only[0]
    assert with_time_panel[1] > 1.5 * losses_only[1]


def test_history_table_counts_stalled_windows_at_the_median(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    log = MetricsLog(run)
    # 10-step windows at 2 s per step, one of them stalled (a stopped process) at 50 s.
    for step, sec in ((10, 2.0), (20, 2.0), (30, 50.0), (40, 2.0)):
        log.write("train", step=step, epoch=0, loss=1.0, sec_per_step=sec)
    log.write("val", step=20, epoch=1, train_hours=40 / 3600, mAP=10.0,
              AP_divider=9.0, AP_ped_crossing=10.0, AP_boundary=11.0)  # fmt: skip
    log.write("val", step=40, epoch=2, train_hours=540 / 3600, mAP=20.0,
              AP_divider=19.0, AP_ped_crossing=20.0, AP_boundary=21.0)  # fmt: skip
    history, median = epoch_history(read_metrics(run / "metrics.jsonl"))
    assert median == 2.0
    assert [e.epoch for e in history] == [1, 2]
    assert history[0].busy_hours == pytest.approx(40 / 3600)
    assert history[1].busy_hours == pytest.approx(80 / 3600)  # the 500 s window counts 20 s
    assert history[1].clock_hours == pytest.approx(540 / 3600)
    assert history[1].class_ap == {"divider": 19.0, "ped_crossing": 20.0, "boundary": 21.0}

    assert main(["--out", str(run), "--history"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].startswith("| epoch | step |") and "boundary" in table[0]
    assert table[3] == "| 2 | 40 | 0.15 | 0.02 | 20.0 | 19.0 | 20.0 | 21.0 |"
    assert main(["--out", str(tmp_path / "none"), "--history"]) == 2
    assert "no metrics.jsonl" in capsys.readouterr().err


@pytest.mark.skipif(not hasattr(signal, "SIGCONT"), reason="POSIX signals")
def test_stop_flag_notes_a_continue_after_a_stop():
    with _StopFlag() as flag:
        assert not flag.take_continued()
        os.kill(os.getpid(), signal.SIGCONT)  # what the shell sends after SIGSTOP or Ctrl-Z
        assert flag.take_continued()
        assert not flag.take_continued()
        assert not flag.requested  # a continue is not a request to stop


def test_step_clock_counts_a_stopped_step_at_the_previous_steps_time():
    clock = _StepClock()
    clock.restart(now=100.0)
    assert clock.lap(was_stopped=False, now=101.5) == 1.5
    assert clock.lap(was_stopped=True, now=161.5) == 1.5  # stopped for a minute in this step
    assert clock.lap(was_stopped=False, now=163.5) == 2.0
    clock.restart(now=200.0)  # validation and saving in between are not counted
    assert clock.lap(was_stopped=False, now=201.0) == 1.0
