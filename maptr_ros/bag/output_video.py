"""Pictures of recorded node outputs: per frame, the six camera images of the input bag with
the predicted elements projected, beside the BEV map of predictions over the ground truth.

Frames are the output bag's ``/hd_map/elements`` messages; each camera contributes the image
whose stamp is nearest the output's stamp, the ground truth is the input bag's ``/hd_map/gt``
message nearest in stamp.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from maptr_ros import visualization as vis
from maptr_ros.bag.errors import BagError
from maptr_ros.bag.io import ReadReport, read_bag
from maptr_ros.bag.recorded_rig import rig_from_bag
from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES
from maptr_ros.camera.preprocess import lidar2img_matrix
from maptr_ros.camera.rig_calibration import RigCalibration
from maptr_ros.elements import MapElement
from maptr_ros.evaluation.plots import bev_picture
from maptr_ros.ros.camera_input import CameraInput
from maptr_ros.ros.images import InvalidMessageError
from maptr_ros.ros.messages import msg_to_elements, stamp_to_ns
from maptr_ros.ros.topics import (
    ELEMENTS_TOPIC,
    GT_TOPIC,
    IMAGE_INPUT_TYPES,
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
    score_threshold: float = 0.3,
    fps: float = 2.0,
    window_s: float = 0.25,
    progress: bool = True,
) -> RenderSummary:
    """Write ``out_dir/<video_name>`` (MP4, every output frame) and ``pictures`` PNGs spread
    over the drive (``frame_<i>.png``). Returns what was written."""
    import imageio.v2 as imageio

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rig = rig_from_bag(input_bag)
    summary = RenderSummary()
    reports = [ReadReport(Path(output_bag)), ReadReport(Path(input_bag))]
    outputs: list[tuple[int, list[MapElement]]] = []
    for message in read_bag(output_bag, [ELEMENTS_TOPIC], report=reports[0]):
        msg = message.decode()
        outputs.append((stamp_to_ns(msg.header.stamp), msg_to_elements(msg, rig.T_base_from_bev)))
    if not outputs:
        msg = f"bag {output_bag} has no {ELEMENTS_TOPIC} messages: nothing to render"
        raise BagError(msg)
    outputs.sort(key=lambda item: item[0])
    out_stamps = np.array([s for s, _ in outputs], dtype=np.int64)
    window = int(window_s * 1e9)
    camera_names = [c for c in CAMERA_NAMES if c in rig.cameras]
    camera_input = CameraInput(rig, (900, 1600))  # full resolution: pictures, not the network
    frames: dict[int, dict[str, tuple[np.ndarray, np.ndarray]]] = {
        i: {} for i in range(len(outputs))
    }
    best: dict[tuple[int, str], int] = {}
    gts: dict[int, tuple[int, list[MapElement]]] = {}
    for message in tqdm(
        read_bag(input_bag, report=reports[1]), desc="render: read", disable=not progress
    ):
        if message.topic == GT_TOPIC:
            msg = message.decode()
            stamp = stamp_to_ns(msg.header.stamp)
            i = nearest_stamp(out_stamps, stamp, window)
            if i is None:
                continue
            gap = abs(stamp - int(out_stamps[i]))
            if i not in gts or abs(gts[i][0] - int(out_stamps[i])) > gap:
                gts[i] = (stamp, msg_to_elements(msg, rig.T_base_from_bev))
            continue
        found = parse_camera_topic(message.topic, camera_names)
        if found is None:
            continue
        camera, kind = found
        try:
            decoded = message.decode()
            if kind == "info":
                camera_input.on_camera_info(camera, decoded)
                continue
            stamp = stamp_to_ns(decoded.header.stamp)
            i = nearest_stamp(out_stamps, stamp, window)
            if i is None:
                continue
            gap = abs(stamp - int(out_stamps[i]))
            if best.get((i, camera), window + 1) <= gap:
                continue
            input_type = IMAGE_INPUT_TYPES.get(message.msgtype, "raw")
            frame = camera_input.frame(camera, decoded, message.log_time_ns, input_type)
        except InvalidMessageError as exc:
            summary.problems.append(f"{message.topic}: {exc}")
            continue
        best[(i, camera)] = gap
        image_size = (frame.image.shape[1], frame.image.shape[0])
        lidar2img = lidar2img_matrix(
            frame.intrinsics, rig.T_camera_from_bev(camera), frame.camera_size, image_size
        )
        frames[i][camera] = (frame.image, lidar2img)
    spread = np.linspace(0, len(outputs) - 1, pictures) if pictures else np.zeros(0)
    chosen = set(spread.round().astype(int).tolist())
    video = out_dir / video_name
    with imageio.get_writer(video, fps=fps, codec="libx264", macro_block_size=1) as writer:
        for i, (_, preds) in enumerate(tqdm(outputs, desc="render: draw", disable=not progress)):
            picture = _frame_picture(
                preds, gts.get(i, (0, []))[1], frames[i], rig, score_threshold
            )
            writer.append_data(vis.pad_to_even(picture))
            if i in chosen:
                path = out_dir / f"frame_{i:03d}.png"
                vis.save_png(path, picture)
                summary.pictures.append(path)
    summary.frames, summary.video = len(outputs), video
    for report in reports:
        summary.problems.extend(report.problems)
    return summary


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
    mosaic = vis.camera_mosaic(drawn, CAMERA_NAMES, tile_width=TILE_WIDTH)
    return vis.side_by_side(mosaic, bev_picture(preds, gts, score_threshold))
