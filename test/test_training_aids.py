"""MapTRv2's training aids: one-to-many queries, decoupled self-attention, dense losses."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from maptr_ros.checkpoint import load_checkpoint, model_payload, save_checkpoint
from maptr_ros.model import build_model, get_config
from maptr_ros.model.aux_heads import num_depth_bins
from maptr_ros.model.decoder import DecoderLayer
from maptr_ros.model.example_inputs import example_inputs
from maptr_ros.model.losses import build_criterion, depth_classes
from maptr_ros.model.maptr import DENSE_HEADS_PREFIX
from maptr_ros.runtime.predictor import Predictor
from maptr_ros.training.release import release_payload

AIDS = {"num_one2many": 12, "aux_bev_seg": True, "aux_pv_seg": True, "aux_depth": True}


def _config(**changes):
    # A small network with every aid; no dropout so that outputs are deterministic.
    base = get_config("small").replace(num_queries=6, dropout=0.0, attn_dropout=0.0)
    return base.replace(**changes)


def _batch(config, seed: int = 0) -> dict:
    gen = torch.Generator().manual_seed(seed)
    images, lidar2img = example_inputs(config, 2)
    hf, wf = config.feature_size
    labels = [torch.tensor([0, 2]), torch.tensor([1])]
    pts = [torch.rand(len(lab), 1, 20, 2, generator=gen) for lab in labels]
    return {
        "images": images,
        "lidar2img": lidar2img,
        "camera_mask": torch.ones(2, config.num_cameras, dtype=torch.bool),
        "gt_labels": labels,
        "gt_pts": pts,
        "gt_perm_mask": [torch.ones(len(lab), 1, dtype=torch.bool) for lab in labels],
        "gt_bev_seg": (torch.rand(2, 3, config.bev_h, config.bev_w, generator=gen) > 0.9).byte(),
        "gt_pv_seg": (torch.rand(2, 6, 3, hf, wf, generator=gen) > 0.9).byte(),
        "gt_depth": torch.rand(2, 6, hf, wf, generator=gen) * 40.0,
    }


def _criterion():
    return build_criterion(
        3,
        one2many_weight=1.0,
        one2many_k=3,
        dense_weights={"loss_bev_seg": 1.0, "loss_pv_seg": 2.0, "loss_depth": 3.0},
    )


@pytest.mark.parametrize("self_attn", ["full", "decoupled"])
def test_every_aid_has_a_loss_that_reaches_the_gradients(self_attn: str) -> None:
    torch.manual_seed(0)
    config = _config(dec_self_attn=self_attn, **AIDS)
    model = build_model(config).train()
    batch = _batch(config)
    outputs = model(batch["images"], batch["lidar2img"], batch["camera_mask"], train_outputs=True)
    assert outputs["cls_logits"].shape == (2, 2, 6, 3)
    assert outputs["pts_one2many"].shape == (2, 2, 12, 20, 2)
    assert outputs["depth"].shape == (2, 6, num_depth_bins(), *config.feature_size)
    criterion = _criterion()
    losses = criterion.training_losses(outputs, batch)
    for key in ("loss_cls", "loss_cls_o2m", "loss_pts_o2m_d0", "loss_bev_seg", "loss_pv_seg"):
        assert key in losses and float(losses[key].detach()) > 0
    assert float(losses["loss_depth"].detach()) > 0
    total = criterion.weighted_total(losses)
    # Each aid alone moves its own parameters.
    for key, params in (
        ("loss_cls_o2m", [model.decoder.instance_embedding.weight]),
        (
            "loss_bev_seg",
            [model.dense_heads.bev_seg[0].weight, model.encoder.bev_embedding.weight],
        ),
        ("loss_pv_seg", [model.dense_heads.pv_seg[0].weight, model.backbone.conv1.weight]),
        ("loss_depth", [model.dense_heads.depth[2].weight, model.backbone.conv1.weight]),
    ):
        model.zero_grad()
        losses[key].backward(retain_graph=True)
        for p in params:
            assert p.grad is not None and float(p.grad.abs().sum()) > 0, key
    # The one-to-many loss touches only the one-to-many rows of the instance embedding.
    model.zero_grad()
    losses["loss_cls_o2m"].backward(retain_graph=True)
    grad = model.decoder.instance_embedding.weight.grad
    assert float(grad[:6].abs().sum()) == 0.0 and float(grad[6:].abs().sum()) > 0
    model.zero_grad()
    total.backward()


@pytest.mark.parametrize("self_attn", ["full", "decoupled"])
def test_one2many_queries_never_reach_inference(self_attn: str) -> None:
    torch.manual_seed(0)
    config = _config(dec_self_attn=self_attn, num_one2many=12)
    model = build_model(config).eval()
    batch = _batch(config)
    args = (batch["images"], batch["lidar2img"], batch["camera_mask"])
    with torch.no_grad():
        cls_logits, pts = model(*args)
        train_out = model.forward_train(*args)
        # Changing the one-to-many queries changes nothing the one-to-one ones compute.
        model.decoder.instance_embedding.weight[6:] += 1.0
        cls_again, _ = model(*args)
        train_again = model.forward_train(*args)
    assert cls_logits.shape == (2, 2, 6, 3)
    torch.testing.assert_close(train_out["cls_logits"], cls_logits, atol=1e-5, rtol=0)
    torch.testing.assert_close(train_out["pts"], pts, atol=1e-6, rtol=0)
    torch.testing.assert_close(cls_again, cls_logits, atol=0, rtol=0)
    torch.testing.assert_close(train_again["pts"], pts, atol=1e-6, rtol=0)
    assert float((train_again["pts_one2many"] - train_out["pts_one2many"]).abs().max()) > 0


def test_decoupled_attention_is_across_then_within_instances() -> None:
    torch.manual_seed(0)
    layer = DecoderLayer(16, 32, 2, 2, 2, 0.0, 0.0, "decoupled").eval()
    n, nv = 3, 4
    query, pos = torch.randn(1, n * nv, 16), torch.randn(1, n * nv, 16)
    with torch.no_grad():
        across = layer._across_instances(query, pos, nv, None)
        # Point j of instance i attends to point j of every instance, nothing else.
        for j in range(nv):
            idx = torch.arange(n) * nv + j
            want = layer.self_attn(query[:, idx], pos[:, idx])
            torch.testing.assert_close(across[:, idx], want, atol=1e-6, rtol=0)
        within = layer._within_instances(query, pos, nv)
        for i in range(n):
            idx = torch.arange(nv) + i * nv
            want = layer.intra_attn(query[:, idx], pos[:, idx])
            torch.testing.assert_close(within[:, idx], want, atol=1e-6, rtol=0)


def test_depth_bins() -> None:
    depth = torch.tensor([0.0, 0.5, 1.0, 1.49, 1.5, 34.9, 35.0, 80.0])
    assert depth_classes(depth).tolist() == [-1, -1, 0, 0, 1, 67, -1, -1]


def test_release_drops_the_training_only_parts(tmp_path: Path) -> None:
    torch.manual_seed(0)
    config = _config(**AIDS)
    model = build_model(config)
    path = save_checkpoint(tmp_path / "run.pt", model_payload(model, config))
    released = release_payload(load_checkpoint(path))
    assert released["config"]["num_one2many"] == 0 and not released["config"]["aux_depth"]
    assert not any(k.startswith(DENSE_HEADS_PREFIX) for k in released["model"])
    assert released["model"]["decoder.instance_embedding.weight"].shape[0] == 6
    lean = release_payload(load_checkpoint(path), keep_training_weights=False)
    assert "training_weights" not in lean and lean["model"].keys() == released["model"].keys()
    out = save_checkpoint(tmp_path / "model.pt", released)
    predictor = Predictor(out, device="cpu", precision="fp32")
    batch = _batch(config)
    with torch.no_grad():
        want = model.eval()(batch["images"], batch["lidar2img"], batch["camera_mask"])[1]
    got = predictor.forward(batch["images"], batch["lidar2img"], batch["camera_mask"])[1]
    torch.testing.assert_close(got, want, atol=2e-3, rtol=0)  # fp16 weights


def test_released_model_carries_the_training_weights_on(tmp_path: Path) -> None:
    """--init-weights from a released file restores its dense heads and one-to-many
    queries (kept apart under ``training_weights``) rather than starting them again."""
    from maptr_ros.training.trainer import _load_initial_weights

    torch.manual_seed(0)
    config = _config(**AIDS)
    trained = build_model(config)
    path = save_checkpoint(tmp_path / "run.pt", model_payload(trained, config))
    model_file = save_checkpoint(tmp_path / "model.pt", release_payload(load_checkpoint(path)))
    torch.manual_seed(1)
    target = build_model(config)
    _load_initial_weights(target, config, str(model_file))
    want, got = trained.state_dict(), target.state_dict()
    heads = [k for k in want if k.startswith(DENSE_HEADS_PREFIX)]
    assert heads
    for key in [*heads, "decoder.instance_embedding.weight"]:
        torch.testing.assert_close(got[key], want[key], atol=2e-3, rtol=1e-3)  # fp16 copy


def test_init_weights_into_a_model_with_aids(tmp_path: Path) -> None:
    from maptr_ros.training.trainer import _load_initial_weights

    torch.manual_seed(0)
    plain = _config()
    source = build_model(plain)
    path = save_checkpoint(tmp_path / "plain.pt", model_payload(source, plain))
    target = build_model(_config(**AIDS))
    _load_initial_weights(target, _config(**AIDS), str(path))
    emb = target.decoder.instance_embedding.weight
    torch.testing.assert_close(emb[:6], source.decoder.instance_embedding.weight)
    torch.testing.assert_close(target.backbone.conv1.weight, source.backbone.conv1.weight)


@pytest.mark.parametrize(("native", "dtype"), [(True, torch.bfloat16), (False, None)])
def test_training_precision_follows_the_cpu(monkeypatch, native: bool, dtype) -> None:
    from maptr_ros.runtime import device_policy
    from maptr_ros.training import engine

    monkeypatch.setattr(device_policy, "cpu_supports_bf16", lambda: native)
    assert engine.resolve_amp("auto", torch.device("cpu")).dtype == dtype
    assert engine.resolve_amp("bf16", torch.device("cpu")).dtype == torch.bfloat16
