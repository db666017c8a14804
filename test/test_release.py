"""A released model file: weights only, fp16, and it predicts what the checkpoint predicts."""

from __future__ import annotations

import numpy as np
import torch

from maptr_ros.checkpoint import load_checkpoint
from maptr_ros.runtime.predictor import Predictor
from maptr_ros.training.release import main as release_main


def test_release_strips_training_state_and_halves_the_weights(small_checkpoint, tmp_path):
    out = tmp_path / "model.pt"
    assert release_main([str(small_checkpoint), str(out)]) == 0
    released = load_checkpoint(out)
    assert "optimizer" not in released and released["release"]["weights_dtype"] == "float16"
    floats = [v for v in released["model"].values() if v.is_floating_point()]
    assert floats and all(v.dtype == torch.float16 for v in floats)
    assert out.stat().st_size < 0.6 * small_checkpoint.stat().st_size

    inputs = None
    outputs = []
    for path in (small_checkpoint, out):
        predictor = Predictor(path, device="cpu", precision="fp32")
        if inputs is None:
            torch.manual_seed(0)
            from maptr_ros.model.example_inputs import example_inputs

            images, lidar2img = example_inputs(predictor.config, 1)
            inputs = (images, lidar2img, None)
        outputs.append(predictor.forward(*inputs)[1].numpy())
    # fp16 rounds each weight to 11 significant bits; points stay within 5e-3 of the map.
    assert np.abs(outputs[0] - outputs[1]).max() < 5e-3
    assert release_main([str(tmp_path / "missing.pt"), str(out)]) == 1
