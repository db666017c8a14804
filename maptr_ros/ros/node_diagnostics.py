"""What the ``mapper`` node reports on ``/diagnostics``: every value, and the problems its
status names (missing cameras, cameras behind, fallbacks to the rig file or to no TF).

The node publishes the pair as one ``DiagnosticStatus`` (``maptr_ros.ros.messages``); the
values are the parts' own (``NodeStats``, the mailbox's set accounting, camera health, QoS,
extrinsics, stamped TF, can_bus, tracking), collected here so that the node holds none of
the wording.
"""

from __future__ import annotations

import time
from typing import Any

from maptr_ros.ros.mailbox import ACCOUNTING

#: What to try when a camera's publisher is up but its images stop arriving.
STALL_FIXES = (
    "restart the driver, send compressed images (input_type:=compressed), or run driver and "
    "node with FASTDDS_BUILTIN_TRANSPORTS=LARGE_DATA"
)

__all__ = ["STALL_FIXES", "missing_cameras_text", "node_diagnostics"]


def node_diagnostics(node: Any) -> tuple[dict[str, object], list[str]]:
    """Every diagnostics value of an active ``MapperNode``, and the problems the status names
    (the node is not imported here: it imports this module)."""
    values = node.stats.snapshot()
    values.update(node._mailbox.accounting())
    values["accounting"] = ACCOUNTING
    values["model_loads"] = node.model_loads
    with node._sync_lock:
        now_ns = time.monotonic_ns()
        active = node.sync.active_cameras(now_ns)
        offsets = node.sync.latest_offsets_ms(now_ns)
    for camera, (offset_ms, age_ms) in offsets.items():
        values[f"stamp_offset_ms_{camera}"] = round(offset_ms, 1)
        values[f"age_ms_{camera}"] = round(age_ms, 1)
    health, behind = node.health.report(now_ns)
    values.update(health)
    for key, subscription in node.inputs.items():
        values[f"qos_{key}"] = subscription.reliability_name
    values["extrinsics"] = node.extrinsics_source
    values["tf_backend"] = node.tf.backend
    extrinsics_status = node.extrinsics.status()
    values.update(extrinsics_status)
    values.update(node.extrinsics.counters())
    values.update(node.stamped_tf.counters())
    values["can_bus"] = "unused by the model"
    if node.can_bus is not None:
        values["can_bus"] = node.can_bus.status()
        values.update(node.can_bus.counters())
    values["tracking"] = "off"
    if node.tracking is not None:
        values["tracking"] = node.tracking.status()
        values.update(node.tracking.counters())
    missing = [c for c in node.cameras if c not in active]
    values["cameras_active"] = ",".join(active)
    values["cameras_missing"] = ",".join(missing)

    problems = [missing_cameras_text(node, missing)] if missing else []
    for text in behind:
        problems.append(text)
        node.get_logger().warning(text, throttle_duration_sec=10.0)
    fallback = [k.removeprefix("extrinsics_") for k, v in extrinsics_status.items()
                if "fallback" in v]  # fmt: skip
    if fallback:
        problems.append(f"extrinsics of {', '.join(fallback)} from the {node.rig_name} (no TF)")
    if "fallback" in str(values["can_bus"]):
        problems.append("can_bus fallback: no ego pose in TF")
    if "no TF" in str(values["tracking"]):
        problems.append("element tracking without ego-motion compensation: no TF")
    return values, problems


def missing_cameras_text(node: Any, missing: list[str]) -> str:
    """``missing cameras: ...``, saying which of them still have a publisher: a driver that
    is up but silent (paused, or its images no longer delivered) is not one that left."""
    text = f"missing cameras: {', '.join(missing)}"
    published = [c for c in missing if node.count_publishers(node.inputs[f"image_{c}"].topic)]
    if published:
        who = "all" if published == missing else ", ".join(published)
        text += (
            f" ({who}: publisher still there, so not publishing or not delivered; "
            f"if the driver still publishes: {STALL_FIXES})"
        )
    return text
