"""The optimised inference paths against the eager fp32 reference, ONNX export, maptr-bench.

Tolerances (normalised BEV units, where 1.0 spans the 30 m x 60 m map):
- BatchNorm folding and ONNX Runtime compute the same fp32 function: points within 1e-4;
- bf16 autocast rounds every matmul input to 8 bits of mantissa: points within 2e-2 (0.6 m
  at most along y) on random weights, whose logits are far less stable than a trained
  model's; the bench's table prints the same figure for any checkpoint.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from maptr_ros.export import main as export_main
from maptr_ros.inference_bench import main as bench_main
from maptr_ros.model import build_model, get_config
from maptr_ros.model.inference import InferenceModel, fold_batchnorm
from maptr_ros.model.summary import example_inputs
from maptr_ros.predictor import Predictor, PredictorError
from maptr_ros.ros.stats import NodeStats

EXACT_PTS = 1e-4
BF16_PTS = 2e-2


@pytest.fixture(scope="module")
def small_model() -> torch.nn.Module:
    """The small network with non-trivial BatchNorm statistics (folding must use them)."""
    torch.manual_seed(1)
    model = build_model(get_config("small")).eval()
    gen = torch.Generator().manual_seed(2)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            n = m.num_features
            m.running_mean.copy_(torch.rand(n, generator=gen) * 0.4 - 0.2)
            m.running_var.copy_(torch.rand(n, generator=gen) * 1.5 + 0.5)
            m.weight.data.copy_(torch.rand(n, generator=gen) + 0.5)
            m.bias.data.copy_(torch.rand(n, generator=gen) * 0.2 - 0.1)
    return model


def _inputs(config):
    torch.manual_seed(3)
    images, lidar2img = example_inputs(config, 1)
    mask = torch.tensor([[True, True, False, True, True, True]])
    return images, lidar2img, mask


def test_folded_batchnorm_computes_the_same_network(small_model):
    folded = fold_batchnorm(small_model)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in small_model.modules())  # copy
    images, lidar2img, mask = _inputs(small_model.config)
    with torch.no_grad():
        want = small_model(images, lidar2img, mask)
        got = folded(images, lidar2img, mask)
    torch.testing.assert_close(got[1], want[1], atol=EXACT_PTS, rtol=0)
    torch.testing.assert_close(got[0], want[0], atol=1e-3, rtol=0)


@pytest.mark.parametrize(
    ("backend", "precision", "tolerance"),
    [
        ("eager", "fp32", EXACT_PTS),
        ("eager", "bf16", BF16_PTS),
        ("onnxruntime", "fp32", EXACT_PTS),
    ],
)
def test_optimised_paths_match_eager_fp32(small_model, backend, precision, tolerance):
    images, lidar2img, mask = _inputs(small_model.config)
    with torch.no_grad():
        want_cls, want_pts = small_model(images, lidar2img, mask)
    runner = InferenceModel(small_model, backend, precision)
    got_cls, got_pts = runner(images, lidar2img, mask)
    assert got_pts.dtype == torch.float32 and got_pts.shape == want_pts.shape
    assert (got_pts - want_pts).abs().max().item() <= tolerance
    # Stage by stage gives the same as the whole call.
    stages = runner.stages
    features = stages["features"](images, mask)
    assert features.shape[:2] == (1, 6)
    _, pts = stages["decode"](stages["bev"](features, lidar2img, mask))
    torch.testing.assert_close(pts.float(), got_pts, atol=1e-6, rtol=0)
    if precision == "fp32":
        torch.testing.assert_close(got_cls, want_cls, atol=1e-3, rtol=0)


def test_predictor_backends_and_their_errors(small_checkpoint):
    reference = Predictor(small_checkpoint, device="cpu", precision="fp32", backend="reference")
    optimised = Predictor(small_checkpoint, device="cpu", precision="fp32", backend="eager")
    inputs = _inputs(reference.config)
    want = reference.forward(*inputs)[1]
    got = optimised.forward(*inputs)[1]
    assert (got - want).abs().max().item() <= EXACT_PTS
    # No mask means every camera.
    all_in = reference.forward(inputs[0], inputs[1], None)[1]
    assert all_in.shape == want.shape
    with pytest.raises(PredictorError, match="backend must be one of"):
        Predictor(small_checkpoint, device="cpu", backend="tensorrt")
    assert Predictor(small_checkpoint, device="cpu", backend="onnxruntime").precision == "fp32"


def test_maptr_export_writes_an_onnx_model_that_matches(small_checkpoint, tmp_path, capsys):
    out = tmp_path / "small.onnx"
    assert export_main(["--checkpoint", str(small_checkpoint), "--onnx", str(out)]) == 0
    text = capsys.readouterr().out
    assert out.stat().st_size > 1e6
    assert "ok" in text and "MISMATCH" not in text
    assert export_main(["--checkpoint", str(tmp_path / "none.pt"), "--onnx", str(out)]) == 1
    assert "none.pt" in capsys.readouterr().err


def test_node_stats_report_the_overhead():
    stats = NodeStats(["CAM_FRONT"])
    for inference_ms, end_to_end_ms, queued in ((100, 103, 0), (120, 171, 50), (90, 95, 0)):
        stats.record_result(inference_ms, end_to_end_ms, queued)
    values = stats.snapshot()
    assert values["overhead_ms_p50"] == pytest.approx(3.0)
    assert 4.0 < values["overhead_ms_p99"] <= 5.0
    assert values["queued_ms_p99"] > 40.0


@pytest.mark.timeout(600)
def test_maptr_bench_prints_every_stage_and_the_node_overhead(small_checkpoint, tmp_path, capsys):
    report_path = tmp_path / "bench.json"
    argv = ["--checkpoint", str(small_checkpoint), "--paths", "eager-fp32-opt", "--repeats", "2"]
    argv += ["--warmup", "1", "--json", str(report_path)]
    assert bench_main(argv) == 0
    out = capsys.readouterr().out
    assert "backbone+neck" in out and "eager-fp32-opt" in out and "node overhead" in out
    report = json.loads(report_path.read_text())
    names = [p["name"] for p in report["paths"]]
    assert names == ["eager-fp32", "eager-fp32-opt"]
    for path in report["paths"]:
        assert path["error"] is None
        stages = path["stages_ms"]
        assert set(stages) == {"preprocess", "backbone+neck", "encoder", "decoder", "postprocess"}
        assert all(v > 0 for v in stages.values()) and path["total_ms"] > 0
    assert report["paths"][1]["max_abs_pts_diff"] <= EXACT_PTS
    overhead = report["node_overhead"]
    assert overhead is not None and overhead["sets_processed"] > 0
    assert np.isfinite(overhead["overhead_ms_p99"]) and overhead["overhead_ms_p50"] >= 0
    assert bench_main(["--paths", "no-such-path", "--no-node"]) == 2


def test_bench_inputs_are_deterministic(small_checkpoint):
    from maptr_ros.inference_bench import benchmark_inputs

    predictor = Predictor(small_checkpoint, device="cpu", backend="reference")
    a, b = benchmark_inputs(predictor), benchmark_inputs(predictor)
    assert list(a) == list(predictor.camera_names) == list(b)
    assert all(np.array_equal(a[name].image, b[name].image) for name in a)
    assert a["CAM_FRONT"].image.shape == (900, 1600, 3)
