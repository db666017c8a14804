"""Official MapTR checkpoints (hustvl/MapTR): read them safely, map them onto ``MapTR``.

An official checkpoint is ``{'meta': {...}, 'state_dict': {...}}`` (plus ``optimizer`` for
training snapshots), with detector-level keys (``img_backbone.*``, ``img_neck.*``,
``pts_bbox_head.*``). ``read_official`` loads it with ``torch.load(weights_only=True)``;
anything in it that is not a tensor or a plain container (mmcv's metadata may hold numpy
scalars or library objects) is replaced by an inert ``Placeholder``: no pickled code runs.

``official_to_maptr`` maps every tensor to this package's names (``KEY_RULES``), checks the
result against the network of the detected config (``detect_config``) and raises
``OfficialCheckpointError`` naming every missing, unexpected or misshapen key.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch

from maptr_ros.checkpoint import CheckpointError, load_weights_only, unreadable_reason
from maptr_ros.model.config import NANO, TINY, MapTRConfig
from maptr_ros.model.maptr import MapTR

#: Supported official checkpoints: the reference's config name -> our config.
OFFICIAL_CONFIGS: dict[str, MapTRConfig] = {
    "maptr_nano_r18_110e": NANO,
    "maptr_tiny_r50_24e": TINY,
}
#: Official keys that carry no weights of the network (the loss's code weights).
IGNORED_KEYS: tuple[str, ...] = ("pts_bbox_head.code_weights",)


class OfficialCheckpointError(CheckpointError, ValueError):
    """An official checkpoint that cannot be read or does not fit the network."""


class Placeholder:
    """Stands in for any non-tensor object of a checkpoint's metadata; records its class name
    and ignores its arguments and state."""

    qualified_name = "?"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        pass

    def __setstate__(self, state: Any) -> None:
        pass

    def __repr__(self) -> str:
        return f"<placeholder for {self.qualified_name}>"


def _placeholder_for(qualified_name: str) -> type:
    module, _, name = qualified_name.rpartition(".")
    return type(name, (Placeholder,), {"__module__": module, "qualified_name": qualified_name})


def read_official(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """``(state_dict, meta)`` of an official checkpoint, loaded without executing pickled code.

    Accepts ``{'state_dict': ..., 'meta': ...}`` (with or without ``optimizer``) and a bare
    state dict; strips a ``module.`` prefix (DataParallel). Raises OfficialCheckpointError.
    """
    path = Path(path)
    if not path.is_file():
        msg = f"official checkpoint not found: {path}"
        raise OfficialCheckpointError(msg)
    try:
        unsafe = torch.serialization.get_unsafe_globals_in_checkpoint(str(path))
        stand_ins = [_placeholder_for(name) for name in unsafe]
        with torch.serialization.safe_globals(stand_ins):
            obj = load_weights_only(path)
    except Exception as exc:  # truncated or foreign files raise many types
        msg = f"cannot read {path}: not a PyTorch checkpoint ({unreadable_reason(path, exc)})"
        raise OfficialCheckpointError(msg) from None
    if not isinstance(obj, Mapping):
        msg = f"{path} holds a {type(obj).__name__}, expected a dict"
        raise OfficialCheckpointError(msg)
    state = obj.get("state_dict", obj)
    meta = obj.get("meta", {}) if "state_dict" in obj else {}
    if not isinstance(state, Mapping):
        msg = f"{path}: 'state_dict' is a {type(state).__name__}, expected a dict"
        raise OfficialCheckpointError(msg)
    tensors = {}
    for key, value in state.items():
        if isinstance(value, torch.Tensor):
            tensors[key.removeprefix("module.")] = value
    if not tensors:
        msg = f"{path} holds no tensors: not a model checkpoint"
        raise OfficialCheckpointError(msg)
    return tensors, dict(meta) if isinstance(meta, Mapping) else {}


def detect_config(state: Mapping[str, torch.Tensor]) -> str:
    """The official config name (``OFFICIAL_CONFIGS``) of a state dict, from its tensors."""
    bev = state.get("pts_bbox_head.bev_embedding.weight")
    lateral = state.get("img_neck.lateral_convs.0.conv.weight")
    if bev is None or lateral is None:
        msg = (
            "not a MapTR checkpoint: no pts_bbox_head.bev_embedding.weight or "
            "img_neck.lateral_convs.0.conv.weight"
        )
        raise OfficialCheckpointError(msg)
    for name, config in OFFICIAL_CONFIGS.items():
        backbone_channels = 2048 if config.backbone_depth == 50 else 512
        if bev.shape[0] == config.bev_h * config.bev_w and lateral.shape[1] == backbone_channels:
            return name
    msg = (
        f"unsupported MapTR checkpoint: BEV grid of {bev.shape[0]} cells with a "
        f"{lateral.shape[1]}-channel backbone matches none of {', '.join(OFFICIAL_CONFIGS)}"
        " (pass --config to force one)"
    )
    raise OfficialCheckpointError(msg)


def _in_proj_part(part: int) -> Callable[[torch.Tensor], torch.Tensor]:
    """Rows of one of q, k, v in ``nn.MultiheadAttention``'s stacked in-projection."""

    def take(t: torch.Tensor) -> torch.Tensor:
        return t.chunk(3, dim=0)[part]

    return take


def _first_row(t: torch.Tensor) -> torch.Tensor:
    # level_embeds is (4, C) for four feature levels; MapTR uses one level.
    return t[:1]


_ENC = "pts_bbox_head.transformer.encoder.layers.{layer}."
_DEC = "pts_bbox_head.transformer.decoder.layers.{layer}."
_Transform = Callable[[torch.Tensor], torch.Tensor] | None

#: ``(official key, our key, transform)`` templates. ``{rest}`` matches any dotted tail, other
#: fields one name. Every rule matching an official key applies (the decoder's stacked
#: in-projection feeds three of ours), and every key of ours has exactly one rule.
KEY_RULES: tuple[tuple[str, str, _Transform], ...] = (
    ("img_backbone.{rest}", "backbone.{rest}", None),
    ("img_neck.lateral_convs.0.conv.{p}", "neck.lateral_conv.{p}", None),
    ("img_neck.fpn_convs.0.conv.{p}", "neck.fpn_conv.{p}", None),
    (
        "pts_bbox_head.positional_encoding.{axis}.weight",
        "encoder.positional_encoding.{axis}.weight",
        None,
    ),
    ("pts_bbox_head.bev_embedding.weight", "encoder.bev_embedding.weight", None),
    ("pts_bbox_head.transformer.can_bus_mlp.{i}.{p}", "encoder.can_bus.mlp.{i}.{p}", None),
    # The transformer's embeddings, used by the (single) encoder layer's GKT.
    ("pts_bbox_head.transformer.cams_embeds", "encoder.layers.0.cross_attn.cams_embeds", None),
    (
        "pts_bbox_head.transformer.level_embeds",
        "encoder.layers.0.cross_attn.level_embeds",
        _first_row,
    ),
    (_ENC + "attentions.0.{rest}", "encoder.layers.{layer}.self_attn.{rest}", None),
    (
        _ENC + "attentions.1.attention.{proj}.{p}",
        "encoder.layers.{layer}.cross_attn.{proj}.{p}",
        None,
    ),
    (
        _ENC + "attentions.1.output_proj.{p}",
        "encoder.layers.{layer}.cross_attn.output_proj.{p}",
        None,
    ),
    (_ENC + "ffns.0.layers.0.0.{p}", "encoder.layers.{layer}.ffn.layers.0.{p}", None),
    (_ENC + "ffns.0.layers.1.{p}", "encoder.layers.{layer}.ffn.layers.3.{p}", None),
    (_ENC + "norms.0.{p}", "encoder.layers.{layer}.norm1.{p}", None),
    (_ENC + "norms.1.{p}", "encoder.layers.{layer}.norm2.{p}", None),
    (_ENC + "norms.2.{p}", "encoder.layers.{layer}.norm3.{p}", None),
    (
        _DEC + "attentions.0.attn.in_proj_{p}",
        "decoder.layers.{layer}.self_attn.q_proj.{p}",
        _in_proj_part(0),
    ),
    (
        _DEC + "attentions.0.attn.in_proj_{p}",
        "decoder.layers.{layer}.self_attn.k_proj.{p}",
        _in_proj_part(1),
    ),
    (
        _DEC + "attentions.0.attn.in_proj_{p}",
        "decoder.layers.{layer}.self_attn.v_proj.{p}",
        _in_proj_part(2),
    ),
    (
        _DEC + "attentions.0.attn.out_proj.{p}",
        "decoder.layers.{layer}.self_attn.out_proj.{p}",
        None,
    ),
    (_DEC + "attentions.1.{rest}", "decoder.layers.{layer}.cross_attn.{rest}", None),
    (_DEC + "ffns.0.layers.0.0.{p}", "decoder.layers.{layer}.ffn.layers.0.{p}", None),
    (_DEC + "ffns.0.layers.1.{p}", "decoder.layers.{layer}.ffn.layers.3.{p}", None),
    (_DEC + "norms.0.{p}", "decoder.layers.{layer}.norm1.{p}", None),
    (_DEC + "norms.1.{p}", "decoder.layers.{layer}.norm2.{p}", None),
    (_DEC + "norms.2.{p}", "decoder.layers.{layer}.norm3.{p}", None),
    ("pts_bbox_head.transformer.reference_points.{p}", "decoder.reference_points.{p}", None),
    ("pts_bbox_head.instance_embedding.weight", "decoder.instance_embedding.weight", None),
    ("pts_bbox_head.pts_embedding.weight", "decoder.point_embedding.weight", None),
    (
        "pts_bbox_head.cls_branches.{layer}.{i}.{p}",
        "decoder.cls_heads.{layer}.layers.{i}.{p}",
        None,
    ),
    (
        "pts_bbox_head.reg_branches.{layer}.{i}.{p}",
        "decoder.pts_heads.{layer}.layers.{i}.{p}",
        None,
    ),
)


def _regex(template: str) -> re.Pattern:
    parts = re.split(r"(\{\w+\})", template)
    out = []
    for part in parts:
        m = re.fullmatch(r"\{(\w+)\}", part)
        if m is None:
            out.append(re.escape(part))
        else:
            name = m.group(1)
            out.append(f"(?P<{name}>.+)" if name == "rest" else f"(?P<{name}>[^.]+)")
    return re.compile("".join(out))


_COMPILED = tuple((_regex(o), o, _regex(t), t, f) for o, t, f in KEY_RULES)


def map_official_keys(
    state: Mapping[str, torch.Tensor],
) -> tuple[dict[str, torch.Tensor], list[str]]:
    """Official tensors under this package's names, and the official keys no rule maps
    (``IGNORED_KEYS`` are dropped silently)."""
    out: dict[str, torch.Tensor] = {}
    unmapped = []
    for key, tensor in state.items():
        if key in IGNORED_KEYS:
            continue
        matched = False
        for official_re, _, _, ours, transform in _COMPILED:
            m = official_re.fullmatch(key)
            if m is not None:
                matched = True
                out[ours.format(**m.groupdict())] = (
                    tensor if transform is None else transform(tensor)
                )
        if not matched:
            unmapped.append(key)
    return out, unmapped


def official_key(our_key: str) -> str:
    """The official key that holds ``our_key``'s weights (its inverse mapping)."""
    for _, official, ours_re, _, _ in _COMPILED:
        m = ours_re.fullmatch(our_key)
        if m is not None:
            return official.format(**m.groupdict())
    return our_key


def official_to_maptr(state: Mapping[str, torch.Tensor], config: MapTRConfig) -> MapTR:
    """A ``MapTR`` of ``config`` holding the official weights, strictly checked.

    Raises:
        OfficialCheckpointError: naming every official key that has no place in the
            network, every official key the network needs that is absent, and every tensor
            whose shape differs.
    """
    model = MapTR(config)
    mapped, unmapped = map_official_keys(state)
    own = model.state_dict()
    unmapped += sorted({official_key(k) for k in set(mapped) - set(own)})
    problems = []
    if unmapped:
        problems.append("unexpected keys: " + ", ".join(sorted(set(unmapped))))
    missing = sorted({official_key(k) for k in set(own) - set(mapped)})
    if missing:
        problems.append("missing keys: " + ", ".join(missing))
    for key in sorted(set(own) & set(mapped)):
        if own[key].shape != mapped[key].shape:
            got = tuple(state[official_key(key)].shape)
            problems.append(
                f"wrong shape: {official_key(key)} is {got}, MapTR-{config.name} needs "
                f"{_official_shape(key, tuple(own[key].shape))}"
            )
    if problems:
        msg = f"the checkpoint does not fit MapTR-{config.name}:\n  " + "\n  ".join(problems)
        raise OfficialCheckpointError(msg)
    model.load_state_dict({k: mapped[k].to(own[k].dtype) for k in own}, strict=True)
    return model.eval()


def _official_shape(our_key: str, shape: tuple[int, ...]) -> tuple[int, ...]:
    """The official tensor's shape that gives ``shape`` under our key (for messages)."""
    in_proj = ("q_proj", "k_proj", "v_proj")
    if our_key.startswith("decoder.") and our_key.split(".")[-2] in in_proj:
        return (3 * shape[0], *shape[1:])
    if our_key.endswith("cross_attn.level_embeds"):
        return (4, *shape[1:])
    return shape
