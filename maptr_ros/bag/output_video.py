"""Pictures of recorded node outputs: per frame, the six camera images of the input bag with
the predicted elements projected, beside the BEV map of predictions over the ground truth.

Frames are the output bag's ``/hd_map/elements`` messages; each camera contributes the image
whose stamp is nearest the output's stamp, the ground truth is the input bag's ``/hd_map/gt``
message nearest in stamp.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from maptr_ros import visualization as vis
from maptr_ros.bag.errors import BagError
from maptr_ros.bag.io import ReadReport, read_bag
from maptr_ros.bag.recorded_rig import rig_from_bag
from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES
from maptr_ros.camera.preprocess import lidar2img_matrix
from maptr_ros.camera.rig_calibration import RigCalibration
from maptr_ros.elements import SCORE_THRESHOLD, MapElement
from maptr_ros.evaluation.plots import bev_picture
from maptr_ros.ros.camera_input import CameraInput
from maptr_ros.ros.images import InvalidMessageError
from maptr_ros.ros.messages import msg_to_elements, stamp_to_ns
from maptr_ros.ros.topics import (
    ELEMENTS_TOPIC,
    GT_TOPIC,
    image_input_type,
    parse_camera_topic,
)
from maptr_ros.stamps import nearest_stamp

#: Width of one camera tile of the mosaic, pixels.
TILE_WIDTH = 320


@dataclass
class RenderSummary:
    """What ``render_outputs`` wrote."""

    frames: int = 0
    video: Path | None = None
    pictures: list[Path] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)


def render_outputs(
    output_bag: str | Path,
    input_bag: str | Path,
    out_dir: str | Path,
    video_name: str = "demo.mp4",
    pictures: int = 3,
    score_threshold: float = SCORE_THRESHOLD,
    fps: float = 2.0,
    window_s: float = 0.25,
    progress: bool = True,
) -> RenderSummary:
    """Write ``out_dir/<video_name>`` (MP4, every output frame) and ``pictures`` PNGs spread
    over the drive (``frame_<i>.png``). Returns what was written."""
    out_dir = Path(out_dir)
    rig = rig_from_bag(input_bag)
    summary = RenderSummary()
    reports = [ReadReport(Path(output_bag)), ReadReport(Path(input_bag))]
    outputs = _read_outputs(output_bag, rig, reports[0])
    out_stamps = np.array([s for s, _ in outputs], dtype=np.int64)
    inputs = _NearestInputs(rig, out_stamps, int(window_s * 1e9))
    for message in tqdm(
        read_bag(input_bag, report=reports[1]), desc="render: read", disable=not progress
    ):
        inputs.add(message)
    summary.problems.extend(inputs.problems)
    out_dir.mkdir(parents=True, exist_ok=True)  # the inputs read: nothing half-written
    video = out_dir / video_name
    summary.pictures = _write_video(
        out_dir, video, outputs, inputs, pictures, fps, score_threshold, progress
    )
    summary.frames, summary.video = len(outputs), video
    for report in reports:
        summary.problems.extend(report.problems)
    return summary


def _read_outputs(
    output_bag: str | Path, rig: RigCalibration, report: ReadReport
) -> list[tuple[int, list[MapElement]]]:
    """The output bag's ``(stamp ns, elements)``, in stamp order; BagError if it has none."""
    outputs: list[tuple[int, list[MapElement]]] = []
    for message in read_bag(output_bag, [ELEMENTS_TOPIC], report=report):
        msg = message.decode()
        outputs.append((stamp_to_ns(msg.header.stamp), msg_to_elements(msg, rig.T_base_from_bev)))
    if not outputs:
        msg = f"bag {output_bag} has no {ELEMENTS_TOPIC} messages: nothing to render"
        raise BagError(msg)
    outputs.sort(key=lambda item: item[0])
    return outputs


class _NearestInputs:
    """What the input bag holds for each output frame: every camera's image nearest in stamp
    (within ``window_ns``) with its ``lidar2img``, and the ground truth nearest in stamp.

    ``frames[i][camera]`` is ``(image, lidar2img)`` and ``gts[i]`` is ``(stamp ns,
    elements)`` of output frame ``i``; ``problems`` names the input messages skipped.
    """

    def __init__(self, rig: RigCalibration, out_stamps: np.ndarray, window_ns: int) -> None:
        self.rig = rig
        self.out_stamps = out_stamps
        self.window_ns = window_ns
        self.camera_names = [c for c in CAMERA_NAMES if c in rig.cameras] or list(rig.cameras)
        # full resolution: pictures, not the network
        self.camera_input = CameraInput(rig, (900, 1600))
        self.frames: dict[int, dict[str, tuple[np.ndarray, np.ndarray]]] = {
            i: {} for i in range(len(out_stamps))
        }
        self.gts: dict[int, tuple[int, list[MapElement]]] = {}
        self.problems: list[str] = []
        self._best_gap: dict[tuple[int, str], int] = {}

    def add(self, message: Any) -> None:
        """Take one input bag message into account."""
        if message.topic == GT_TOPIC:
            self._add_gt(message)
            return
        found = parse_camera_topic(message.topic, self.camera_names)
        if found is None:
            return
        camera, kind = found
        try:
            nearer = self._nearer_frame(message, camera, kind)
        except InvalidMessageError as exc:
            self.problems.append(f"{message.topic}: {exc}")
            return
        if nearer is None:
            return
        i, gap, frame = nearer
        self._best_gap[(i, camera)] = gap
        image_size = (frame.image.shape[1], frame.image.shape[0])
        lidar2img = lidar2img_matrix(
            frame.intrinsics, self.rig.T_camera_from_bev(camera), frame.camera_size, image_size
        )
        self.frames[i][camera] = (frame.image, lidar2img)

    def _add_gt(self, message: Any) -> None:
        msg = message.decode()
        stamp = stamp_to_ns(msg.header.stamp)
        i = nearest_stamp(self.out_stamps, stamp, self.window_ns)
        if i is None:
            return
        gap = abs(stamp - int(self.out_stamps[i]))
        if i not in self.gts or abs(self.gts[i][0] - int(self.out_stamps[i])) > gap:
            self.gts[i] = (stamp, msg_to_elements(msg, self.rig.T_base_from_bev))

    def _nearer_frame(self, message: Any, camera: str, kind: str) -> tuple[int, int, Any] | None:
        """``(frame index, stamp gap ns, camera frame)`` if ``message`` is an image nearer to
        an output frame than that camera's image so far (camera infos are taken in)."""
        decoded = message.decode()
        if kind == "info":
            self.camera_input.on_camera_info(camera, decoded)
            return None
        stamp = stamp_to_ns(decoded.header.stamp)
        i = nearest_stamp(self.out_stamps, stamp, self.window_ns)
        if i is None:
            return None
        gap = abs(stamp - int(self.out_stamps[i]))
        if self._best_gap.get((i, camera), self.window_ns + 1) <= gap:
            return None
        input_type = image_input_type(message.msgtype)
        return i, gap, self.camera_input.frame(camera, decoded, message.log_time_ns, input_type)


def _write_video(
    out_dir: Path,
    video: Path,
    outputs: list[tuple[int, list[MapElement]]],
    inputs: _NearestInputs,
    pictures: int,
    fps: float,
    score_threshold: float,
    progress: bool,
) -> list[Path]:
    """Draw every output frame into ``video``, and ``pictures`` of them, spread over the
    drive, as PNGs into ``out_dir``; returns the PNGs' paths."""
    import imageio.v2 as imageio

    spread = np.linspace(0, len(outputs) - 1, pictures) if pictures else np.zeros(0)
    chosen = set(spread.round().astype(int).tolist())
    written = []
    with imageio.get_writer(video, fps=fps, codec="libx264", macro_block_size=1) as writer:
        for i, (_, preds) in enumerate(tqdm(outputs, desc="render: draw", disable=not progress)):
            gts = inputs.gts.get(i, (0, []))[1]
            picture = _frame_picture(preds, gts, inputs.frames[i], inputs.rig, score_threshold)
            writer.append_data(vis.pad_to_even(picture))
            if i in chosen:
                path = out_dir / f"frame_{i:03d}.png"
                vis.save_png(path, picture)
                written.append(path)
    return written


def _frame_picture(
    preds: list[MapElement],
    gts: list[MapElement],
    cameras: dict[str, tuple[np.ndarray, np.ndarray]],
    rig: RigCalibration,
    score_threshold: float,
) -> np.ndarray:
    """Camera mosaic with the predictions projected, beside the BEV (predictions over GT)."""
    drawn = {
        camera: vis.draw_elements_on_image(
            image,
            preds,
            lidar2img,
            T_ego_from_bev=rig.T_base_from_bev,
            thickness=2,
            score_threshold=score_threshold,
        )
        for camera, (image, lidar2img) in cameras.items()
    }
    mosaic = vis.camera_mosaic(drawn, rig.camera_names, tile_width=TILE_WIDTH)
    return vis.side_by_side(mosaic, bev_picture(preds, gts, score_threshold))
