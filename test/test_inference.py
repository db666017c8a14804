"""The optimised inference paths against the eager fp32 reference, ONNX export, maptr-bench.

Tolerances (normalised BEV units, where 1.0 spans the 30 m x 60 m map):
- BatchNorm folding and ONNX Runtime compute the same fp32 function: points within 1e-4;
- bf16 autocast rounds every matmul input to 8 bits of mantissa: points within 2e-2 (0.6 m
  at most along y) on random weights, whose logits are far less stable than a trained
  model's; the bench's table prints the same figure for any checkpoint;
- the int8 backbone and neck (calibrated on rendered synthetic frames, checked on frames of
  another synthetic scene) with the rest in fp32: points within 5e-3 (measured 1.8e-3 on
  random weights; logits within 5e-2, measured 1.5e-2); with the rest in bf16, the bf16
  tolerance.
"""

from __future__ import annotations

import contextlib
import json
import shutil
from collections import Counter
from collections.abc import Iterator

import numpy as np
import pytest
import torch
from test_cpu_features import ARM, AVX2, XEON_AMX
from torch.profiler import ProfilerActivity, profile
from torch.utils._python_dispatch import TorchDispatchMode

from maptr_ros.bench.inference import available_paths, benchmark_inputs
from maptr_ros.bench.inference import main as bench_main
from maptr_ros.camera.preprocess import CameraView, camera_set_inputs
from maptr_ros.checkpoint import model_payload, save_checkpoint
from maptr_ros.data.calibration_frames import RENDERED_FRAMES, render_calibration_images
from maptr_ros.export import main as export_main
from maptr_ros.model import build_model, get_config, kernels
from maptr_ros.model.attention import DeformableAttention
from maptr_ros.model.example_inputs import example_inputs
from maptr_ros.model.kernels import pytorch_sampling
from maptr_ros.ros.stats import NodeStats, SetCpuTime
from maptr_ros.runtime.inference import InferenceModel, fold_batchnorm
from maptr_ros.runtime.predictor import Predictor, PredictorError
from maptr_ros.runtime.quantize import int8_available
from maptr_ros.runtime.stage_timer import StageTimer

EXACT_PTS = 1e-4
BF16_PTS = 2e-2
INT8_PTS = 5e-3
INT8_LOGITS = 5e-2

needs_int8 = pytest.mark.skipif(not int8_available(), reason="no oneDNN quantised engine")
needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
needs_compiler = pytest.mark.skipif(
    shutil.which("c++") is None and shutil.which("g++") is None,
    reason="torch.compile (Inductor) needs a C++ compiler",
)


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


@pytest.fixture(scope="module")
def predictor_fp32(small_checkpoint) -> Predictor:
    return Predictor(
        small_checkpoint,
        device="cpu",
        precision="fp32",
        backend="reference",
        calibration_frames=RENDERED_FRAMES,
    )


@pytest.fixture(scope="module")
def calibration(predictor_fp32) -> list[torch.Tensor]:
    """Two rendered synthetic frames as network inputs (the int8 path's calibration)."""
    return predictor_fp32.calibration_frames(2)


@pytest.fixture(scope="module")
def synthetic_inputs(predictor_fp32):
    """Network inputs of a rendered frame of another synthetic scene than the calibration's,
    one camera masked: camera-like images, on which int8 accuracy is stated."""
    config = predictor_fp32.config
    frame = render_calibration_images(config.camera_names, config.input_size[1], 1, seed=5)[0]
    views = {
        name: CameraView(image, np.eye(3), np.eye(4))
        for name, image in zip(config.camera_names, frame, strict=True)
    }
    images, _, _ = camera_set_inputs(
        views, config.camera_names, config.input_size, config.pixel_mean, config.pixel_std
    )
    _, lidar2img, mask = _inputs(config)
    return torch.from_numpy(images)[None], lidar2img, mask


@needs_int8
def test_int8_bf16_features_leave_in_bf16(small_model, calibration, synthetic_inputs):
    """Under int8 + bf16 the quantised features are cast to bf16 once, so that the encoder and
    decoder stay in bf16 between their linears (float32 features would keep both residual
    streams in float32, each linear casting in and out); under int8 + fp32 they stay fp32."""
    images, lidar2img, mask = synthetic_inputs
    runner = InferenceModel(small_model, "int8", "bf16", calibration=calibration)
    features = runner.stages["features"](images, mask)
    assert features.dtype == torch.bfloat16
    assert runner.stages["bev"](features, lidar2img, mask).dtype == torch.bfloat16
    fp32 = InferenceModel(small_model, "int8", "fp32", calibration=calibration)
    assert fp32.stages["features"](images, mask).dtype == torch.float32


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
        pytest.param("int8", "fp32", INT8_PTS, marks=needs_int8),
        pytest.param("int8", "bf16", BF16_PTS, marks=needs_int8),
    ],
)
def test_optimised_paths_match_eager_fp32(
    small_model, calibration, synthetic_inputs, backend, precision, tolerance
):
    images, lidar2img, mask = synthetic_inputs
    with torch.no_grad():
        want_cls, want_pts = small_model(images, lidar2img, mask)
    runner = InferenceModel(small_model, backend, precision, calibration=calibration)
    got_cls, got_pts = runner(images, lidar2img, mask)
    assert got_pts.dtype == torch.float32 and got_pts.shape == want_pts.shape
    assert (got_pts - want_pts).abs().max().item() <= tolerance
    # Stage by stage gives the same as the whole call.
    stages = runner.stages
    features = stages["features"](images, mask)
    assert features.shape[:2] == (1, 6)
    _, pts = stages["decode"](stages["bev"](features, lidar2img, mask))
    torch.testing.assert_close(pts.float(), got_pts, atol=1e-6, rtol=0)
    if tolerance == EXACT_PTS:
        torch.testing.assert_close(got_cls, want_cls, atol=1e-3, rtol=0)
    elif backend == "int8" and precision == "fp32":
        assert (got_cls - want_cls).abs().max().item() <= INT8_LOGITS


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
    stats.record_node_cpu(6.0, 1.5)
    values = stats.snapshot()
    assert values["node_cpu_ms_p50"] == 6.0 and values["node_path_cpu_ms_p99"] == 1.5
    assert values["overhead_ms_p50"] == pytest.approx(3.0)
    assert 4.0 < values["overhead_ms_p99"] <= 5.0
    assert values["queued_ms_p99"] > 40.0


def test_set_cpu_time_gathers_the_image_callbacks_of_each_set():
    from types import SimpleNamespace

    cpu = SetCpuTime(max_pending=4)
    for camera in ("CAM_FRONT", "CAM_BACK"):
        cpu.add_image(camera, 10, 1_000)
        cpu.add_image(camera, 20, 5_000)
    cpu.add_image("CAM_FRONT", 10, 500)  # a second callback for the same image adds up
    frame = SimpleNamespace
    first = SimpleNamespace(
        stamp_ns=10,
        frames=(frame(camera="CAM_FRONT", stamp_ns=10), frame(camera="CAM_BACK", stamp_ns=10)),
    )
    cpu.complete(first, 1_000)  # the CAM_BACK image's callback (1 000 ns) completed it
    assert cpu.take(10) == (2_500, 1_000) and cpu.take(10) == (0, 0)  # taken once
    for stamp in range(30, 40):  # images that never form a set are forgotten oldest first
        cpu.add_image("CAM_FRONT", stamp, 1)
    second = SimpleNamespace(stamp_ns=20, frames=(frame(camera="CAM_BACK", stamp_ns=20),))
    cpu.complete(second, 7)
    assert cpu.take(20) == (0, 7)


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
    predictor = Predictor(small_checkpoint, device="cpu", backend="reference")
    a, b = benchmark_inputs(predictor), benchmark_inputs(predictor)
    assert list(a) == list(predictor.camera_names) == list(b)
    assert all(np.array_equal(a[name].image, b[name].image) for name in a)
    assert a["CAM_FRONT"].image.shape == (900, 1600, 3)


class _CountingTimer(StageTimer):
    """A ``StageTimer`` that knows whether a stage is open."""

    def __init__(self) -> None:
        super().__init__("cpu")
        self.open = 0

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator[None]:
        self.open += 1
        try:
            with super().stage(name):
                yield
        finally:
            self.open -= 1


class _OpsOutsideStages(TorchDispatchMode):
    """Counts the aten operators run while no stage of ``timer`` is open, and inside one."""

    def __init__(self, timer: _CountingTimer) -> None:
        super().__init__()
        self.timer = timer
        self.inside: Counter[str] = Counter()
        self.outside: Counter[str] = Counter()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        counts = self.inside if self.timer.open else self.outside
        counts[func.overloadpacket.__name__] += 1
        return func(*args, **(kwargs or {}))


def test_stages_timed_inside_one_call_add_up_to_the_call(small_checkpoint):
    """The stages of one call cover all of its tensor work (no operator runs between two
    stages) and add up to no more than the call. How much of the call's wall time the glue
    between them takes depends on the machine's load (a stage preempted between two
    timers), so that share is ``maptr-bench``'s figure, not an assertion here."""
    predictor = Predictor(small_checkpoint, device="cpu", precision="fp32", backend="eager")
    views = benchmark_inputs(predictor)
    untimed = predictor.predict(views)
    timer = _CountingTimer()
    with _OpsOutsideStages(timer) as ops:
        timed = predictor.predict(views, timer=timer)
    total = timer.elapsed_ms()
    assert list(timer.ms) == ["preprocess", "backbone+neck", "encoder", "decoder", "postprocess"]
    assert all(ms > 0 for ms in timer.ms.values())
    # Sequential timers inside the call: together never more than the call.
    assert sum(timer.ms.values()) <= total
    assert not ops.outside, dict(ops.outside)  # every operator of the call is in a stage
    assert sum(ops.inside.values()) > 0
    assert [e.class_id for e in timed] == [e.class_id for e in untimed]
    for a, b in zip(timed, untimed, strict=True):
        np.testing.assert_array_equal(a.pts_bev, b.pts_bev)


@needs_int8
def test_predictor_auto_path_follows_the_given_cpu_features(small_checkpoint, synthetic_inputs):
    plain = Predictor(
        small_checkpoint, device="cpu", cpu_features=ARM, calibration_frames=RENDERED_FRAMES
    )
    assert (plain.backend, plain.precision) == ("eager", "fp32")
    assert plain.runner.backend == "eager"
    avx2 = Predictor(
        small_checkpoint, device="cpu", cpu_features=AVX2, calibration_frames=RENDERED_FRAMES
    )
    assert (avx2.runner.backend, avx2.runner.precision) == ("int8", "fp32")
    # 7-bit activations for AVX2's 16-bit sums: within the int8 tolerance of fp32
    int8_pts = avx2.forward(*synthetic_inputs)[1] - plain.forward(*synthetic_inputs)[1]
    assert int8_pts.abs().max().item() <= INT8_PTS
    amx = Predictor(
        small_checkpoint, device="cpu", cpu_features=XEON_AMX, calibration_frames=RENDERED_FRAMES
    )
    assert (amx.backend, amx.precision) == ("int8", "bf16")
    assert amx.runner.backend == "int8" and amx.runner.precision == "bf16"
    want = plain.forward(*synthetic_inputs)[1]
    got = amx.forward(*synthetic_inputs)[1]
    assert (got - want).abs().max().item() <= BF16_PTS
    # An explicit precision is kept: fp32 means the eager fp32 path, whatever the CPU.
    exact = Predictor(
        small_checkpoint,
        device="cpu",
        precision="fp32",
        cpu_features=XEON_AMX,
        calibration_frames=RENDERED_FRAMES,
    )
    assert exact.backend == "eager"
    assert (exact.forward(*synthetic_inputs)[1] - want).abs().max().item() <= EXACT_PTS
    with pytest.raises(PredictorError, match="CPU only"):
        Predictor(
            small_checkpoint, device="cuda", backend="int8", calibration_frames=RENDERED_FRAMES
        )


def test_bench_offers_the_paths_the_cpu_features_allow():
    plain = [p.name for p in available_paths("cpu", AVX2)]
    assert plain[0] == "eager-fp32" and "eager-fp32-opt" in plain
    assert not any("bf16" in name for name in plain)
    amx = [p.name for p in available_paths("cpu", XEON_AMX)]
    assert {"eager-bf16", "compile-bf16"} <= set(amx)
    if int8_available():
        assert "int8-bf16" in amx and "int8-fp32" in plain and "int8-bf16" not in plain


class _OpCounter(TorchDispatchMode):
    """Counts the aten operators a block runs."""

    def __init__(self) -> None:
        super().__init__()
        self.ops: Counter[str] = Counter()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.ops[func.overloadpacket.__name__] += 1
        return func(*args, **(kwargs or {}))


def test_deformable_attention_samples_every_head_in_one_call():
    counts = {}
    for heads in (2, 8):
        torch.manual_seed(0)
        attention = DeformableAttention(64, heads, 4).eval()
        query, value = torch.randn(2, 30, 64), torch.randn(2, 64, 10, 12)
        # The PyTorch sampling (the fused CPU kernel, where built, is one call by design).
        with torch.no_grad(), pytorch_sampling(), _OpCounter() as counter:
            out = attention(query, None, value, torch.rand(2, 30, 2))
        assert out.shape == (2, 30, 64)
        assert counter.ops["grid_sampler"] + counter.ops["grid_sampler_2d"] == 1
        counts[heads] = dict(counter.ops)
    # The same operators, as often, for 2 and 8 heads: no per-head Python work.
    assert counts[2] == counts[8]


def test_decoder_self_attention_runs_a_fused_kernel_in_bf16(small_model):
    """In bf16 the decoder's self-attention never takes the math path of
    ``scaled_dot_product_attention``: the fused kernel of ``maptr_ros.model.kernels`` where it
    runs (built, AVX-512-BF16), else PyTorch's flash kernel."""
    runner = InferenceModel(small_model, "eager", "bf16")
    bev = torch.randn(1, small_model.config.embed_dims, small_model.config.bev_h, 20)

    def operators() -> set[str]:
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            runner.stages["decode"](bev)
        return {event.key for event in prof.key_averages()}

    flash, math = (
        "aten::_scaled_dot_product_flash_attention_for_cpu",
        "aten::_scaled_dot_product_attention_math",
    )
    with pytorch_sampling():
        names = operators()
    assert flash in names and math not in names
    ext = kernels.extension(warn=False)
    names = operators()
    if ext is not None and ext.attention_supported():
        assert not any("scaled_dot_product" in name for name in names)
    else:
        assert flash in names and math not in names


@needs_compiler
@pytest.mark.timeout(900)
def test_compiled_stages_never_recompile(tmp_path):
    """Stage-timed and plain calls, with and without can_bus, one camera masked: after the
    first call every one runs the compiled graphs (a recompile raises)."""
    torch.manual_seed(0)
    config = get_config("small").replace(use_can_bus=True, num_decoder_layers=1)
    model = build_model(config).eval()
    runner = InferenceModel(model, "compile", "fp32")
    images, lidar2img, mask = _inputs(config)
    want = runner(images, lidar2img, torch.ones_like(mask))
    can_bus = torch.zeros(1, 18)
    torch.compiler.set_stance("fail_on_recompile")
    try:
        timer = StageTimer("cpu")
        timed = runner(images, lidar2img, torch.ones_like(mask), None, timer)
        runner(images, lidar2img, mask, can_bus)
        runner(images, lidar2img, mask, None, StageTimer("cpu"))
        # The stages called alone, as a benchmark timing them one by one would.
        features = runner.stages["features"](images, mask)
        bev = runner.stages["bev"](features, lidar2img, mask)
        runner.stages["bev"](features, lidar2img, mask, can_bus)
        runner.stages["decode"](bev)
    finally:
        torch.compiler.set_stance("default")
    assert set(timer.ms) == {"backbone+neck", "encoder", "decoder"}
    torch.testing.assert_close(timed[1], want[1], atol=0, rtol=0)
    with torch.no_grad():
        eager = model(images, lidar2img, torch.ones_like(mask))
    assert (want[1] - eager[1]).abs().max().item() <= EXACT_PTS


@needs_cuda
@pytest.mark.parametrize("precision", ["fp32", "bf16", "fp16"])
def test_cuda_paths_match_eager_fp32(small_model, precision):
    if precision == "bf16" and not torch.cuda.is_bf16_supported():
        pytest.skip("this CUDA device has no bf16")
    images, lidar2img, mask = _inputs(small_model.config)
    with torch.no_grad():
        want = small_model(images, lidar2img, mask)[1]
    runner = InferenceModel(small_model, "eager", precision, device="cuda")
    timer = StageTimer("cuda")
    got = runner(images.cuda(), lidar2img.cuda(), mask.cuda(), None, timer)[1].cpu()
    tolerance = EXACT_PTS if precision == "fp32" else BF16_PTS
    assert (got - want).abs().max().item() <= tolerance
    assert set(timer.ms) == {"backbone+neck", "encoder", "decoder"}
    names = [p.name for p in available_paths("cuda")]
    assert names[0] == "cuda-fp32" and "cuda-fp16" in names


@pytest.mark.timeout(600)
def test_bench_prints_the_machine_and_the_roofline_columns(tmp_path, capsys):
    torch.manual_seed(0)
    config = get_config("small")
    checkpoint = tmp_path / "small.pt"
    save_checkpoint(checkpoint, model_payload(build_model(config), config))
    paths = ["eager-fp32-opt"] + (["int8-fp32"] if int8_available() else [])
    report_path = tmp_path / "bench.json"
    argv = ["--checkpoint", str(checkpoint), "--paths", *paths, "--repeats", "1"]
    argv += ["--warmup", "0", "--peak-budget", "0.01", "--no-node", "--json", str(report_path)]
    assert bench_main(argv) == 0
    out = capsys.readouterr().out
    assert "CPU: " in out and "load average" in out
    assert "machine peaks (GFLOP/s" in out and "conv fp32" in out
    assert "GFLOPs per frame: backbone+neck" in out
    assert "backbone+neck GFLOP/s (% peak)" in out and "% conv-fp32" in out
    report = json.loads(report_path.read_text())
    assert report["cpu"]["model"] and isinstance(report["cpu"]["extensions"], list)
    assert report["peaks_gflops"]["gemm-fp32"] > 0
    assert report["flops"]["backbone+neck"] > report["flops"]["decoder"] > 0
    for path in report["paths"]:
        assert path["error"] is None, path["error"]
        assert path["stages_sum_ms"] <= path["total_ms"]
        assert set(path["rates"]) == {"backbone+neck", "encoder", "decoder"}
        assert path["rates"]["backbone+neck"]["fraction"] > 0
    if int8_available():
        int8 = report["paths"][-1]
        assert int8["backend"] == "int8" and int8["rates"]["backbone+neck"]["peak"] == "conv-int8"
        assert int8["max_abs_pts_diff"] <= BF16_PTS


def test_gkt_taps_are_remembered_for_the_same_rig_only(small_model):
    gkt = small_model.encoder.layers[0].cross_attn
    config = small_model.config
    _, lidar2img, mask = _inputs(config)
    sizes = (config.input_size, config.feature_size)
    with torch.inference_mode():
        first = gkt.remembered_taps(lidar2img, *sizes, mask)
        again = gkt.remembered_taps(lidar2img.clone(), *sizes, mask.clone())
        assert again[0] is first[0] and again[1] is first[1]
        moved = lidar2img.clone()
        moved[0, 0, 0, 3] += 40.0  # another rig: the front camera shifted
        other = gkt.remembered_taps(moved, *sizes, mask)
        fresh = gkt.kernel_taps(moved, *sizes, mask)
        assert torch.equal(other[0], fresh[0]) and torch.equal(other[1], fresh[1])
        assert not torch.equal(other[0], first[0])
        all_cameras = gkt.remembered_taps(moved, *sizes, torch.ones_like(mask))
        assert not torch.equal(all_cameras[1], other[1])
    # With gradients (training) nothing is remembered.
    trained = gkt.remembered_taps(lidar2img, *sizes, mask)
    assert trained[0] is not first[0]
    assert torch.equal(trained[0], first[0])


@needs_int8
def test_int8_calibration_is_cached_per_model_and_read_back_as_data(
    small_checkpoint, tmp_path, monkeypatch
):
    monkeypatch.setenv("MAPTR_ROS_CACHE", str(tmp_path / "cache"))
    first = Predictor(
        small_checkpoint,
        device="cpu",
        precision="fp32",
        backend="int8",
        calibration_frames=RENDERED_FRAMES,
    )
    assert first.int8_calibration.startswith("calibrated on 4 rendered frames")
    [cached] = list((tmp_path / "cache" / "int8").glob("*.pt"))
    assert str(cached) in first.int8_calibration
    stored = torch.load(cached, weights_only=True)  # tensors and a key: data only
    assert set(stored) == {"key", "observers"}

    second = Predictor(
        small_checkpoint,
        device="cpu",
        precision="fp32",
        backend="int8",
        calibration_frames=RENDERED_FRAMES,
    )
    assert second.int8_calibration == f"cached in {cached}"
    images, lidar2img, mask = _inputs(first.config)
    want, got = first.forward(images, lidar2img, mask), second.forward(images, lidar2img, mask)
    for a, b in zip(want, got, strict=True):
        assert torch.equal(a, b)  # the same int8 network, without calibrating again

    # another checkpoint (one changed weight) gets its own entry
    other = tmp_path / "other.pt"
    payload = torch.load(small_checkpoint, weights_only=True)
    key = next(k for k in payload["model"] if k.endswith("conv1.weight"))
    payload["model"][key] = payload["model"][key] * 1.01
    torch.save(payload, other)
    Predictor(
        other, device="cpu", precision="fp32", backend="int8", calibration_frames=RENDERED_FRAMES
    )
    assert len(list((tmp_path / "cache" / "int8").glob("*.pt"))) == 2

    cached.write_bytes(b"damaged")
    damaged = Predictor(
        small_checkpoint,
        device="cpu",
        precision="fp32",
        backend="int8",
        calibration_frames=RENDERED_FRAMES,
    )
    assert damaged.int8_calibration.startswith("calibrated on 4 rendered frames")
    assert f"unreadable cache {cached}" in damaged.int8_calibration
    assert torch.load(cached, weights_only=True)["key"] == stored["key"]  # rewritten


def test_the_delivery_ratio_is_the_node_s_count_over_the_published_images():
    from maptr_ros.bench.inference import delivery_ratios

    published = {"/CAM_FRONT/image_raw": 100, "/CAM_BACK/image_raw/compressed": 50, "/tf": 9}
    diagnostics = {"images_CAM_FRONT": "93", "images_CAM_BACK": "50"}
    assert delivery_ratios(published, diagnostics) == {"CAM_BACK": 1.0, "CAM_FRONT": 0.93}
