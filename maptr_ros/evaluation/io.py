"""The reference implementation's JSON layouts for ground truth and results.

Both files hold map elements per sample in the reference's LiDAR frame, which is this
project's BEV frame (``maptr_ros.frames``: x right, y forward, metres, origin at the LiDAR).

Ground truth (raw vertices, not resampled)::

    {"GTs": [{"sample_token": str,
              "vectors": [{"pts": [[x, y], ...], "pts_num": int,
                           "cls_name": str, "type": int}, ...]}, ...]}

Results (``results`` is a list; the score key is ``confidence_level``)::

    {"meta": {...},
     "results": [{"sample_token": str,
                  "vectors": [{"pts": [[x, y], ...], "pts_num": int, "cls_name": str,
                               "type": int, "confidence_level": float}, ...]}, ...]}

``type`` is the class id (``maptr_ros.classes.MapClass``). In memory both are
``dict[sample_token, list[MapElement]]``. The reference pairs results with ground truth by
list position; this project pairs them by ``sample_token`` (see ``maptr_ros.evaluation``).
Whether an element is closed is not stored: on reading, an element whose first vertex equals
its last (and has at least 4 vertices) is taken as closed.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from maptr_ros.classes import CLASS_NAMES, NUM_CLASSES, class_id_from_name
from maptr_ros.elements import MapElement
from maptr_ros.geometry import is_closed

ElementsByToken = dict[str, list[MapElement]]


class EvalFormatError(ValueError):
    """A ground-truth or results file does not follow the reference layout."""


def _vector_to_dict(
    element: MapElement, with_score: bool, decimals: int | None = None
) -> dict[str, Any]:
    pts = np.asarray(element.pts_bev, dtype=np.float64).reshape(-1, 2)
    if decimals is not None:
        pts = np.round(pts, decimals)
    out: dict[str, Any] = {
        "pts": pts.tolist(),
        "pts_num": len(pts),
        "cls_name": CLASS_NAMES[int(element.class_id)],
        "type": int(element.class_id),
    }
    if with_score:
        out["confidence_level"] = float(element.score)
    return out


def _class_and_score(vec: Mapping[str, Any], with_score: bool, where: str) -> tuple[int, float]:
    if "type" not in vec and "cls_name" not in vec:
        msg = f"{where}: vector has neither 'type' (class id) nor 'cls_name'"
        raise EvalFormatError(msg)
    try:
        name = vec.get("cls_name")
        class_id = int(vec["type"]) if "type" in vec else class_id_from_name(str(name))
        score = float(vec["confidence_level"]) if with_score else 1.0
    except KeyError as err:
        msg = f"{where}: vector lacks the key {err.args[0]!r}"
        raise EvalFormatError(msg) from None
    except (TypeError, ValueError) as err:
        msg = f"{where}: malformed vector ({err})"
        raise EvalFormatError(msg) from None
    if not 0 <= class_id < NUM_CLASSES:
        msg = f"{where}: class id (type) {class_id} outside 0..{NUM_CLASSES - 1}"
        raise EvalFormatError(msg)
    return class_id, score


def _vector_from_dict(vec: Mapping[str, Any], with_score: bool, where: str) -> MapElement:
    if not isinstance(vec, Mapping):
        msg = f"{where}: a vector must be a JSON object"
        raise EvalFormatError(msg)
    class_id, score = _class_and_score(vec, with_score, where)
    try:
        pts = np.asarray(vec["pts"], dtype=np.float64)
    except KeyError:
        msg = f"{where}: vector lacks the key 'pts'"
        raise EvalFormatError(msg) from None
    except (TypeError, ValueError) as err:
        msg = f"{where}: malformed 'pts' ({err})"
        raise EvalFormatError(msg) from None
    if pts.ndim != 2 or pts.shape[1] < 2 or len(pts) == 0:
        msg = f"{where}: 'pts' must be a non-empty list of [x, y], got shape {pts.shape}"
        raise EvalFormatError(msg)
    pts = pts[:, :2]
    return MapElement(class_id=class_id, pts_bev=pts, score=score, closed=is_closed(pts))


def gt_to_dict(gt: Mapping[str, Sequence[MapElement]]) -> dict[str, Any]:
    """Ground truth in the reference layout (a JSON-ready dict); raw vertices kept."""
    return {
        "GTs": [
            {"sample_token": token, "vectors": [_vector_to_dict(e, False) for e in elements]}
            for token, elements in gt.items()
        ]
    }


def results_to_dict(
    preds: Mapping[str, Sequence[MapElement]],
    meta: Mapping[str, Any] | None = None,
    decimals: int | None = None,
) -> dict[str, Any]:
    """Predictions in the reference results layout (a JSON-ready dict).

    ``decimals`` rounds the coordinates (4: 0.1 mm, a file half as long); None keeps them.
    """
    return {
        "meta": dict(meta or {}),
        "results": [
            {
                "sample_token": token,
                "vectors": [_vector_to_dict(e, True, decimals) for e in elements],
            }
            for token, elements in preds.items()
        ],
    }


def _sample_token(sample: Any, seen: Mapping[str, Any], where: str) -> str:
    """A sample's token; EvalFormatError when it is missing or already seen."""
    if not isinstance(sample, Mapping) or "sample_token" not in sample:
        msg = f"{where} lacks 'sample_token'"
        raise EvalFormatError(msg)
    token = str(sample["sample_token"])
    if token in seen:
        msg = f"{where}: sample_token {token!r} appears twice"
        raise EvalFormatError(msg)
    return token


def _samples_from_dict(data: Any, key: str, with_score: bool, source: str) -> ElementsByToken:
    if not isinstance(data, Mapping) or key not in data:
        msg = f"{source}: expected a JSON object with the key {key!r}"
        raise EvalFormatError(msg)
    samples = data[key]
    if not isinstance(samples, list):
        msg = f"{source}: {key!r} must be a list of samples, got {type(samples).__name__}"
        raise EvalFormatError(msg)
    out: ElementsByToken = {}
    for i, sample in enumerate(samples):
        where = f"{source}: {key}[{i}]"
        token = _sample_token(sample, out, where)
        vectors = sample.get("vectors", [])
        out[token] = [
            _vector_from_dict(v, with_score, f"{where}.vectors[{j}]")
            for j, v in enumerate(vectors)
        ]
    return out


def gt_from_dict(data: Mapping[str, Any], source: str = "ground truth") -> ElementsByToken:
    """Parse the reference ground-truth layout; raises EvalFormatError when malformed."""
    return _samples_from_dict(data, "GTs", False, source)


def results_from_dict(data: Mapping[str, Any], source: str = "results") -> ElementsByToken:
    """Parse the reference results layout; raises EvalFormatError when malformed."""
    return _samples_from_dict(data, "results", True, source)


def _read_text(path: str | Path) -> str:
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        msg = f"no such file: {path}"
        raise EvalFormatError(msg) from None


def _parse_json(text: str, source: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        msg = f"{source}: not valid JSON ({err})"
        raise EvalFormatError(msg) from None


def _fast_samples(text: str, key: str, with_score: bool, source: str) -> ElementsByToken | None:
    """Parse a file of the reference layout with its point lists read by numpy in one go.

    ``json`` spends most of its time building a Python float and list for every coordinate;
    here the ``"pts"`` arrays are cut out of the text, parsed at once with
    ``np.fromstring``, and only the small remainder goes through ``json``. Returns None
    (caller falls back to plain ``json``) whenever the text is not of the expected shape.
    """
    pieces = text.split('"pts":')
    if len(pieces) < 2:
        return None
    arrays: list[str] = []
    skeleton = [pieces[0]]
    for piece in pieces[1:]:
        body = piece.lstrip()
        if not body.startswith("["):
            return None
        if body[1:].lstrip().startswith("]"):  # an empty list
            arrays.append("")
            skeleton.append('"pts":0' + body[body.index("]") + 1 :])
            continue
        end = body.find("]]")
        # A list of [x, y] lists written without line breaks ends at the first "]]".
        if end < 0 or body.count("[", 0, end + 2) != body.count("]", 0, end + 2):
            return None
        arrays.append(body[1 : end + 1])
        skeleton.append('"pts":0' + body[end + 2 :])
    commas = np.fromiter((a.count(",") for a in arrays), dtype=np.int64, count=len(arrays))
    nonempty = np.array([len(a) > 0 for a in arrays], dtype=bool)
    num_values = np.where(nonempty, commas + 1, 0)
    if np.any(num_values % 2):
        return None  # not [x, y] pairs
    flat_text = ",".join(a for a in arrays if a).replace("[", "").replace("]", "")
    values = np.fromstring(flat_text, dtype=np.float64, sep=",") if flat_text else np.zeros(0)
    if len(values) != num_values.sum():
        return None
    data = _parse_json("".join(skeleton), source)
    vectors = [
        v
        for sample in (data.get(key, []) if isinstance(data, Mapping) else [])
        if isinstance(sample, Mapping)
        for v in sample.get("vectors", [])
    ]
    if len(vectors) != len(arrays) or not all(isinstance(v, Mapping) for v in vectors):
        return None
    starts = np.concatenate([[0], np.cumsum(num_values)]) // 2
    pts_all = values.reshape(-1, 2)
    counts = np.diff(starts)
    # Closed rings (first vertex equals last, >= 4 vertices), for all vectors at once.
    closed = np.zeros(len(counts), dtype=bool)
    if len(pts_all):
        first = pts_all[np.minimum(starts[:-1], len(pts_all) - 1)]
        last = pts_all[np.maximum(starts[1:] - 1, 0)]
        closed = (counts >= 4) & np.all(np.abs(first - last) <= 1e-6, axis=1)
    out: ElementsByToken = {}
    k = 0
    for i, sample in enumerate(data[key]):
        where = f"{source}: {key}[{i}]"
        token = _sample_token(sample, out, where)
        elements = []
        for j, v in enumerate(sample.get("vectors", [])):
            if counts[k] == 0:
                msg = f"{where}.vectors[{j}]: 'pts' must be a non-empty list of [x, y]"
                raise EvalFormatError(msg)
            class_id, score = _class_and_score(v, with_score, f"{where}.vectors[{j}]")
            pts = pts_all[starts[k] : starts[k + 1]]
            elements.append(MapElement(class_id, pts, score, bool(closed[k])))
            k += 1
        out[token] = elements
    return out


def _write_json(path: str | Path, data: Any) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", encoding="utf-8") as f:
        json.dump(data, f)


def save_gt_json(path: str | Path, gt: Mapping[str, Sequence[MapElement]]) -> None:
    """Write ground truth ``{sample_token: [MapElement]}`` in the reference GT layout."""
    _write_json(path, gt_to_dict(gt))


def _load(path: str | Path, key: str, with_score: bool) -> ElementsByToken:
    text = _read_text(path)
    fast = _fast_samples(text, key, with_score, str(path))
    if fast is not None:
        return fast
    return _samples_from_dict(_parse_json(text, str(path)), key, with_score, str(path))


def load_gt_json(path: str | Path) -> ElementsByToken:
    """Read a reference-layout ground-truth file into ``{sample_token: [MapElement]}``."""
    return _load(path, "GTs", False)


def save_results_json(
    path: str | Path,
    preds: Mapping[str, Sequence[MapElement]],
    meta: Mapping[str, Any] | None = None,
    decimals: int | None = None,
) -> None:
    """Write predictions ``{sample_token: [MapElement]}`` in the reference results layout.

    ``decimals`` rounds the coordinates (4: 0.1 mm, about half the file and reading time);
    None writes them exactly.
    """
    _write_json(path, results_to_dict(preds, meta, decimals))


def load_results_json(path: str | Path) -> ElementsByToken:
    """Read a reference-layout results file into ``{sample_token: [MapElement]}``."""
    return _load(path, "results", True)
