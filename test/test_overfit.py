"""Overfitting two samples: the losses, matcher, schedule and post-processing work together.

The small config (dropout off, no augmentation) trains on the two samples of the tiny
nuScenes-format fixture; the loss must fall by at least 80 % and the predictions must
recover every ground-truth element within a Chamfer distance of 0.5 m.

It trains in fp32 at lr 2e-3. In bf16 the outcome depended on the CPU: with native bf16
matrix units (AMX, Sapphire Rapids) the loss only fell to 3.6 % after 260 steps and a
crossing ended 1.98 m off, while the same run with bf16 emulated reached 0.6 % and 0.25 m.
At lr 4e-3, fp32 was at the edge: 0.2-0.4 % and 0.15-0.21 m on a Sapphire Rapids Xeon (its
AVX-512 kernels, PyTorch's and MKL's AVX2 kernels, seeds 0 and 1), but on a 2-core AMD EPYC
with AVX2 only the loss stopped at 2 % and a crossing was 0.89 m off (a suite failure). At
lr 2e-3 on that EPYC (one thread): seed 0 0.20 % and 0.17 m, seed 1 0.35 % and 0.22 m,
seed 0 with PyTorch's and MKL's vector kernels off (``ATEN_CPU_CAPABILITY=default
MKL_ENABLE_INSTRUCTIONS=SSE4_2``: another trajectory) 0.16 % and 0.16 m. The thresholds (20 %,
0.5 m) leave margins of about 50x and 2.3x there.

It trains on one thread: with two, every kernel waits for the slower thread, and beside
one other CPU-bound process a step took 9 s instead of 0.7-1.0 (past the timeout); one
thread shares its core and slows down by the share it gets, no more.
"""

from __future__ import annotations

import json

import pytest
import torch
from nuscenes_tiny import VERSION, write_dataset
from torch.utils.data import ConcatDataset

from maptr_ros.data.dataset import MapDataset, collate
from maptr_ros.evaluation.chamfer import chamfer_distance
from maptr_ros.geometry import resample_polyline
from maptr_ros.model import get_config
from maptr_ros.runtime.predictor import Predictor
from maptr_ros.training.config import TrainConfig
from maptr_ros.training.trainer import fit

STEPS = 260
MIN_SCORE = 0.3


@pytest.mark.timeout(1800)  # a few minutes on 2 free cores; generous for loaded CI
def test_small_config_overfits_two_samples(tmp_path, monkeypatch):
    monkeypatch.setenv("MAPTR_CACHE", str(tmp_path / "cache"))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        _overfit_two_samples(tmp_path)
    finally:
        torch.set_num_threads(threads)


def _overfit_two_samples(tmp_path) -> None:
    root = write_dataset(tmp_path / "data", num_samples=2, image_size=(800, 450))
    config = get_config("small").replace(dropout=0.0)
    dataset = MapDataset(root, VERSION, image_size=config.image_size, use_cache=True)
    cfg = TrainConfig(
        model="small", dataroot=str(root), out=str(tmp_path / "run"), version=VERSION,
        val_split="", epochs=1, batch_size=2, lr=2e-3, backbone_lr_mult=1.0, warmup_steps=10,
        precision="fp32",  # bf16's outcome depends on the CPU's bf16 units (see above)
        num_workers=0, log_every=5, ckpt_every=0, device="cpu",
    )  # fmt: skip
    run = fit(cfg, train_set=ConcatDataset([dataset] * STEPS), model_config=config)

    records = [json.loads(line) for line in (run / "metrics.jsonl").open()]
    losses = [r["loss"] for r in records if r["kind"] == "train"]
    assert len(losses) == STEPS // 5
    assert losses[-1] <= 0.2 * losses[0], losses

    predictor = Predictor(run / "last.pt", device="cpu", precision="fp32")
    preds = predictor.predict_batch(collate([dataset[0], dataset[1]]))
    for index, elements in enumerate(preds):
        for gt in dataset.ground_truth(index):
            gt_pts = resample_polyline(gt.pts_bev[:, :2], 100)
            distances = [
                chamfer_distance(resample_polyline(p.pts_bev, 100), gt_pts)
                for p in elements
                if p.class_id == gt.class_id and p.score >= MIN_SCORE
            ]
            assert distances and min(distances) < 0.5, (index, gt.label, distances[:3])
