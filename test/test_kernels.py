"""The fused CPU kernels (``maptr_ros/model/csrc/sampling.cpp``) against the PyTorch paths they
replace, which are their oracle: random shapes and the edge cases (points outside the map, a
masked camera, batch > 1, empty query sets), fp32 and bf16 values; and the switch between
the two paths, which also holds where the kernels are not built.

Tolerances. fp32 values: within 1e-5 of the PyTorch path (both accumulate in fp32; they
differ in the order of the sums). bf16 values: the kernel reads the same bf16 numbers and
accumulates in fp32 as the PyTorch path does after its cast, so also within 1e-5 of the
PyTorch path on the same bf16 values; against the fp32 result the bf16 rounding of the values
(relative 2^-9) bounds the difference, checked at 1e-2 for values of unit scale. Module
outputs under bf16 autocast go through bf16 projections before and after the sampling, so
there the two paths agree to 2e-2 (deformable attention) and 5e-2 (GKT, whose PyTorch path
also rounds its tap weights to bf16, where the kernel keeps them in fp32).
"""

from __future__ import annotations

import logging

import pytest
import torch
from test_model import MICRO  # a 3x5 feature map per camera, a 20x10 BEV grid

from maptr_ros.model import MapTRConfig, build_model
from maptr_ros.model import kernels as kernels_module
from maptr_ros.model.attention import (
    DeformableAttention,
    TemporalSelfAttention,
    deform_attend,
    multi_head_attention,
    sample,
)
from maptr_ros.model.example_inputs import example_inputs
from maptr_ros.model.kernels import attention_kernel, kernels_for, pytorch_sampling

EXT = kernels_module.extension(warn=False)
needs_kernels = pytest.mark.skipif(
    EXT is None,
    reason=f"fused CPU kernels not built ({kernels_module.unavailable_reason()}); "
    "scripts/setup_env.sh builds them",
)

needs_bf16_attention = pytest.mark.skipif(
    EXT is None or not EXT.attention_supported(),
    reason="the fused bf16 attention needs the built kernels and a CPU with AVX-512-BF16",
)

FP32_TOL = 1e-5


def _pytorch(fn, *args):
    with torch.no_grad(), pytorch_sampling():
        return fn(*args)


def _kernel(fn, *args):
    with torch.no_grad():
        return fn(*args)


def _random_case(seed: int) -> tuple[torch.Tensor, tuple[int, int], torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)

    def pick(*choices: int) -> int:
        return choices[int(torch.randint(len(choices), (1,), generator=gen))]

    b, h, w = pick(1, 2, 3), pick(1, 3, 7, 20), pick(1, 4, 9, 40)
    heads, d, points, q = pick(1, 2, 4, 8), pick(1, 3, 8, 32), pick(1, 4, 8), pick(0, 1, 5, 300)
    value = torch.randn(b, h * w, heads * d, generator=gen)
    # Locations over [-0.3, 1.3] of the map: many points partly or wholly outside it.
    grid = 2.0 * (torch.rand(b, q, heads, points, 2, generator=gen) * 1.6 - 0.3) - 1.0
    weights = torch.rand(b, q, heads, points, generator=gen)
    return value, (h, w), grid, weights


@needs_kernels
@pytest.mark.parametrize("seed", range(12))
def test_deformable_kernel_equals_grid_sample(seed: int) -> None:
    value, shape, grid, weights = _random_case(seed)
    ref = _pytorch(sample, value, shape, grid, weights)
    out = _kernel(sample, value, shape, grid, weights)
    assert out.dtype == torch.float32 and out.shape == ref.shape
    torch.testing.assert_close(out, ref, atol=FP32_TOL, rtol=0)
    value16 = value.bfloat16()
    out16 = _kernel(sample, value16, shape, grid, weights)
    torch.testing.assert_close(
        out16, _pytorch(sample, value16, shape, grid, weights), atol=FP32_TOL, rtol=0
    )
    scale = float(weights.sum(-1).max()) if weights.numel() else 1.0
    torch.testing.assert_close(out16, ref, atol=1e-2 * scale, rtol=0)


@needs_kernels
def test_deformable_kernel_edge_points() -> None:
    """Points exactly on the border, outside the map, far away, NaN weights masked to zero."""
    value = torch.randn(2, 4 * 6, 8)
    coords = torch.tensor([-1.0, 1.0, -1.2, 1.2, 0.999, -0.999, 0.0, 1e6, -1e6, 3.0])
    gx, gy = torch.meshgrid(coords, coords, indexing="ij")
    grid = torch.stack([gx, gy], -1).reshape(1, -1, 1, 1, 2).expand(2, -1, 2, 1, -1).contiguous()
    weights = torch.rand(2, grid.shape[1], 2, 1)
    ref = _pytorch(sample, value, (4, 6), grid, weights)
    torch.testing.assert_close(
        _kernel(sample, value, (4, 6), grid, weights), ref, atol=FP32_TOL, rtol=0
    )
    # Wholly outside: exactly zero.
    far = torch.full((1, 3, 2, 1, 2), 5.0)
    out = _kernel(sample, value[:1], (4, 6), far, torch.ones(1, 3, 2, 1))
    assert torch.equal(out, torch.zeros_like(out))


@needs_kernels
@pytest.mark.parametrize("seed", range(8))
def test_deform_attend_kernel_equals_pytorch(seed: int) -> None:
    """Softmax over runs of points, locations from reference points and offsets in cells,
    samples and sum in one pass: against the same steps in PyTorch."""
    value, shape, grid, _ = _random_case(seed)
    gen = torch.Generator().manual_seed(100 + seed)
    b, q, heads, points, _ = grid.shape
    reference = torch.rand(b, q, 2, generator=gen) * 1.4 - 0.2
    offsets = torch.randn(b, q, heads, points, 2, generator=gen) * 3.0
    logits = torch.randn(b, q, heads, points, generator=gen) * 4.0
    group = points // 2 if points % 2 == 0 and points > 1 else points  # two slots, or one
    scale = group / points
    args = (shape, reference, offsets, logits, group, scale)
    ref = _pytorch(deform_attend, value, *args)
    out = _kernel(deform_attend, value, *args)
    assert out.dtype == torch.float32 and out.shape == ref.shape == (b, q, value.shape[2])
    torch.testing.assert_close(out, ref, atol=FP32_TOL, rtol=0)
    value16, offsets16, logits16 = value.bfloat16(), offsets.bfloat16(), logits.bfloat16()
    args16 = (shape, reference, offsets16, logits16, group, scale)
    out16 = _kernel(deform_attend, value16, *args16)
    ref16 = _pytorch(deform_attend, value16, *args16)
    assert out16.dtype == torch.bfloat16  # written in the values' dtype, rounded once
    scale_v = float(value.abs().max()) if value.numel() else 1.0
    torch.testing.assert_close(out16.float(), ref16.float(), atol=1e-2 * scale_v, rtol=0)


@needs_kernels
def test_deform_attend_rejects_bad_groups() -> None:
    value = torch.randn(1, 12, 8)
    offsets, logits = torch.zeros(1, 2, 2, 4, 2), torch.zeros(1, 2, 2, 4)
    with pytest.raises(RuntimeError, match="groups"):
        EXT.deform_attend(value, 3, 4, torch.zeros(1, 2, 2), offsets, logits, 3, 1.0)


def _attention_inputs(b: int, q: int, c: int, h: int, w: int, seed: int) -> tuple:
    gen = torch.Generator().manual_seed(seed)
    return (
        torch.randn(b, q, c, generator=gen),
        torch.randn(1, q, c, generator=gen),
        torch.rand(b, q, 2, generator=gen) * 1.2 - 0.1,
        torch.randn(b, c, h, w, generator=gen),
    )


@needs_kernels
@pytest.mark.parametrize(("batch", "queries"), [(1, 37), (2, 200), (2, 0)])
def test_decoder_cross_attention_through_the_kernel(batch: int, queries: int) -> None:
    torch.manual_seed(0)
    attn = DeformableAttention(32, num_heads=4, num_points=4).eval()
    torch.nn.init.normal_(attn.sampling_offsets.weight, std=0.5)
    torch.nn.init.normal_(attn.attention_weights.weight, std=0.5)
    query, pos, ref_points, value = _attention_inputs(batch, queries, 32, 9, 13, 1)
    args = (query, pos, value, ref_points)
    torch.testing.assert_close(_kernel(attn, *args), _pytorch(attn, *args), atol=FP32_TOL, rtol=0)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        fast, slow = _kernel(attn, *args), _pytorch(attn, *args)
    torch.testing.assert_close(fast.float(), slow.float(), atol=2e-2, rtol=0)


@needs_kernels
@pytest.mark.parametrize("batch", [1, 2])
def test_temporal_self_attention_through_the_kernel(batch: int) -> None:
    torch.manual_seed(0)
    h, w, c = 10, 7, 32
    attn = TemporalSelfAttention(c, num_heads=4, num_points=4, num_slots=2).eval()
    torch.nn.init.normal_(attn.sampling_offsets.weight, std=0.5)
    torch.nn.init.normal_(attn.attention_weights.weight, std=0.5)
    query, pos, ref_points, _ = _attention_inputs(batch, h * w, c, h, w, 2)
    args = (query, pos, (h, w), ref_points)
    torch.testing.assert_close(_kernel(attn, *args), _pytorch(attn, *args), atol=FP32_TOL, rtol=0)


def _gkt(config: MapTRConfig) -> torch.nn.Module:
    torch.manual_seed(0)
    attn = build_model(config).eval().encoder.layers[0].cross_attn
    torch.nn.init.normal_(attn.attention_weights.weight, std=0.5)
    return attn


@needs_kernels
@pytest.mark.parametrize("sampling", ["reference", "masked"])
@pytest.mark.parametrize("masked_camera", [False, True])
def test_gkt_kernel_equals_the_dense_attention(sampling: str, masked_camera: bool) -> None:
    config = MICRO.replace(gkt_sampling=sampling)
    attn = _gkt(config)
    gen = torch.Generator().manual_seed(3)
    b, cells, c = 2, config.bev_h * config.bev_w, config.embed_dims
    query = torch.randn(b, cells, c, generator=gen)
    query_pos = torch.randn(1, cells, c, generator=gen)
    features = torch.randn(b, 6, c, *config.feature_size, generator=gen)
    _, lidar2img = example_inputs(config, b)
    mask = None
    if masked_camera:
        mask = torch.ones(b, 6, dtype=torch.bool)
        mask[0, 1] = False
        mask[1, :] = False  # no camera at all: the output is the residual plus the bias path
        features[0, 1] = float("nan")  # a masked camera's features are never read
    args = (query, query_pos, features, lidar2img, config.input_size, mask)
    fast = _kernel(attn, *args)
    assert torch.isfinite(fast).all()
    if masked_camera:
        features[0, 1] = 0.0  # the dense matmul multiplies NaN by zero weights: give it zeros
    slow = _pytorch(attn, *args)
    torch.testing.assert_close(fast, slow, atol=FP32_TOL, rtol=0)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        fast16, slow16 = _kernel(attn, *args), _pytorch(attn, *args)
    # The PyTorch path rounds the tap weights to bf16 for its matmul, the kernel keeps them in
    # fp32: the kernel is at least as close to fp32 as the PyTorch path is.
    assert (fast16 - slow).abs().max() <= (slow16 - slow).abs().max() * 1.05 + 1e-3
    torch.testing.assert_close(fast16.float(), slow16.float(), atol=5e-2, rtol=0)


@needs_kernels
def test_gkt_kernels_with_no_cells_and_bad_index() -> None:
    value = torch.randn(2, 30, 8)
    index = torch.zeros(2, 4, 0, 6, 15, dtype=torch.long)
    out = EXT.gkt_weighted(value, index, torch.zeros(index.shape))
    assert out.shape == (2, 0, 8)
    out = EXT.gkt_reference(value, index, torch.zeros(2, 0, 60), torch.zeros(2, 0, 6))
    assert out.shape == (2, 0, 8)
    none_valid = torch.zeros(index.shape, dtype=torch.bool)
    out = EXT.gkt_masked(value, index, none_valid, torch.zeros(2, 0, 60))
    assert out.shape == (2, 0, 8)
    bad = torch.full((1, 4, 1, 1, 1), 30, dtype=torch.long)
    with pytest.raises(RuntimeError, match="outside"):
        EXT.gkt_weighted(value[:1], bad, torch.ones(bad.shape))
    with pytest.raises(RuntimeError, match="outside"):
        EXT.gkt_masked(value[:1], bad, bad >= 0, torch.ones(1, 1, 4))


@needs_kernels
def test_gkt_masked_kernel_softmax_per_camera() -> None:
    """The masked softmax: over each camera's valid taps, the mean over the cameras with any
    valid tap; a camera without one adds nothing; a cell no camera sees is zero."""
    gen = torch.Generator().manual_seed(0)
    value = torch.randn(1, 20, 4, generator=gen)
    index = torch.randint(0, 20, (1, 1, 3, 2, 3), generator=gen)
    # cell 0: one camera sees it, cell 1: two, cell 2: none
    valid = torch.tensor([[[1, 1, 0], [0, 0, 0]], [[1, 0, 1], [0, 1, 1]], [[0, 0, 0], [0, 0, 0]]])
    valid = valid[None, None].bool()
    logits = torch.randn(1, 3, 3, generator=gen)
    out = EXT.gkt_masked(value, index, valid, logits)
    for cell in range(3):
        want = torch.zeros(4)
        cams = [n for n in range(2) if valid[0, 0, cell, n].any()]
        for n in cams:
            keep = valid[0, 0, cell, n]
            w = torch.where(keep, logits[0, cell], torch.tensor(-torch.inf)).softmax(-1)
            want += (w[:, None] * value[0, index[0, 0, cell, n]]).sum(0) / len(cams)
        torch.testing.assert_close(out[0, cell], want, atol=FP32_TOL, rtol=0)


@needs_kernels
def test_whole_network_agrees_through_the_kernels() -> None:
    torch.manual_seed(0)
    model = build_model(MICRO).eval()
    for module in model.modules():
        if hasattr(module, "attention_weights"):
            torch.nn.init.normal_(module.attention_weights.weight, std=0.05)
    images, lidar2img = example_inputs(MICRO, 2)
    fast = _kernel(model, images, lidar2img)
    slow = _pytorch(model, images, lidar2img)
    for a, b in zip(fast, slow, strict=True):
        torch.testing.assert_close(a, b, atol=1e-4, rtol=0)


def _sdpa_fp32(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, heads: int) -> torch.Tensor:
    with pytorch_sampling():
        return multi_head_attention(q.float(), k.float(), v.float(), heads)


@needs_bf16_attention
@pytest.mark.parametrize(
    ("batch", "length", "keys", "channels", "heads", "spread"),
    [
        (1, 300, 300, 256, 4, 1.0),  # nano's head size, more rows than one task
        (2, 37, 53, 64, 2, 1.0),  # batch 2, keys not a multiple of 16, cross-attention shapes
        (1, 1, 1, 128, 1, 1.0),  # one query, one key: the value itself
        (3, 20, 20, 256, 8, 1.0),  # tiny's head size (32)
        (1, 50, 70, 64, 4, 12.0),  # peaked softmax: scores spread over hundreds
        (1, 0, 5, 64, 4, 1.0),  # no queries
    ],
)
def test_fused_attention_equals_scaled_dot_product(
    batch: int, length: int, keys: int, channels: int, heads: int, spread: float
) -> None:
    gen = torch.Generator().manual_seed(length + keys)
    q = (torch.randn(batch, length, channels, generator=gen) * spread).bfloat16()
    k = (torch.randn(batch, keys, channels, generator=gen) * spread).bfloat16()
    v = torch.randn(batch, keys, channels, generator=gen).bfloat16()
    assert attention_kernel(q, k, v, heads) is not None
    fast = _kernel(multi_head_attention, q, k, v, heads)
    slow = _pytorch(multi_head_attention, q, k, v, heads)
    assert fast.dtype == torch.bfloat16 and fast.shape == slow.shape == (batch, length, channels)
    if length == 0:
        return
    exact = _sdpa_fp32(q, k, v, heads)
    scale = float(v.float().abs().max())
    torch.testing.assert_close(fast.float(), slow.float(), atol=1e-2 * scale, rtol=0)
    assert (fast.float() - exact).abs().max() <= (slow.float() - exact).abs().max() * 1.1 + 1e-3
    if keys == 1:  # softmax over one key is 1: the output is the value, exactly
        assert torch.equal(fast, v.expand_as(fast))


@needs_bf16_attention
def test_fused_attention_extreme_scores() -> None:
    """Scores of +-1e4 (one key takes all), equal scores (a plain mean), huge values."""
    q = torch.zeros(1, 4, 32)
    q[0, 0, 0] = 100.0
    k = torch.zeros(1, 40, 32)
    k[0, 7, 0] = 100.0
    k[0, 8, 0] = -100.0
    v = torch.randn(1, 40, 32) * 1e4
    q, k, v = q.bfloat16(), k.bfloat16(), v.bfloat16()
    fast = _kernel(multi_head_attention, q, k, v, 1)
    assert torch.isfinite(fast).all()
    assert torch.equal(fast[0, 0], v[0, 7])  # softmax is one-hot: e^-1e4 is 0
    mean = v.float().mean(1)  # rows 1-3: all scores 0 -> the mean of the values
    torch.testing.assert_close(fast[0, 1:].float(), mean.expand(3, -1), atol=1e-2 * 1e4, rtol=1e-2)


@needs_bf16_attention
def test_decoder_bf16_through_the_fused_attention() -> None:
    torch.manual_seed(0)
    model = build_model(MICRO).eval()
    for module in model.modules():
        if hasattr(module, "attention_weights"):
            torch.nn.init.normal_(module.attention_weights.weight, std=0.05)
    bev = torch.randn(2, MICRO.embed_dims, MICRO.bev_h, MICRO.bev_w)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        fast = _kernel(model.decoder, bev)
        slow = _pytorch(model.decoder, bev)
    exact = _pytorch(model.decoder, bev)
    # Points within the bf16 paths' 2e-2; logits (about -4.6 from the prior) within 2 ulps of
    # bf16 at that scale.
    for a, b, ref, tol in zip(fast, slow, exact, (6.25e-2, 2e-2), strict=True):
        torch.testing.assert_close(a.float(), b.float(), atol=tol, rtol=0)
        torch.testing.assert_close(a.float(), ref.float(), atol=tol, rtol=0)


def test_the_attention_cases_left_to_pytorch() -> None:
    q = torch.zeros(1, 4, 64, dtype=torch.bfloat16)
    assert attention_kernel(q.float(), q.float(), q.float(), 4) is None  # fp32
    assert attention_kernel(q, q, q, 8) is None  # head size 8
    assert attention_kernel(q, q[:, :0], q[:, :0], 4) is None  # no keys
    with pytorch_sampling():
        assert attention_kernel(q, q, q, 4) is None
    # With a mask the module runs scaled_dot_product_attention: same result as without one
    # that allows everything.
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(1, 6, 64, generator=gen).bfloat16()
    allow = torch.ones(6, 6, dtype=torch.bool)
    with torch.no_grad():
        masked = multi_head_attention(x, x, x, 4, allow)
        unmasked = multi_head_attention(x, x, x, 4)
    torch.testing.assert_close(masked.float(), unmasked.float(), atol=2e-2, rtol=0)


def test_the_switch_and_the_cases_the_kernels_leave_to_pytorch(monkeypatch) -> None:
    x = torch.zeros(2, 3)
    with pytorch_sampling():
        assert kernels_for(x) is None
    assert kernels_for(x.requires_grad_()) is None  # training: autograd needs the PyTorch path
    monkeypatch.setenv(kernels_module.ENV_SWITCH, "0")
    assert kernels_for(torch.zeros(2)) is None
    monkeypatch.delenv(kernels_module.ENV_SWITCH)
    assert (kernels_for(torch.zeros(2)) is None) == (EXT is None)


def test_a_missing_extension_is_said_once(monkeypatch, caplog) -> None:
    monkeypatch.setattr(kernels_module, "EXTENSION", "maptr_ros.model._no_such_extension")
    monkeypatch.setattr(
        kernels_module, "_state", {"loaded": False, "module": None, "why": "", "warned": False}
    )
    with caplog.at_level(logging.WARNING, logger=kernels_module.__name__):
        assert kernels_for(torch.zeros(1)) is None
        assert kernels_for(torch.zeros(1)) is None
    warnings = [r for r in caplog.records if "kernels unavailable" in r.getMessage()]
    assert len(warnings) == 1
    assert "_no_such_extension" in kernels_module.unavailable_reason()
    # The network still runs, on the PyTorch path.
    attn = DeformableAttention(16, num_heads=2, num_points=2).eval()
    query, pos, ref_points, value = _attention_inputs(1, 5, 16, 4, 4, 0)
    with torch.no_grad():
        assert attn(query, pos, value, ref_points).shape == (1, 5, 16)
