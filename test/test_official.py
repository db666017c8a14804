"""Official MapTR checkpoints: conversion, strict loading, and agreement with the reference
network's own outputs (the fixture in ``../shared/reference-fixtures``)."""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from maptr_ros.can_bus import can_bus_vector
from maptr_ros.convert_official import check, convert, main, run_reference_inputs
from maptr_ros.data.calibration_frames import RENDERED_FRAMES
from maptr_ros.model.config import LEGACY, MapTRConfig, get_config
from maptr_ros.model.official import (
    OfficialCheckpointError,
    detect_config,
    map_official_keys,
    official_key,
    official_to_maptr,
    read_official,
)
from maptr_ros.runtime.predictor import Predictor
from maptr_ros.runtime.quantize import int8_available

REPO = Path(__file__).resolve().parents[1]
#: The shared fixture beside the repository (CI lays ``shared/`` next to the clone).
FIXTURES = Path(
    os.environ.get("MAPTR_REFERENCE_FIXTURES", REPO.parent / "shared" / "reference-fixtures")
)
NANO = "maptr_nano_r18_110e"
OFFICIAL = FIXTURES / f"official_{NANO}_seed0.pth"
INPUTS = FIXTURES / f"inputs_{NANO}_seed0.npz"
OUTPUTS = FIXTURES / f"outputs_{NANO}_seed0.npz"
TINY_MANIFEST = FIXTURES / "manifest_maptr_tiny_r50_24e.json"
#: The bf16 tolerance docs/speed.md states for points (normalised units).
BF16_POINTS = 2e-2
#: and for logits (random weights: 3.5e-2 measured on a Xeon with AMX).
BF16_LOGITS = 0.15

needs_fixture = pytest.mark.skipif(
    not OFFICIAL.is_file(),
    reason=f"reference fixture not found at {FIXTURES} (set MAPTR_REFERENCE_FIXTURES)",
)


@pytest.fixture(scope="module")
def official_state() -> dict[str, torch.Tensor]:
    state, _ = read_official(OFFICIAL)
    return state


@pytest.fixture(scope="module")
def converted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("official") / "nano_official.pt"
    convert(OFFICIAL, out)
    return out


@needs_fixture
def test_converted_nano_reproduces_the_reference(converted: Path) -> None:
    report = check(converted, INPUTS, OUTPUTS)
    print(report.table())
    assert report.config == "nano" and len(report.logits_per_layer) == 2
    assert max(report.logits_per_layer) < 1e-3
    assert max(report.points_per_layer) < 1e-4
    assert report.bev is not None and report.bev < 1e-4
    assert report.topk_agree + report.topk_boundary_swaps == 50
    assert report.passed


@needs_fixture
def test_encoder_sampling_matches_the_reference(official_state: dict) -> None:
    model = official_to_maptr(official_state, get_config("nano"))
    inputs, ref = np.load(INPUTS), np.load(OUTPUTS)
    lidar2img = torch.from_numpy(inputs["lidar2img"]).float()
    uv, visible = model.encoder.layers[0].cross_attn.project(lidar2img, (192, 320))
    # Reference layout (N_cam, B, cells, pillar points, 2); ours (B, points, cells, N_cam, 2).
    ref_uv = torch.from_numpy(ref["reference_points_cam"])[:, 0]
    torch.testing.assert_close(uv[0].permute(2, 1, 0, 3), ref_uv, atol=1e-5, rtol=0)
    assert torch.equal(visible[0].permute(2, 1, 0), torch.from_numpy(ref["bev_mask"])[:, 0])
    with torch.no_grad():
        feats = model.extract_features(torch.from_numpy(inputs["images"]))
    torch.testing.assert_close(feats[0], torch.from_numpy(ref["img_feats"]), atol=1e-4, rtol=0)


@needs_fixture
def test_cli_convert_check_dump_and_json(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "nano.pt"
    assert main([str(OFFICIAL), "--out", str(out)]) == 0
    dump, report = tmp_path / "mine.npz", tmp_path / "report.json"
    args = ["--check", str(out), "--inputs", str(INPUTS), "--reference", str(OUTPUTS)]
    assert main([*args, "--dump", str(dump), "--json", str(report)]) == 0
    printed = capsys.readouterr().out
    assert "PASS" in printed and "top-50" in printed
    with np.load(dump) as mine:
        assert mine["all_cls_scores"].shape == (2, 1, 100, 3)
        assert mine["all_pts_preds"].shape == (2, 1, 100, 20, 2)
    assert json.loads(report.read_text())["passed"] is True
    # A tolerance below what fp32 reaches fails the check: exit 1.
    assert main([*args, "--logits-tolerance", "1e-12"]) == 1
    assert "FAIL" in capsys.readouterr().out


@needs_fixture
def test_converted_checkpoint_runs_through_the_predictor_in_bf16(converted: Path) -> None:
    predictor = Predictor(converted, device="cpu", precision="bf16")
    assert predictor.uses_can_bus and predictor.config.name == "nano"
    assert predictor.model_id.startswith("nano-official-")
    assert predictor.origin is not None and predictor.origin["official"] == NANO
    pts, point_error, logit_error = _run_fixture(predictor)
    print(f"bf16 Predictor vs reference: points {point_error:.2e}, logits {logit_error:.2e}")
    assert point_error < BF16_POINTS
    assert logit_error < BF16_LOGITS
    # The ego motion reaches the network: another heading gives other outputs.
    pts_turned, _, _ = _run_fixture(predictor, can_bus_vector(np.diag([-1.0, -1.0, 1.0, 1.0])))
    assert float((pts_turned - pts).abs().max()) > 1e-3


#: The int8 backbone + neck (calibrated on synthetic frames) with fp32 encoder and decoder,
#: against the reference: points (measured 1.3e-4 on a Xeon with AMX) and logits (9.7e-4).
INT8_POINTS = 2e-3
INT8_LOGITS = 2e-2


@needs_fixture
@pytest.mark.skipif(not int8_available(), reason="no oneDNN quantised engine")
@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_converted_checkpoint_agrees_through_the_int8_path(converted: Path, precision: str):
    predictor = Predictor(
        converted,
        device="cpu",
        precision=precision,
        backend="int8",
        calibration_frames=RENDERED_FRAMES,
    )
    assert predictor.runner.backend == "int8"
    _, point_error, logit_error = _run_fixture(predictor)
    print(f"int8 + {precision} vs reference: points {point_error:.2e}, logits {logit_error:.2e}")
    fp32 = precision == "fp32"
    assert point_error < (INT8_POINTS if fp32 else BF16_POINTS)
    assert logit_error < (INT8_LOGITS if fp32 else BF16_LOGITS)


def _run_fixture(predictor: Predictor, can_bus: np.ndarray | None = None):
    """Points of the fixture's inputs through ``predictor`` (the fixture's can_bus unless
    given), and their and the logits' max |difference| from the reference outputs."""
    inputs, ref = np.load(INPUTS), np.load(OUTPUTS)
    images = torch.from_numpy(inputs["images"])
    lidar2img = torch.from_numpy(inputs["lidar2img"]).float()
    motion = torch.from_numpy(inputs["can_bus"] if can_bus is None else can_bus).float()[None]
    cls_logits, pts = predictor.forward(images, lidar2img, None, motion)
    point_error = float((pts - torch.from_numpy(ref["all_pts_preds"])).abs().max())
    logit_error = float((cls_logits - torch.from_numpy(ref["all_cls_scores"])).abs().max())
    return pts, point_error, logit_error


@needs_fixture
def test_checkpoint_with_a_renamed_or_reshaped_tensor_is_named(official_state: dict) -> None:
    renamed = dict(official_state)
    key = "pts_bbox_head.transformer.decoder.layers.1.attentions.1.value_proj.weight"
    renamed[key.replace("value_proj", "value_projection")] = renamed.pop(key)
    with pytest.raises(OfficialCheckpointError) as err:
        official_to_maptr(renamed, get_config("nano"))
    message = str(err.value)
    assert f"missing keys: {key}" in message
    assert "value_projection" in message and "unexpected keys" in message

    reshaped = dict(official_state)
    key = "pts_bbox_head.cls_branches.0.6.weight"
    reshaped[key] = torch.zeros(4, 256)
    with pytest.raises(OfficialCheckpointError, match=rf"wrong shape: {key} is \(4, 256\)"):
        official_to_maptr(reshaped, get_config("nano"))

    in_proj = dict(official_state)
    key = "pts_bbox_head.transformer.decoder.layers.0.attentions.0.attn.in_proj_weight"
    in_proj[key] = torch.zeros(700, 256)
    with pytest.raises(OfficialCheckpointError, match=rf"{key} is \(700, 256\).*\(768, 256\)"):
        official_to_maptr(in_proj, get_config("nano"))


@needs_fixture
def test_forcing_the_wrong_config_fails_clearly(tmp_path: Path) -> None:
    with pytest.raises(OfficialCheckpointError, match="does not fit MapTR-tiny"):
        convert(OFFICIAL, tmp_path / "x.pt", config="tiny")
    assert main([str(OFFICIAL), "--out", str(tmp_path / "y.pt"), "--config", "huge"]) == 2


def _evil() -> None:  # pragma: no cover - must never run
    raise AssertionError("pickled code was executed")


class _PickledObject:
    """Stands for a library object in mmcv's metadata; its reduce names a function."""

    def __reduce__(self):
        return (_evil, ())


def test_reads_metadata_and_optimizer_without_running_pickled_code(tmp_path: Path) -> None:
    from maptr_ros.model.maptr import MapTR

    torch.manual_seed(0)
    model = MapTR(get_config("nano")).eval()
    state = _official_state_from(get_config("nano"), model)
    meta = {
        "config": "model = dict(type='MapTR')",
        "CLASSES": ("divider", "ped_crossing", "boundary"),
        "epoch": 110,
        "mmcv_version": "1.4.0",
        "best_score": np.float64(0.463),
        "hook": _PickledObject(),
    }
    optimizer = {"state": {0: {"exp_avg": torch.zeros(3)}}, "param_groups": [{"lr": 1e-4}]}
    path = tmp_path / "released.pth"
    torch.save({"meta": meta, "state_dict": state, "optimizer": optimizer}, path)
    with pytest.raises(pickle.UnpicklingError):  # plain weights-only loading refuses it
        torch.load(path, weights_only=True)
    tensors, read_meta = read_official(path)
    assert set(tensors) == set(state) and read_meta["epoch"] == 110
    assert "placeholder" in repr(read_meta["hook"])
    out = tmp_path / "ours.pt"
    origin = convert(path, out)
    assert origin["official"] == NANO and origin["epoch"] == 110
    predictor = Predictor(out, device="cpu", precision="fp32")
    for name, tensor in model.state_dict().items():
        torch.testing.assert_close(predictor.model.state_dict()[name], tensor, rtol=0, atol=0)


def test_not_a_checkpoint_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(OfficialCheckpointError, match="cannot read"):
        read_official(bad)
    assert main([str(bad), "--out", str(tmp_path / "x.pt")]) == 2
    with pytest.raises(OfficialCheckpointError, match="not a MapTR checkpoint"):
        detect_config({"weight": torch.zeros(1)})


def _official_state_from(config: MapTRConfig, model: torch.nn.Module | None = None) -> dict:
    """A state dict in the official layout holding ``model``'s weights (random if None): the
    inverse of the conversion, with the three in-projection parts stacked again."""
    from maptr_ros.model.maptr import MapTR

    torch.manual_seed(0)
    model = model or MapTR(config)
    state: dict[str, torch.Tensor] = {"pts_bbox_head.code_weights": torch.ones(4)}
    parts: dict[str, list[torch.Tensor]] = {}
    for name, tensor in model.state_dict().items():
        key = official_key(name)
        if "in_proj_" in key:
            parts.setdefault(key, []).append(tensor)
        elif key.endswith("transformer.level_embeds"):
            state[key] = torch.cat([tensor, torch.randn(3, tensor.shape[1])])
        else:
            state[key] = tensor
    for key, (q, k, v) in parts.items():
        state[key] = torch.cat([q, k, v])
    return state


@pytest.mark.skipif(not TINY_MANIFEST.is_file(), reason=f"tiny manifest not found in {FIXTURES}")
def test_tiny_checkpoint_in_the_official_layout_converts_and_loads(tmp_path: Path) -> None:
    manifest = json.loads(TINY_MANIFEST.read_text())
    assert len(manifest) == 590
    gen = torch.Generator().manual_seed(0)
    state = {}
    for entry in manifest:
        dtype = getattr(torch, entry["dtype"])
        if dtype.is_floating_point:
            state[entry["key"]] = torch.randn(entry["shape"], generator=gen, dtype=dtype)
        else:
            state[entry["key"]] = torch.zeros(entry["shape"], dtype=dtype)
    assert detect_config(state) == "maptr_tiny_r50_24e"
    mapped, unmapped = map_official_keys(state)
    assert unmapped == []
    path = tmp_path / "tiny_official.pth"
    torch.save({"meta": {"epoch": 24}, "state_dict": state}, path)
    out = tmp_path / "tiny.pt"
    assert main([str(path), "--out", str(out)]) == 0
    predictor = Predictor(out, device="cpu", precision="fp32")
    assert predictor.config.name == "tiny" and predictor.config.dec_sa_heads == 8
    loaded = predictor.model.state_dict()
    params = sum(p.numel() for p in predictor.model.parameters())
    # 36,193,568 official parameters less the unused code weights (4) and level rows (3 x 256).
    assert params == 36_193_568 - 4 - 3 * 256
    # Every tensor arrives where it belongs: the decoder's in-projection split in three.
    in_proj = state["pts_bbox_head.transformer.decoder.layers.5.attentions.0.attn.in_proj_weight"]
    torch.testing.assert_close(loaded["decoder.layers.5.self_attn.v_proj.weight"], in_proj[512:])
    for our_key, tensor in mapped.items():
        torch.testing.assert_close(loaded[our_key], tensor, rtol=0, atol=0)


def test_nano_round_trip_through_the_official_layout() -> None:
    config = get_config("nano")
    state = _official_state_from(config)
    model = official_to_maptr(state, config)
    assert set(model.state_dict()) == set(map_official_keys(state)[0])


def test_configs_written_before_the_reference_fields_keep_their_network() -> None:
    old = {k: v for k, v in get_config("small").__dict__.items() if k not in LEGACY}
    config = MapTRConfig.from_dict(old)
    assert config == get_config("small")
    assert not config.use_can_bus and config.gkt_sampling == "masked"
    nano = get_config("nano")
    assert nano.use_can_bus and nano.bev_self_attn == "temporal"


@needs_fixture
def test_outputs_ignore_can_bus_for_models_without_it(small_checkpoint: Path) -> None:
    predictor = Predictor(small_checkpoint, device="cpu", precision="fp32")
    assert not predictor.uses_can_bus
    images = torch.zeros(1, 6, 3, *predictor.config.input_size)
    inputs = {"images": images.numpy(), "lidar2img": np.load(INPUTS)["lidar2img"]}
    out = run_reference_inputs(predictor.model, {**inputs, "can_bus": np.ones(18)})
    again = run_reference_inputs(predictor.model, inputs)
    np.testing.assert_array_equal(out["all_pts_preds"], again["all_pts_preds"])
