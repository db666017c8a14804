"""Running a bag through the predictor without DDS: the node's outputs, deterministically.

Camera messages go through the node's own ``CameraMessages`` (decoding and synchronisation)
and ``MapInference`` in log-time order, with the log time standing in for the arrival time, so
the output equals what the live node publishes when it keeps up with the bag. For models
that take the ``can_bus``, ``/tf`` feeds a ``TransformBuffer`` and the node's
``CanBusInput`` gives each set's vector, as in the node; a set runs once the bag has moved
past its time, so a pose logged at the set's time is in even when written after the images
(as older ``maptr-bag convert`` bags have it). The elements get their ids from the node's
``MapTracking`` on the same ``/tf`` (``tracking_frame`` to the output frame), so they are the
ids the node gives.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

from tqdm import tqdm

from maptr_ros.bag.errors import BagError
from maptr_ros.bag.io import BagWriter, ReadReport, read_bag
from maptr_ros.bag.recorded_rig import rig_from_bag
from maptr_ros.data.calibration_frames import RENDERED_FRAMES
from maptr_ros.elements import SCORE_THRESHOLD
from maptr_ros.ros.camera_input import CameraInput, CameraMessages
from maptr_ros.ros.camera_sync import CameraSet, CameraSynchronizer, FrameRejected
from maptr_ros.ros.cdr import map_elements_cdr, markers_cdr
from maptr_ros.ros.ego_pose import CanBusInput
from maptr_ros.ros.element_tracking import TRACKING_FRAME, MapTracking
from maptr_ros.ros.images import InvalidMessageError
from maptr_ros.ros.map_inference import MapInference
from maptr_ros.ros.tf_buffer import TransformBuffer
from maptr_ros.ros.topics import (
    ELEMENTS_TOPIC,
    ELEMENTS_TYPE,
    MARKERS_TOPIC,
    MARKERS_TYPE,
    TF_STATIC_TOPIC,
    TF_TOPIC,
    image_input_type,
    parse_camera_topic,
)
from maptr_ros.runtime.predictor import (
    CheckpointError,
    Predictor,
    PredictorError,
    default_checkpoint,
)
from maptr_ros.tracking import TrackerParams


def load_predictor(checkpoint: str | Path | None, device: str, precision: str) -> Predictor:
    """The ``Predictor`` of a checkpoint (None: the shipped model); BagError, with the reason,
    for a checkpoint or settings it cannot run."""
    try:
        return Predictor(
            checkpoint or default_checkpoint(),
            device=device,
            precision=precision,
            calibration_frames=RENDERED_FRAMES,
        )
    except (CheckpointError, PredictorError) as exc:
        raise BagError(str(exc)) from None


def run_offline(
    bag: str | Path,
    predictor: Predictor,
    out: str | Path,
    score_threshold: float = SCORE_THRESHOLD,
    sync_slop: float = 0.06,
    storage: str = "mcap",
    progress: bool = True,
    debug_offset_m: float = 0.0,
    tracking: TrackerParams | None = None,
    tracking_frame: str = TRACKING_FRAME,
) -> dict[str, Any]:
    """Write ``/hd_map/elements`` and ``/hd_map/markers`` for every camera set in ``bag``.

    ``tracking``: the element tracker's rules (None: the node's defaults); ``tracking_frame``
    its fixed frame (the node's parameters ``tracking_*``).

    Returns a summary: sets processed, bad messages by kind, the read report's problems and
    the tracker's counters.
    """
    rig = rig_from_bag(bag).with_bev(predictor.bev_frame)  # the model's BEV frame
    inference = MapInference(predictor, rig, rig.frame_id, score_threshold, debug_offset_m)
    cameras = [c for c in inference.model_cameras if c in rig.cameras]
    inference.check_cameras(cameras)
    config = predictor.config
    sync = CameraSynchronizer(cameras, slop_s=sync_slop, timeout_s=1.0, max_skew_s=2.0)
    camera_messages = CameraMessages(
        CameraInput(rig, config.input_size, config.resize_filter), sync
    )
    report = ReadReport(Path(bag))
    bad: Counter[str] = Counter()
    camera_names = set(cameras)
    transforms = TransformBuffer()
    can_bus = CanBusInput(transforms, rig.frame_id, wait_s=0.0) if inference.uses_can_bus else None
    tracker = MapTracking(transforms, tracking_frame, tracking or TrackerParams(), wait_s=0.0)
    with BagWriter(out, storage) as writer:
        run = _SetRunner(inference, writer, can_bus, tracker)
        messages = read_bag(bag, report=report)
        for message in tqdm(messages, desc="offline", unit="msg", disable=not progress):
            run.until(message.log_time_ns)
            if message.topic in (TF_TOPIC, TF_STATIC_TOPIC):
                transforms.add(message.decode(), static=message.topic == TF_STATIC_TOPIC)
                continue
            found = parse_camera_topic(message.topic, camera_names)
            if found is None:
                continue
            camera, kind = found
            try:
                input_type = image_input_type(message.msgtype)
                camera_set = camera_messages.on_message(
                    camera, kind, message.decode(), message.log_time_ns, input_type
                )
            except (InvalidMessageError, FrameRejected) as exc:
                bad[exc.kind] += 1
                continue
            if camera_set is not None:
                run.add(camera_set, message.log_time_ns)
        run.until(None)
        processed = run.processed
    summary: dict[str, Any] = {
        "sets_processed": processed,
        "bad_messages": dict(bad),
        "problems": report.problems,
    }
    if can_bus is not None:
        summary.update(can_bus.counters())
    summary.update(tracker.counters())
    return summary


class _SetRunner:
    """Runs formed camera sets once the bag has moved past the time they formed at, so that
    the messages logged at that same time (a ``/tf`` written after the images) are in."""

    def __init__(
        self,
        inference: MapInference,
        writer: BagWriter,
        can_bus: CanBusInput | None,
        tracking: MapTracking | None = None,
    ) -> None:
        self.inference, self.writer, self.can_bus = inference, writer, can_bus
        self.tracking = tracking
        self.pending: list[tuple[CameraSet, int]] = []
        self.processed = 0

    def add(self, camera_set: CameraSet, log_time_ns: int) -> None:
        """A set formed by the message logged at ``log_time_ns``."""
        self.pending.append((camera_set, log_time_ns))

    def until(self, log_time_ns: int | None) -> None:
        """Run the sets formed before ``log_time_ns`` (None: all)."""
        while self.pending and (log_time_ns is None or self.pending[0][1] < log_time_ns):
            camera_set, _ = self.pending.pop(0)
            vector = None if self.can_bus is None else self.can_bus.vector(camera_set.stamp_ns)
            out = self.inference.run(camera_set, can_bus=vector)
            if self.tracking is not None:
                out = self.tracking.track(out)
            stamp_ns = out.stamp_ns
            self.writer.write_cdr(ELEMENTS_TOPIC, ELEMENTS_TYPE, map_elements_cdr(out), stamp_ns)
            self.writer.write_cdr(MARKERS_TOPIC, MARKERS_TYPE, markers_cdr(out), stamp_ns)
            self.processed += 1
