"""The map element classes: the one place that defines ids, names and colours."""

from __future__ import annotations

from enum import IntEnum


class MapClass(IntEnum):
    """Class ids of map elements, as used by the network, the JSON files and maptr_msgs."""

    DIVIDER = 0
    PED_CROSSING = 1
    BOUNDARY = 2


#: Names in class-id order, as the reference implementation spells them.
CLASS_NAMES: tuple[str, ...] = ("divider", "ped_crossing", "boundary")
NUM_CLASSES: int = len(CLASS_NAMES)

#: RGB colours in [0, 1] per class, for plots, overlays and RViz markers.
CLASS_COLORS: tuple[tuple[float, float, float], ...] = (
    (1.0, 0.55, 0.0),  # divider: orange
    (0.0, 0.45, 1.0),  # ped_crossing: blue
    (0.9, 0.1, 0.1),  # boundary: red
)


def class_id_from_name(name: str) -> int:
    """Return the class id for a class name; raises ValueError for unknown names."""
    try:
        return CLASS_NAMES.index(name)
    except ValueError:
        msg = f"unknown map class {name!r}; expected one of {', '.join(CLASS_NAMES)}"
        raise ValueError(msg) from None
