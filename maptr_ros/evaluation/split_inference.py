"""Predictions of a checkpoint over a dataset split, with the split's ground truth: the
``--checkpoint`` route of ``maptr-eval``.

The only part of the evaluation that needs torch (the ``Predictor`` and the PyTorch
dataset); ``maptr-eval --pred --gt`` never imports it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from torch.utils.data import DataLoader, Subset
from tqdm import tqdm

from maptr_ros.checkpoint import CheckpointError
from maptr_ros.data.calibration_frames import RENDERED_FRAMES
from maptr_ros.data.dataset import MapDataset, collate
from maptr_ros.data.nuscenes import DatasetError
from maptr_ros.data.sample_record import SampleRecord
from maptr_ros.elements import MapElement
from maptr_ros.evaluation.evaluator import EvalError
from maptr_ros.runtime.predictor import Predictor, PredictorError


@dataclass(frozen=True)
class SplitPredictions:
    """What a checkpoint predicts on a split, next to the split's ground truth.

    Attributes:
        preds: predicted elements by sample token, in dataset order.
        gts: ground-truth elements by sample token, in dataset order.
        records: the evaluated samples, in dataset order.
    """

    preds: dict[str, list[MapElement]]
    gts: dict[str, list[MapElement]]
    records: list[SampleRecord]


@dataclass(frozen=True)
class InferenceSettings:
    """How the checkpoint runs: ``Predictor`` settings and the data loading.

    ``limit``: only the first N samples; ``scenes``: only the samples of the first N scenes
    (in the dataset's order); both: the first ``limit`` of those.
    """

    device: str = "auto"
    precision: str = "fp32"
    backend: str = "reference"
    batch_size: int = 1
    workers: int = 2
    limit: int | None = None
    score_threshold: float = 0.0
    scenes: int | None = None


def predict_split(
    checkpoint: Path,
    dataroot: Path,
    version: str,
    split: str,
    settings: InferenceSettings,
) -> SplitPredictions:
    """Run a checkpoint over a split's key frames (the first ``settings.limit`` of them).

    Raises:
        EvalError: the checkpoint or the dataset cannot be used (the reason in one line).
    """
    try:
        return _predict_split(checkpoint, dataroot, version, split, settings)
    except (DatasetError, CheckpointError, PredictorError) as err:
        raise EvalError(str(err)) from None


def _predict_split(
    checkpoint: Path, dataroot: Path, version: str, split: str, settings: InferenceSettings
) -> SplitPredictions:
    predictor = Predictor(
        checkpoint,
        device=settings.device,
        precision=settings.precision,
        backend=settings.backend,
        calibration_frames=RENDERED_FRAMES,
    )
    dataset = MapDataset.for_network(
        dataroot, version, split, predictor.config, train=False, verbose=True
    )
    indices = list(range(len(dataset)))
    if settings.scenes is not None:
        names = list(dict.fromkeys(r.scene_name for r in dataset.records))[: settings.scenes]
        indices = [i for i in indices if dataset.records[i].scene_name in set(names)]
    if settings.limit is not None:
        indices = indices[: settings.limit]
    loader = DataLoader(
        Subset(dataset, indices),
        batch_size=settings.batch_size,
        num_workers=settings.workers,
        collate_fn=collate,
    )
    preds: dict[str, list[MapElement]] = {}
    gts: dict[str, list[MapElement]] = {}
    with torch.inference_mode():
        for batch in tqdm(loader, desc="inference", unit="batch"):
            out = predictor.predict_batch(batch, score_threshold=settings.score_threshold)
            for token, elements, gt in zip(
                batch["sample_token"], out, batch["gt_elements"], strict=True
            ):
                preds[token] = list(elements)
                gts[token] = list(gt)
    return SplitPredictions(preds, gts, [dataset.records[i] for i in indices])
