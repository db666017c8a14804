"""Bag tools: convert, independent readers, offline, replay through the live node, regress,
and damaged bags."""

from __future__ import annotations

import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from maptr_ros.bag.convert import convert
from maptr_ros.bag.errors import BagError
from maptr_ros.bag.io import BagWriter, ReadReport, read_bag
from maptr_ros.bag.offline import run_offline
from maptr_ros.bag.regress import regress
from maptr_ros.bag.replay import replay
from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES
from maptr_ros.runtime.predictor import Predictor

SYNTH_VERSION = "v1.0-synth"
NUM_SAMPLES = 6  # a 3 s scene at 2 Hz
#: The node's synchroniser in lockstep: every set waits for all six cameras, however late an
#: image comes on a loaded machine (with the default timeout a late camera is left out of
#: its set, which the golden comparison would call a regression).
EVERY_CAMERA = {"camera_timeout": 60.0, "min_cameras": 6}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("synth") / "data"
    command = [
        str(Path(sys.prefix) / "bin" / "maptr-synth"), "--out", str(root), "--scenes", "1",
        "--val-scenes", "0", "--seed", "5", "--image-scale", "0.2", "--scene-seconds", "3",
        "--quiet",
    ]  # fmt: skip
    subprocess.run(command, check=True)
    return root


@pytest.fixture(scope="module")
def bag(dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("bags") / "scene"
    assert convert(dataset, SYNTH_VERSION, out, progress=False) == NUM_SAMPLES
    return out


@pytest.fixture(scope="module")
def checkpoint(small_checkpoint: Path) -> Path:
    return small_checkpoint


@pytest.fixture(scope="module")
def golden(bag: Path, checkpoint: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("golden") / "golden"
    predictor = Predictor(checkpoint, device="cpu", precision="fp32")
    summary = run_offline(bag, predictor, out, score_threshold=0.0, progress=False)
    assert summary["sets_processed"] == NUM_SAMPLES and not summary["problems"]
    return out


def expected_counts() -> dict[str, int]:
    counts = {"/tf_static": 1, "/tf": NUM_SAMPLES, "/hd_map/gt": NUM_SAMPLES}
    for camera in CAMERA_NAMES:
        counts[f"/{camera}/image_raw/compressed"] = NUM_SAMPLES
        counts[f"/{camera}/camera_info"] = NUM_SAMPLES
    return counts


def test_converted_bag_reads_back_with_independent_readers(bag: Path) -> None:
    from mcap_ros2.reader import read_ros2_messages

    mcap_counts: Counter[str] = Counter()
    for message in read_ros2_messages(str(next(bag.glob("*.mcap")))):
        mcap_counts[message.channel.topic] += 1
        assert message.ros_msg is not None  # decoded from the bag's own schema
        if message.channel.topic == "/hd_map/gt":
            assert message.ros_msg.header.frame_id == "base_link"
    assert dict(mcap_counts) == expected_counts()

    report = ReadReport(bag)
    messages = list(read_bag(bag, report=report))
    assert report.ok and report.counts == expected_counts() and report.out_of_order == 0
    for message in messages:
        message.decode()  # every message decodes with the ROS classes too
    gts = [m.decode() for m in messages if m.topic == "/hd_map/gt"]
    assert all(g.elements for g in gts) and all(g.model_id == "ground_truth" for g in gts)


def test_convert_writes_the_ego_pose_of_every_camera_frame_before_the_images(
    tmp_path: Path,
) -> None:
    """Sweeps included, quaternions as stored, each pose before the images of its time: what
    the node differences into its can_bus (velocity, yaw) when it replays the bag."""
    from nuscenes_tiny import VERSION, write_dataset

    from maptr_ros.can_bus import GRAVITY
    from maptr_ros.ros.ego_pose import CanBusInput
    from maptr_ros.ros.messages import stamp_to_ns
    from maptr_ros.ros.tf_buffer import TransformBuffer

    yaw, step = 0.3, 5.0  # 5 m per key frame, 0.5 s apart: 10 m/s
    root = write_dataset(tmp_path / "tiny", num_samples=3, yaw=yaw, step=step, sweeps=2,
                         image_size=(320, 180))  # fmt: skip
    out = tmp_path / "bag"
    assert convert(root, VERSION, out, progress=False) == 3
    report = ReadReport(out)
    messages = list(read_bag(out, report=report))
    assert report.ok and report.out_of_order == 0
    poses = [(m.decode().transforms[0], m.log_time_ns) for m in messages if m.topic == "/tf"]
    key_frames = [1_000_000 + i * 500_000 for i in range(3)]
    sweeps = [t + f + 1000 * c for t in key_frames[:2] for f in (166_666, 333_333)
              for c in range(6)]  # fmt: skip
    assert [stamp_to_ns(tf.header.stamp) for tf, _ in poses] == [
        t * 1000 for t in sorted(key_frames + sweeps)
    ]
    for tf, log_time in poses:
        assert (tf.header.frame_id, tf.child_frame_id) == ("map", "base_link")
        assert log_time == stamp_to_ns(tf.header.stamp)
        t = stamp_to_ns(tf.header.stamp) * 1e-9 - 1.0  # seconds since the first key frame
        np.testing.assert_allclose(
            [tf.transform.translation.x, tf.transform.translation.y],
            np.array([np.cos(yaw), np.sin(yaw)]) * step * t / 0.5,
            atol=0.05,  # the sweeps' camera offsets of up to 5 ms
        )
    negative = [tf for tf, _ in poses if tf.transform.rotation.w < 0]
    assert len(negative) == len(sweeps)  # the sweeps' quaternions keep their stored sign
    for image in (m for m in messages if m.topic.endswith("/compressed")):
        stamp = image.decode().header.stamp
        before = [tf for tf, t in poses if t <= image.log_time_ns]
        assert stamp_to_ns(before[-1].header.stamp) == stamp_to_ns(stamp)

    buffer = TransformBuffer()  # the node's view of the bag's /tf
    for m in messages:
        if m.topic == "/tf":
            buffer.add(m.decode())
    can_bus = CanBusInput(buffer, "base_link", ("map", "odom"))
    vectors = [can_bus.vector(t * 1000) for t in key_frames]
    np.testing.assert_allclose(vectors[-1][13:16], [2 * step, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(vectors[-1][7:10], [0.0, 0.0, GRAVITY], atol=1e-6)
    assert vectors[-1][16] == pytest.approx(yaw)
    assert can_bus.counters()["can_bus_fallback"] == 0


def test_sqlite3_storage(dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "sqlite"
    convert(dataset, SYNTH_VERSION, out, storage="sqlite3", raw_images=True, progress=False)
    assert list(out.glob("*.db3"))
    counts = ReadReport(out)
    list(read_bag(out, report=counts))
    assert counts.counts[f"/{CAMERA_NAMES[0]}/image_raw"] == NUM_SAMPLES


def test_offline_is_deterministic_and_regress_catches_a_shift(
    bag: Path, checkpoint: Path, golden: Path, tmp_path: Path
) -> None:
    predictor = Predictor(checkpoint, device="cpu", precision="fp32")
    again = tmp_path / "again"
    run_offline(bag, predictor, again, score_threshold=0.0, progress=False)
    same = regress(again, bag, golden, tolerance_m=1e-4)
    assert same.passed and len(same.frame_diffs) == NUM_SAMPLES
    assert max(d.max_shift_m for d in same.frame_diffs) < 1e-5

    shifted = tmp_path / "shifted"
    run_offline(bag, predictor, shifted, score_threshold=0.0, progress=False, debug_offset_m=1.0)
    report = regress(shifted, bag, golden, tolerance_m=0.1)
    assert not report.passed
    assert len(report.regressed_frames) == NUM_SAMPLES
    text = report.format()
    assert "regressed" in text and "FAIL" in text
    stamp = report.regressed_frames[0].stamp_ns * 1e-9
    assert f"{stamp:.3f}" in text  # the frames are named by their stamps


def test_regress_command_exit_codes_and_report(bag: Path, golden: Path, tmp_path: Path) -> None:
    script = str(Path(sys.prefix) / "bin" / "maptr-bag")
    report = tmp_path / "report.json"
    ok = subprocess.run(
        [script, "regress", str(golden), "--gt", str(bag), "--golden", str(golden),
         "--json", str(report)], capture_output=True, text=True,
    )  # fmt: skip
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "PASS" in ok.stdout and report.exists()
    too_high = subprocess.run(
        [script, "regress", str(golden), "--gt", str(bag), "--min-map", "101"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert too_high.returncode == 1 and "BELOW" in too_high.stdout
    missing = subprocess.run(
        [script, "regress", str(golden), "--gt", str(golden)], capture_output=True, text=True
    )
    assert missing.returncode == 2 and f"bag {golden} has no /" in missing.stderr


def test_replay_through_the_live_node_matches_golden(
    bag: Path, checkpoint: Path, golden: Path, tmp_path: Path
) -> None:
    recorded = tmp_path / "live"
    # rate 5 is faster than the node runs on a small machine: lockstep waits for its answers
    summary = replay(
        bag, rate=5.0, record=recorded, start_node=True, checkpoint=str(checkpoint),
        node_params={"score_threshold": 0.0, "input_qos": "reliable", "device": "cpu",
                     "precision": "fp32", "diagnostics_period": 0.2, **EVERY_CAMERA},
        linger_s=1.0, progress=False, node_log=tmp_path / "mapper.log", lockstep=True,
    )  # fmt: skip
    assert not summary.problems, summary.problems
    assert summary.published["/hd_map/gt"] == NUM_SAMPLES
    assert summary.recorded["/hd_map/elements"] == NUM_SAMPLES, (
        tmp_path / "mapper.log"
    ).read_text()
    assert summary.diagnostics["sets_dropped"] == "0"
    report = regress(recorded, bag, golden, tolerance_m=1e-3)
    assert report.passed, report.format()


def test_fast_replay_answers_or_counts_every_set(
    bag: Path, checkpoint: Path, tmp_path: Path
) -> None:
    """Not in lockstep: how many sets the node forms, answers or drops at rate 5 depends on
    the machine's load (a camera more than a set behind the others skips a set; the node's
    last diagnostics may come before its last answers). What holds on any machine: the
    node's books balance, it forms no set twice, and it answers each at most once, in order.
    """
    recorded = tmp_path / "fast"
    summary = replay(
        bag, rate=5.0, record=recorded, start_node=True, checkpoint=str(checkpoint),
        node_params={"input_qos": "reliable", "device": "cpu", "precision": "fp32",
                     "diagnostics_period": 0.2},
        linger_s=3.0, progress=False,
    )  # fmt: skip
    assert summary.published["/CAM_FRONT/image_raw/compressed"] == NUM_SAMPLES
    values = {k: int(v) for k, v in summary.diagnostics.items() if k.startswith("sets_")}
    # the node's last diagnostics account for every set it formed, one in flight included
    accounted = values["sets_processed"] + values["sets_dropped"] + values["sets_in_flight"]
    assert accounted + int(summary.diagnostics["inference_errors"]) == values["sets_formed"]
    assert values["sets_formed"] <= NUM_SAMPLES
    from maptr_ros.ros.messages import stamp_to_ns

    stamps = [
        stamp_to_ns(m.decode().header.stamp) for m in read_bag(recorded, ["/hd_map/elements"])
    ]
    assert len(stamps) == summary.recorded["/hd_map/elements"]
    assert 0 < len(stamps) <= NUM_SAMPLES and stamps == sorted(set(stamps)), stamps


def test_truncated_bag_names_the_file_and_keeps_what_it_can(
    dataset: Path, checkpoint: Path, tmp_path: Path
) -> None:
    bag = tmp_path / "raw"  # raw images: a bag of several chunks, so that some survive
    convert(dataset, SYNTH_VERSION, bag, raw_images=True, progress=False)
    damaged = tmp_path / "damaged"
    damaged.mkdir()
    source = next(bag.glob("*.mcap"))
    data = source.read_bytes()
    (damaged / source.name).write_bytes(data[: int(len(data) * 0.6)])
    (damaged / "metadata.yaml").write_text((bag / "metadata.yaml").read_text())
    report = ReadReport(damaged)
    messages = list(read_bag(damaged, report=report))
    assert 0 < len(messages) < sum(expected_counts().values())
    assert all(m.topic != "/CAM_FRONT/image_raw/compressed" for m in messages)
    assert report.problems and source.name in " ".join(report.problems)

    predictor = Predictor(checkpoint, device="cpu", precision="fp32")
    summary = run_offline(damaged, predictor, tmp_path / "out", progress=False)
    assert 0 < summary["sets_processed"] < NUM_SAMPLES
    assert summary["problems"]

    script = str(Path(sys.prefix) / "bin" / "maptr-bag")
    result = subprocess.run(
        [script, "offline", str(damaged), "--checkpoint", str(checkpoint), "--out",
         str(tmp_path / "out2")], capture_output=True, text=True,
    )  # fmt: skip
    assert result.returncode == 1 and source.name in result.stderr
    assert "Traceback" not in result.stderr


def test_bad_bags_give_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="does not exist"):
        list(read_bag(tmp_path / "nothing"))
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 64)
    with pytest.raises(BagError, match=r"garbage\.mcap"):
        list(read_bag(garbage))
    out = tmp_path / "unordered"
    from std_msgs.msg import String

    with BagWriter(out) as writer:
        for t in (3, 1, 2):
            writer.write("/chatter", String(data=str(t)), t * 1_000_000_000)
        widget = ("int32 value", "RIHS01_" + "0" * 64)
        writer.write_cdr("/custom", "acme_msgs/msg/Widget", bytes(8), 4 * 10**9, msgdef=widget)
    report = ReadReport(out)
    messages = list(read_bag(out, report=report))
    assert [m.decode().data for m in messages if m.topic == "/chatter"] == ["1", "2", "3"]
    with pytest.raises(BagError, match="acme_msgs/msg/Widget"):
        next(m for m in messages if m.topic == "/custom").decode()


#: The tracker's published-tracks rules (docs/node.md#element-ids), as node parameters.
TRACKS = {"tracking_birth_hits": 2, "tracking_death_misses": 8, "tracking_hold_misses": 7,
          "tracking_smoothing": 0.3, "tracking_publish_tentative": False}  # fmt: skip


def test_the_live_node_s_tracks_are_the_offline_tracks(
    bag: Path, checkpoint: Path, tmp_path: Path
) -> None:
    """Online equals offline for the tracker too: held, smoothed and delayed elements and
    their ids, in ``map`` (the converted bag's fixed frame)."""
    from maptr_ros.tracking import rules_from_text

    rules = rules_from_text([f"{k.removeprefix('tracking_')}={v}" for k, v in TRACKS.items()])
    offline = tmp_path / "offline"
    predictor = Predictor(checkpoint, device="cpu", precision="fp32")
    summary = run_offline(
        bag, predictor, offline, score_threshold=0.0, progress=False, tracking=rules,
        tracking_frame="map",
    )  # fmt: skip
    assert summary["tracking_no_tf"] == 0 and summary["tracking_ids_issued"] > 0
    recorded = tmp_path / "live"
    replayed = replay(
        bag, rate=5.0, record=recorded, start_node=True, checkpoint=str(checkpoint),
        node_params={"score_threshold": 0.0, "input_qos": "reliable", "device": "cpu",
                     "precision": "fp32", "tracking_frame": "map", **TRACKS, **EVERY_CAMERA},
        linger_s=1.0, progress=False, node_log=tmp_path / "mapper.log", lockstep=True,
    )  # fmt: skip
    assert not replayed.problems, replayed.problems
    assert replayed.recorded["/hd_map/elements"] == NUM_SAMPLES
    report = regress(recorded, bag, offline, tolerance_m=1e-3)
    assert report.passed, report.format()

    def ids(path: Path) -> list[list[tuple[int, int]]]:
        msgs = [m.decode() for m in read_bag(path, ["/hd_map/elements"])]
        msgs.sort(key=lambda m: (m.header.stamp.sec, m.header.stamp.nanosec))
        return [sorted((e.id, e.class_id) for e in m.elements) for m in msgs]

    offline_ids = ids(offline)
    assert ids(recorded) == offline_ids
    assert offline_ids[0] == [] and all(offline_ids[1:])  # elements from their second set
    assert all(i for frame in offline_ids for i, _ in frame)  # every published id given


SAMPLE_BAG = Path(__file__).parent / "data" / "sample_scene"


def test_shipped_sample_bag_is_complete() -> None:
    report = ReadReport(SAMPLE_BAG)
    messages = list(
        read_bag(SAMPLE_BAG, ["/hd_map/gt", "/CAM_FRONT/image_raw/compressed"], report)
    )
    assert report.ok
    assert report.counts == {"/hd_map/gt": 40, "/CAM_FRONT/image_raw/compressed": 40}
    gts = [m.decode() for m in messages if m.topic == "/hd_map/gt"]
    assert sum(len(g.elements) for g in gts) / len(gts) >= 5


def test_render_draws_every_output_frame(bag: Path, golden: Path, tmp_path: Path) -> None:
    from maptr_ros.bag.output_video import render_outputs

    summary = render_outputs(golden, bag, tmp_path / "render", pictures=2, progress=False)
    assert summary.frames == NUM_SAMPLES and not summary.problems
    assert summary.video.stat().st_size > 10_000
    assert [p.name for p in summary.pictures] == [
        "frame_000.png",
        f"frame_{NUM_SAMPLES - 1:03d}.png",
    ]
    import imageio.v2 as imageio

    picture = imageio.imread(summary.pictures[0])
    assert picture.shape[1] > 3 * 320  # the camera mosaic and the BEV beside it
    with imageio.get_reader(summary.video) as reader:
        assert sum(1 for _ in reader) == NUM_SAMPLES
    with pytest.raises(BagError, match="nothing to render"):
        render_outputs(bag, bag, tmp_path / "none", progress=False)


GOLDEN_BAG = Path(__file__).parent / "data" / "sample_scene_golden"


@pytest.mark.timeout(900)
def test_sample_bag_through_the_live_node_matches_the_shipped_golden(tmp_path: Path) -> None:
    """CI's release check: the shipped model in the live node, at rate 1 in lockstep (every
    set answered however loaded the machine), against the golden outputs committed with it
    (``scripts/make_sample_bag.sh``); then a perturbed node fails."""
    from maptr_ros.runtime.predictor import default_checkpoint

    model = default_checkpoint()
    assert model.is_file() and GOLDEN_BAG.is_dir(), "the shipped model and its golden bag"
    params = {"input_qos": "reliable", "device": "cpu", "precision": "fp32", **EVERY_CAMERA}
    runs = {}
    for name, offset in (("live", 0.0), ("shifted", 0.5)):
        recorded = tmp_path / name
        summary = replay(
            SAMPLE_BAG, rate=1.0, record=recorded, start_node=True, checkpoint=str(model),
            node_params={**params, "debug_offset_m": offset}, linger_s=1.0, progress=False,
            node_log=tmp_path / f"{name}.log", lockstep=True,
        )  # fmt: skip
        assert not summary.problems, summary.problems
        assert summary.published["/hd_map/gt"] == 40
        assert summary.recorded["/hd_map/elements"] == 40
        runs[name] = regress(recorded, SAMPLE_BAG, GOLDEN_BAG, tolerance_m=0.01)
    live, shifted = runs["live"], runs["shifted"]
    assert live.passed, live.format() + (tmp_path / "live.log").read_text()
    assert live.frames == 40
    assert not shifted.passed
    text = shifted.format()
    assert "FAIL" in text and shifted.regressed_frames
    first_stamp = min(d.stamp_ns for d in shifted.regressed_frames)
    assert f"{first_stamp * 1e-9:.3f}" in text  # the table names the frames


def test_camera_topics_parse_from_the_shared_patterns():
    from maptr_ros.ros.topics import parse_camera_topic

    cams = ("CAM_FRONT", "CAM_BACK")
    assert parse_camera_topic("/CAM_FRONT/image_raw", cams) == ("CAM_FRONT", "image")
    assert parse_camera_topic("/CAM_BACK/image_raw/compressed", cams) == ("CAM_BACK", "image")
    assert parse_camera_topic("/CAM_BACK/camera_info", cams) == ("CAM_BACK", "info")
    assert parse_camera_topic("/CAM_FRONT_LEFT/image_raw", cams) is None
    assert parse_camera_topic("/CAM_FRONT/image_rect", cams) is None
    assert parse_camera_topic("/hd_map/elements", cams) is None


def test_a_bag_recorded_before_a_field_was_added_still_reads(tmp_path: Path) -> None:
    """``MapElement`` without its ``id`` (as the shipped sample bag recorded it): the bag's
    own definition decodes it, the id is 0, and the bytes republished are today's layout."""
    from maptr_msgs.msg import MapElementArray
    from rclpy.serialization import deserialize_message
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from maptr_ros.bag.io import typestore

    current, _ = typestore().generate_msgdef("maptr_msgs/msg/MapElementArray")
    old = current.replace("uint32 id\n", "")
    assert old != current
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(old, "maptr_msgs/msg/MapElementArray"))
    types = store.types
    Point, Element = types["geometry_msgs/msg/Point"], types["maptr_msgs/msg/MapElement"]
    header = types["std_msgs/msg/Header"](types["builtin_interfaces/msg/Time"](7, 5), "base_link")
    element = Element(2, "boundary", 0.75, False, [Point(1.0, 2.0, 0.0), Point(3.0, 4.0, 0.5)])
    msg = types["maptr_msgs/msg/MapElementArray"](header, "m", ["CAM_FRONT"], 12.5, [element])
    data = store.serialize_cdr(msg, "maptr_msgs/msg/MapElementArray")
    bag = tmp_path / "old"
    with BagWriter(bag) as writer:
        rihs = store.hash_rihs01("maptr_msgs/msg/MapElementArray")
        writer.write_cdr(
            "/hd_map/gt", "maptr_msgs/msg/MapElementArray", data, 1, msgdef=(old, rihs)
        )
    (message,) = read_bag(bag)
    for decoded in (message.decode(), deserialize_message(message.current_cdr(), MapElementArray)):
        assert decoded.header.stamp.sec == 7 and decoded.header.frame_id == "base_link"
        assert decoded.cameras == ["CAM_FRONT"] and decoded.inference_ms == 12.5
        (e,) = decoded.elements
        assert (e.id, e.class_id, e.label, e.score, e.closed) == (0, 2, "boundary", 0.75, False)
        assert [(p.x, p.y, p.z) for p in e.points] == [(1.0, 2.0, 0.0), (3.0, 4.0, 0.5)]
    assert message.current_cdr() != message.data  # today's layout has the id's 4 bytes


def test_offline_refuses_a_bad_tracking_rule_in_one_line(tmp_path: Path) -> None:
    script = str(Path(sys.prefix) / "bin" / "maptr-bag")
    command = [script, "offline", str(SAMPLE_BAG), "--out", str(tmp_path / "out"),
               "--tracking", "birth_hits=2", "--tracking", "hold=3"]  # fmt: skip
    result = subprocess.run(command, capture_output=True, text=True)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "tracking rule 'hold=3'" in result.stderr and len(result.stderr.splitlines()) == 1
    assert not (tmp_path / "out").exists()
