"""Tests of the MapTR network: shapes, camera masking, GKT against a direct gather, export."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from maptr_ros.camera.nuscenes_rig import (
    CAMERA_NAMES,
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    NUSCENES_CAMERAS,
    NUSCENES_LIDAR,
    T_camera_from_bev,
)
from maptr_ros.camera.preprocess import lidar2img_matrix
from maptr_ros.model import MapTRConfig, build_model, get_config
from maptr_ros.model.backbone import ResNet, load_torchvision_resnet


def nuscenes_lidar2img(image_size: tuple[int, int], batch: int = 1) -> torch.Tensor:
    """``(B, 6, 4, 4)`` projections of the nuScenes rig for images of ``image_size``."""
    mats = [
        lidar2img_matrix(
            NUSCENES_CAMERAS[n].camera_matrix,
            T_camera_from_bev(NUSCENES_CAMERAS[n], NUSCENES_LIDAR),
            (IMAGE_WIDTH, IMAGE_HEIGHT),
            image_size,
        )
        for n in CAMERA_NAMES
    ]
    return torch.tensor(np.stack(mats), dtype=torch.float32)[None].repeat(batch, 1, 1, 1)


def random_inputs(config: MapTRConfig, batch: int = 1, seed: int = 0) -> tuple[torch.Tensor, ...]:
    gen = torch.Generator().manual_seed(seed)
    images = torch.randn(batch, config.num_cameras, 3, *config.input_size, generator=gen)
    return images, nuscenes_lidar2img(config.image_size, batch)


@pytest.fixture(scope="module")
def nano() -> torch.nn.Module:
    torch.manual_seed(0)
    return build_model("nano").eval()


#: The small config shrunk further, so that the tests stay fast: a 3x5 feature map per camera,
#: a 20x10 BEV grid of 64 channels, 10 queries.
MICRO = get_config("small").replace(
    name="micro",
    image_scale=0.1,
    input_size=(96, 160),
    bev_h=20,
    bev_w=10,
    embed_dims=64,
    ffn_dims=128,
    num_queries=10,
)


@pytest.fixture(scope="module")
def micro() -> torch.nn.Module:
    torch.manual_seed(0)
    model = build_model(MICRO).eval()
    # Non-zero GKT and decoder attention weights, so that the tests see their effect.
    for module in model.modules():
        if hasattr(module, "attention_weights"):
            torch.nn.init.normal_(module.attention_weights.weight, std=0.05)
    return model


def test_nano_forward_shapes(nano: torch.nn.Module) -> None:
    images, lidar2img = random_inputs(nano.config)
    assert images.shape == (1, 6, 3, 192, 320)
    with torch.no_grad():
        cls_logits, pts = nano(images, lidar2img)
    assert cls_logits.shape == (2, 1, 100, 3)
    assert pts.shape == (2, 1, 100, 20, 2)
    assert torch.isfinite(cls_logits).all() and torch.isfinite(pts).all()
    assert (pts > 0).all() and (pts < 1).all()
    params = sum(p.numel() for p in nano.parameters())
    print(f"nano parameters: {params}")
    assert params > 1_000_000


def test_masked_camera_image_does_not_matter(micro: torch.nn.Module) -> None:
    images, lidar2img = random_inputs(micro.config)
    mask = torch.tensor([[True, False, True, False, True, False]])
    with torch.no_grad():
        ref = micro(images, lidar2img, mask)
        changed = images.clone()
        changed[:, 1] = 100.0 * torch.randn_like(changed[:, 1])
        changed[:, 3] = float("nan")
        out = micro(changed, lidar2img, mask)
        visible = images.clone()
        visible[:, 0] = torch.randn_like(visible[:, 0])
        out_visible = micro(visible, lidar2img, mask)
    for a, b in zip(ref, out, strict=True):
        assert torch.equal(a, b)
    assert torch.isfinite(ref[0]).all()
    assert not torch.allclose(ref[1], out_visible[1])


def test_camera_subset_runs(micro: torch.nn.Module) -> None:
    images, lidar2img = random_inputs(micro.config)
    with torch.no_grad():
        # Only the front three cameras given, as a shorter camera dimension.
        cls_logits, pts = micro(images[:, :3], lidar2img[:, :3])
        cls_none, _ = micro(images, lidar2img, torch.zeros(1, 6, dtype=torch.bool))
    assert cls_logits.shape == (2, 1, 10, 3)
    assert torch.isfinite(pts).all() and torch.isfinite(cls_none).all()


def gkt_by_gather(
    attn: torch.nn.Module,
    query: torch.Tensor,
    query_pos: torch.Tensor,
    features: torch.Tensor,
    lidar2img: torch.Tensor,
    image_size: tuple[int, int],
    pillar_z: tuple[float, ...],
    xy: torch.Tensor,
) -> torch.Tensor:
    """GKT written directly: a loop over heads and cameras, gathering the kernel taps."""
    b, cells, c = query.shape
    n_cam, _, feat_h, feat_w = features.shape[1:]
    stride = image_size[0] // feat_h  # pixels per feature (16 or 32)
    heads = len(pillar_z)
    logits = attn.attention_weights(query + query_pos).view(b, cells, heads, 15)
    feats = features.flatten(3).transpose(2, 3) + attn.cams_embeds[:n_cam, None]
    value = attn.value_proj(feats + attn.level_embeds)  # (B, N, Hf*Wf, C)
    out = torch.zeros(b, cells, heads, c // heads)
    count = torch.zeros(b, cells, heads, 1)
    dy, dx = torch.meshgrid(torch.arange(-1, 2), torch.arange(-2, 3), indexing="ij")
    dy, dx = dy.flatten(), dx.flatten()
    for h, z in enumerate(pillar_z):
        pts = torch.cat([xy, torch.full((cells, 1), z), torch.ones(cells, 1)], 1).double()
        for cam in range(n_cam):
            p = pts @ lidar2img[:, cam].double().transpose(1, 2)  # (B, cells, 4)
            u, v = p[..., 0] / p[..., 2], p[..., 1] / p[..., 2]
            seen = (p[..., 2] > 1e-5) & (u >= 0) & (u < image_size[1]) & (v >= 0)
            seen &= v < image_size[0]
            fx = (u / stride).floor().clamp(0, feat_w - 1).long()
            fy = (v / stride).floor().clamp(0, feat_h - 1).long()
            tx, ty = fx[..., None] + dx, fy[..., None] + dy
            ok = seen[..., None] & (tx >= 0) & (tx < feat_w) & (ty >= 0) & (ty < feat_h)
            w = logits[:, :, h].masked_fill(~ok, float("-inf")).softmax(-1).nan_to_num(0.0)
            idx = (ty.clamp(0, feat_h - 1) * feat_w + tx.clamp(0, feat_w - 1)).flatten(1)
            v_h = value[:, cam, :, h * (c // heads) : (h + 1) * (c // heads)]
            taps = torch.stack([v_h[i, idx[i]] for i in range(b)]).view(b, cells, 15, -1)
            out[:, :, h] += (w[..., None] * taps).sum(2)
            count[:, :, h] += seen[..., None].float()
    out = (out / count.clamp(min=1)).reshape(b, cells, c)
    return query + attn.output_proj(out)


def test_gkt_matches_direct_gather(micro: torch.nn.Module) -> None:
    config = micro.config
    attn = micro.encoder.layers[0].cross_attn
    gen = torch.Generator().manual_seed(1)
    cells = config.bev_h * config.bev_w
    query = torch.randn(2, cells, config.embed_dims, generator=gen)
    query_pos = torch.randn(1, cells, config.embed_dims, generator=gen)
    feat_h, feat_w = config.feature_size
    features = torch.randn(2, 6, config.embed_dims, feat_h, feat_w, generator=gen)
    lidar2img = nuscenes_lidar2img(config.image_size, 2)
    from maptr_ros.model.bev_encoder import bev_cell_centres

    xy, _ = bev_cell_centres(config.bev_h, config.bev_w, config.pc_range)
    with torch.no_grad():
        fast = attn(query, query_pos, features, lidar2img, config.input_size)
        direct = gkt_by_gather(
            attn, query, query_pos, features, lidar2img, config.input_size, config.pillar_z, xy
        )
    torch.testing.assert_close(fast, direct, atol=1e-4, rtol=1e-4)
    _, valid = attn.kernel_taps(lidar2img, config.input_size, config.feature_size, None)
    # The nuScenes rig sees nearly every cell, each camera only part of them.
    seen = valid.any(-1)  # (B, heads, cells, N)
    assert seen.any(-1).float().mean() > 0.9
    assert (seen.float().mean((0, 1, 2)) < 0.5).all()


def test_bf16_autocast_close_to_fp32(micro: torch.nn.Module) -> None:
    images, lidar2img = random_inputs(micro.config)
    model = micro.to(memory_format=torch.channels_last)
    try:
        with torch.no_grad():
            _, pts32 = model(images, lidar2img)
            with torch.autocast("cpu", dtype=torch.bfloat16):
                cls16, pts16 = model(images, lidar2img)
    finally:
        micro.to(memory_format=torch.contiguous_format)
    assert cls16.dtype == torch.float32 and pts16.dtype == torch.float32
    assert torch.isfinite(cls16).all()
    assert (pts16 - pts32).abs().max() < 0.1


def test_training_mode_backward(micro: torch.nn.Module) -> None:
    images, lidar2img = random_inputs(micro.config)
    model = micro.train()
    try:
        cls_logits, pts = model(images, lidar2img)
        (cls_logits.sum() + pts.sum()).backward()
        grads = {n: p.grad for n, p in model.named_parameters() if p.requires_grad}
        for name in (
            "backbone.conv1.weight",
            "encoder.layers.0.cross_attn.value_proj.weight",
            "encoder.layers.0.cross_attn.cams_embeds",
            "decoder.instance_embedding.weight",
            "decoder.reference_points.weight",
        ):
            assert grads[name] is not None and grads[name].abs().sum() > 0, name
    finally:
        model.zero_grad(set_to_none=True)
        model.eval()


def test_tiny_config_builds_and_decodes() -> None:
    model = build_model("tiny").eval()
    config = model.config
    assert config.backbone_depth == 50 and config.num_decoder_layers == 6
    assert model.backbone.out_channels == 2048
    params = sum(p.numel() for p in model.parameters())
    print(f"tiny parameters: {params}")
    lidar2img = nuscenes_lidar2img(config.image_size)
    index, valid = model.encoder.layers[0].cross_attn.kernel_taps(
        lidar2img, config.input_size, config.feature_size, None
    )
    assert index.shape == (1, 4, 200 * 100, 6, 15)
    assert int(index.max()) < 6 * 15 * 25
    assert valid.any(-1).any(-1).float().mean() > 0.9
    with torch.no_grad():
        cls_logits, pts = model.decoder(torch.randn(1, 256, 200, 100))
    assert cls_logits.shape == (6, 1, 50, 3) and pts.shape == (6, 1, 50, 20, 2)


def test_backbone_torchvision_names() -> None:
    r18 = ResNet(18).state_dict()
    for key in (
        "conv1.weight",
        "bn1.running_mean",
        "layer1.0.conv1.weight",
        "layer1.1.bn2.weight",
        "layer2.0.downsample.0.weight",
        "layer2.0.downsample.1.running_var",
        "layer4.1.conv2.weight",
    ):
        assert key in r18, key
    assert not any(k.startswith("fc.") for k in r18)
    assert r18["layer4.1.conv2.weight"].shape == (512, 512, 3, 3)
    r50 = ResNet(50).state_dict()
    assert r50["layer1.0.conv3.weight"].shape == (256, 64, 1, 1)
    assert r50["layer4.2.conv2.weight"].shape == (512, 512, 3, 3)
    assert r50["layer3.0.downsample.0.weight"].shape == (1024, 512, 1, 1)


def test_load_torchvision_resnet_ignores_fc() -> None:
    source = ResNet(18)
    with torch.no_grad():
        source.layer1[0].conv1.weight.fill_(0.5)
    state = {f"module.{k}": v for k, v in source.state_dict().items()}
    state["module.fc.weight"] = torch.zeros(1000, 512)
    state["module.fc.bias"] = torch.zeros(1000)
    target = ResNet(18)
    missing, unexpected = load_torchvision_resnet(target, state, prefix="module.")
    assert missing == [] and unexpected == []
    assert torch.equal(target.layer1[0].conv1.weight, source.layer1[0].conv1.weight)
    with pytest.raises(ValueError, match="no key"):
        load_torchvision_resnet(target, state)


def test_config_round_trip() -> None:
    for name in ("nano", "tiny", "small"):
        config = get_config(name)
        plain = json.loads(json.dumps(dataclasses.asdict(config)))  # tuples become lists
        assert MapTRConfig(**plain) == config
        assert MapTRConfig.from_dict(plain) == config
    nano = get_config("nano")
    assert (nano.bev_h, nano.bev_w, nano.num_queries, nano.num_points) == (80, 40, 100, 20)
    assert nano.input_size == (192, 320) and nano.backbone_depth == 18
    with pytest.raises(ValueError, match="unknown model config"):
        get_config("huge")
    with pytest.raises(ValueError, match="multiples of 32"):
        MapTRConfig(input_size=(180, 320))


def test_torch_export_follows_inputs(micro: torch.nn.Module) -> None:
    images, lidar2img = random_inputs(micro.config)
    mask = torch.ones(1, 6, dtype=torch.bool)
    with torch.no_grad():
        program = torch.export.export(micro, (images, lidar2img, mask))
        # Other extrinsics and another camera subset than at export time.
        moved = lidar2img.clone()
        moved[..., :3, 3] -= torch.tensor([3.0, 1.0, 0.2])
        mask2 = torch.tensor([[True, True, False, True, False, True]])
        exported = program.module()(images, moved, mask2)
        for a, b in zip(exported, micro(images, moved, mask2), strict=True):
            torch.testing.assert_close(a, b)


def test_summary_counts(capsys: pytest.CaptureFixture[str]) -> None:
    from maptr_ros.bench.flops import count_flops, count_parameters, main

    flops = count_flops(get_config("small"))
    parts = flops["backbone+neck"] + flops["encoder"] + flops["decoder"]
    assert min(flops.values()) > 0
    assert parts == pytest.approx(flops["total"], rel=0.01)
    counts = count_parameters(build_model("small"))
    assert counts["total"] == sum(v for k, v in counts.items() if k != "total")
    main(["--configs", "small", "nano"])
    out = capsys.readouterr().out
    assert "| small | R18 (3 stages) |" in out and "| nano | R18 | 6 x 192 x 320 |" in out


def test_onnx_export_matches_torch(micro: torch.nn.Module, tmp_path: Path) -> None:
    pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    from maptr_ros.model.onnx_export import export_onnx

    path = export_onnx(micro, tmp_path / "small.onnx")
    micro.eval()
    images, lidar2img = random_inputs(micro.config, seed=3)
    lidar2img[..., :3, 3] += torch.tensor([2.0, -1.0, 0.1])  # not the export-time rig
    mask = torch.tensor([[True, False, True, True, False, True]])
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feeds = {"images": images.numpy(), "lidar2img": lidar2img.numpy(), "camera_mask": mask.numpy()}
    outputs = session.run(None, feeds)
    with torch.no_grad():
        expected = micro(images, lidar2img, mask)
    for got, want in zip(outputs, expected, strict=True):
        np.testing.assert_allclose(got, want.numpy(), atol=1e-4)


def test_gkt_geometry_matches_the_rig() -> None:
    config = get_config("nano")
    attn = build_model(config).encoder.layers[0].cross_attn
    lidar2img = nuscenes_lidar2img(config.image_size)
    _, valid = attn.kernel_taps(lidar2img, config.input_size, config.feature_size, None)
    seen = valid.any(-1)[0, 0]  # (cells, N) for the lowest anchor
    from maptr_ros.model.bev_encoder import bev_cell_centres

    xy, _ = bev_cell_centres(config.bev_h, config.bev_w, config.pc_range)
    mean_xy = {name: xy[seen[:, i]].mean(0) for i, name in enumerate(CAMERA_NAMES)}
    assert mean_xy["CAM_FRONT"][1] > 10 and abs(mean_xy["CAM_FRONT"][0]) < 3
    assert mean_xy["CAM_BACK"][1] < -10
    assert mean_xy["CAM_FRONT_LEFT"][0] < -5 and mean_xy["CAM_FRONT_RIGHT"][0] > 5
    assert mean_xy["CAM_BACK_LEFT"][0] < -5 and mean_xy["CAM_BACK_RIGHT"][0] > 5


def test_deformable_attention_samples_the_reference_cell() -> None:
    from maptr_ros.model.attention import DeformableAttention

    attn = DeformableAttention(16, num_heads=2, num_points=4, dropout=0.0).eval()
    with torch.no_grad():
        attn.sampling_offsets.bias.zero_()  # all points on the reference
        attn.value_proj.weight.copy_(torch.eye(16))
        attn.output_proj.weight.copy_(torch.eye(16))
    bev_h, bev_w, row, col = 8, 4, 6, 1
    value = torch.zeros(1, 16, bev_h, bev_w)
    value[0, :, row, col] = 1.0
    ref = torch.tensor([[[(col + 0.5) / bev_w, (row + 0.5) / bev_h], [0.1, 0.1]]])
    with torch.no_grad():
        out = attn(torch.zeros(1, 2, 16), None, value, ref)
    torch.testing.assert_close(out[0, 0], torch.ones(16))
    torch.testing.assert_close(out[0, 1], torch.zeros(16))
