"""maptr-eval's checkpoint route end to end: tiny dataset, untrained small network, pictures."""

from __future__ import annotations

import json

import pytest
import torch
from nuscenes_tiny import VERSION, write_dataset

from maptr_ros.checkpoint import model_payload, save_checkpoint
from maptr_ros.evaluation import evaluate, load_gt_json, load_results_json
from maptr_ros.evaluation.cli import main
from maptr_ros.model import build_model, get_config


def test_checkpoint_route_evaluates_saves_and_draws(tmp_path, capsys):
    torch.manual_seed(0)
    config = get_config("small")
    ckpt = tmp_path / "small.pt"
    save_checkpoint(ckpt, model_payload(build_model(config), config))
    root = write_dataset(tmp_path / "tiny", num_samples=2)
    out = tmp_path / "out"
    rc = main(
        [
            "--checkpoint", str(ckpt), "--dataroot", str(root), "--version", VERSION,
            "--split", "all", "--device", "cpu", "--workers", "0",
            "--json", str(out / "metrics.json"),
            "--save-results", str(out / "results.json"), "--save-gt", str(out / "gt.json"),
            "--vis-dir", str(out / "vis"), "--vis-samples", "1", "--score-threshold", "0.0",
            "--video", str(out / "scene.mp4"), "--pr-plot", str(out / "pr.png"),
        ]
    )  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["num_samples"] == 2
    preds, gts = load_results_json(out / "results.json"), load_gt_json(out / "gt.json")
    assert len(preds) == len(gts) == 2
    assert sum(map(len, gts.values())) > 0 and sum(map(len, preds.values())) > 0
    # The files give the same table as the run itself.
    assert evaluate(preds, gts).map_pct == pytest.approx(metrics["mAP"], abs=1e-9)
    pictures = sorted(p.name for p in (out / "vis").iterdir())
    assert len(pictures) == 2 and pictures[0].endswith("_bev.png")
    assert pictures[1].endswith("_cameras.jpg")
    assert (out / "scene.mp4").stat().st_size > 1000
    assert (out / "pr.png").stat().st_size > 1000


def test_checkpoint_route_bad_checkpoint_is_one_line(tmp_path, capsys):
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    root = write_dataset(tmp_path / "tiny", num_samples=1)
    rc = main(
        ["--checkpoint", str(tmp_path / "bad.pt"), "--dataroot", str(root), "--version", VERSION]
    )
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("maptr-eval: error:") and "\n" not in err


def test_checkpoint_route_feeds_the_network_its_own_image_size(tmp_path, monkeypatch, capsys):
    """A dataset stored at reduced scale (maptr-synth --image-scale 0.2) is resized to the
    checkpoint's input size, not scaled again relative to the stored files."""
    from maptr_ros.runtime.predictor import Predictor

    torch.manual_seed(0)
    config = get_config("small")
    ckpt = tmp_path / "small.pt"
    save_checkpoint(ckpt, model_payload(build_model(config), config))
    root = write_dataset(tmp_path / "tiny", num_samples=1, image_size=(320, 180))
    seen: list[tuple[int, ...]] = []
    predict_batch = Predictor.predict_batch

    def recording_predict_batch(self, batch, **kwargs):
        seen.append(tuple(batch["images"].shape))
        return predict_batch(self, batch, **kwargs)

    monkeypatch.setattr(Predictor, "predict_batch", recording_predict_batch)
    rc = main(
        [
            "--checkpoint", str(ckpt), "--dataroot", str(root), "--version", VERSION,
            "--split", "all", "--device", "cpu", "--workers", "0",
        ]
    )  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    assert config.image_size == (192, 108)  # not 320 x 180 scaled by 0.12 again
    assert seen == [(1, 6, 3, *config.input_size)]
