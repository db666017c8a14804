#!/usr/bin/env python3
"""Markdown table of one or more ``maptr-eval --json`` results (the model card's and the
ablations' tables): AP per class at each threshold and averaged, and mAP.

    scripts/eval_table.py NAME=result.json [NAME=result.json ...]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def rows(name: str, result: dict) -> list[str]:
    """One markdown row per result: per class AP (and per threshold), then mAP."""
    cells = [name]
    for cls in ("divider", "ped_crossing", "boundary"):
        entry = result["classes"][cls]
        per = entry["AP_per_threshold"]
        cells.append(" / ".join(f"{per[t]:.1f}" for t in ("0.5", "1", "1.5")))
        cells.append(f"**{entry['AP']:.1f}**")
    cells.append(f"**{result['mAP']:.1f}**")
    return cells


def main(argv: list[str]) -> int:
    """Print the table."""
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    head = ["run"]
    for cls in ("divider", "ped_crossing", "boundary"):
        head += [f"{cls} AP@0.5/1/1.5 m", f"{cls} AP"]
    head.append("mAP")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for arg in argv:
        name, _, path = arg.partition("=")
        print("| " + " | ".join(rows(name, json.loads(Path(path).read_text()))) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
