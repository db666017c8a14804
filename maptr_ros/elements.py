"""The map element record passed between the predictor, the evaluation, the node and bags."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maptr_ros.classes import CLASS_NAMES

#: Default score below which predicted elements are left out of what is published and
#: drawn (the node's ``score_threshold``, the commands' ``--score-threshold``).
SCORE_THRESHOLD = 0.3


@dataclass(frozen=True)
class MapElement:
    """One vectorized map element.

    Attributes:
        class_id: a ``maptr_ros.classes.MapClass`` value.
        pts_bev: ``(K, 2)`` vertices in metres in the BEV frame (``maptr_ros.frames``);
            a closed element repeats its first vertex as its last.
        score: confidence in [0, 1] (1 for ground truth).
        closed: True for polygons (pedestrian crossings, closed boundaries).
        id: the element's track id across frames (``maptr_ros.tracking``; the message's
            ``id``): one physical element keeps it while it is tracked; 0 for none.
    """

    class_id: int
    pts_bev: np.ndarray
    score: float = 1.0
    closed: bool = False
    id: int = 0

    @property
    def label(self) -> str:
        """The class name."""
        return CLASS_NAMES[self.class_id]
