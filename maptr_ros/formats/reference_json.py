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

import gc
import json
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from maptr_ros.classes import CLASS_NAMES, NUM_CLASSES, class_id_from_name
from maptr_ros.elements import MapElement
from maptr_ros.errors import MaptrError
from maptr_ros.formats.pts_reader import split_point_arrays
from maptr_ros.geometry import is_closed

ElementsByToken = dict[str, list[MapElement]]


class EvalFormatError(MaptrError, ValueError):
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


def _read_bytes(path: str | Path) -> bytes:
    path = Path(path)
    try:
        return path.read_bytes()
    except FileNotFoundError:
        msg = f"no such file: {path}"
        raise EvalFormatError(msg) from None
    except OSError as err:  # a folder, no permission
        msg = f"cannot read {path}: {err.strerror or err}"
        raise EvalFormatError(msg) from None


def _parse_json(raw: bytes, source: str) -> Any:
    try:
        return json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as err:
        msg = f"{source}: not UTF-8 text ({err})"
        raise EvalFormatError(msg) from None
    except json.JSONDecodeError as err:
        msg = f"{source}: not valid JSON ({err})"
        raise EvalFormatError(msg) from None


@contextmanager
def gc_paused() -> Iterator[None]:
    """Cyclic garbage collection off for a while (then back as it was).

    For work that creates many objects and no reference cycles: parsing a results file
    (millions of objects; left on, the collector walks all of them again and again while
    they pile up, seconds for nuScenes val), or evaluating once they exist.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def _fast_samples(raw: bytes, key: str, with_score: bool) -> ElementsByToken | None:
    """Parse a reference-layout file with its ``"pts"`` arrays read by numpy in one go.

    ``maptr_ros.formats.pts_reader`` cuts out and converts the arrays; the skeleton left
    goes through ``json``. Gives exactly what the plain ``json`` route gives, or None
    whenever anything is unusual (the caller then takes that route, which also words the
    error of a malformed file).
    """
    split = split_point_arrays(raw)
    if split is None:
        return None
    skeleton, points, counts = split
    try:
        data = json.loads(skeleton.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    layout = _skeleton_vectors(data, key)
    if layout is None:
        return None
    tokens, vectors, sizes = layout
    if len(vectors) != len(counts) or not np.all(counts > 0):
        return None  # a "pts" outside the vectors, or an empty one
    labels = _labels(vectors, with_score)
    if labels is None:
        return None
    return _elements(tokens, sizes, points, counts, *labels)


def _skeleton_vectors(
    data: Any, key: str
) -> tuple[list[str], list[dict[str, Any]], list[int]] | None:
    """Sample tokens, all vectors in file order and vectors per sample; None if unusual.

    Every ``"pts"`` key of the file held an array (``split_point_arrays`` checks that), so
    when every vector has one and there are as many vectors as arrays, the k-th vector's
    points are the k-th array.
    """
    samples = data.get(key) if type(data) is dict else None
    if type(samples) is not list:
        return None
    tokens: list[str] = []
    vectors: list[dict[str, Any]] = []
    sizes: list[int] = []
    for sample in samples:
        if type(sample) is not dict or "sample_token" not in sample:
            return None
        vecs = sample.get("vectors", [])
        if type(vecs) is not list:
            return None
        tokens.append(str(sample["sample_token"]))
        vectors += vecs
        sizes.append(len(vecs))
    if len(set(tokens)) < len(tokens) or not all(type(v) is dict and "pts" in v for v in vectors):
        return None
    return tokens, vectors, sizes


def _labels(
    vectors: list[dict[str, Any]], with_score: bool
) -> tuple[list[int], list[float]] | None:
    """Class ids and scores of the vectors (as ``_class_and_score``); None if one is bad."""
    classes = [v.get("type") for v in vectors]
    scores = [v.get("confidence_level") for v in vectors] if with_score else [1.0] * len(vectors)
    if all(type(c) is int and 0 <= c < NUM_CLASSES for c in classes) and all(
        type(s) is float for s in scores
    ):
        return classes, scores  # the usual case: nothing to convert
    try:
        pairs = [_class_and_score(v, with_score, "") for v in vectors]
    except EvalFormatError:
        return None
    return [c for c, _ in pairs], [s for _, s in pairs]


def _elements(
    tokens: list[str],
    sizes: list[int],
    points: np.ndarray,
    counts: np.ndarray,
    classes: list[int],
    scores: list[float],
) -> ElementsByToken:
    """``{token: [MapElement]}`` from all points ``(P, 2)`` and the points per vector ``(V,)``.

    Each element's vertices are a view of ``points``; closed as ``is_closed`` decides (first
    vertex equals last, at least 4 vertices), for all vectors at once.
    """
    bounds = np.concatenate([[0], np.cumsum(counts)])
    gap = np.abs(points[bounds[:-1]] - points[bounds[1:] - 1])
    closed = ((counts >= 4) & np.all(gap <= 1e-6, axis=1)).tolist()
    b = bounds.tolist()
    elements = [
        MapElement(c, points[b[k] : b[k + 1]], s, cl)
        for k, (c, s, cl) in enumerate(zip(classes, scores, closed, strict=True))
    ]
    out: ElementsByToken = {}
    first = 0
    for token, n in zip(tokens, sizes, strict=True):
        out[token] = elements[first : first + n]
        first += n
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
    raw = _read_bytes(path)
    with gc_paused():
        fast = _fast_samples(raw, key, with_score)
        if fast is not None:
            return fast
        return _samples_from_dict(_parse_json(raw, str(path)), key, with_score, str(path))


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
