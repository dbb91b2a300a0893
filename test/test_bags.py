"""Bags written to tmp_path and read back: our writer, rosbags' writer (both storages), damage."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Time
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Chunk, DataEnd
from mcap.stream_reader import StreamReader
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2

from chair_perception.errors import BagError
from chair_perception.io.bags import BagReader, BagWriter, message_class, type_name_of
from chair_perception.io.messages import pose_to_odometry
from chair_perception.io.pointcloud import make_cloud, read_xyz

S = 1_000_000_000


def _clock(ns: int) -> Clock:
    return Clock(clock=Time(sec=ns // S, nanosec=ns % S))


def write_sample(path: Path, n: int = 40, chunk_size: int = 1 << 20) -> Path:
    """/odom at 20 Hz, /clock with it, a small cloud every 4th step (out of order on purpose)."""
    with BagWriter(path, chunk_size=chunk_size) as w:
        for i in range(n):
            ns = 10 * S + i * S // 20
            w.write("/odom", pose_to_odometry(ns / S, [0.1 * i, 0, 0], [0, 0, 0, 1]), ns)
            w.write("/clock", _clock(ns), ns)
            if i % 4 == 0:
                pts = np.full((8, 3), float(i), np.float32)
                cloud = make_cloud({"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]})
                cloud.header.stamp = _clock(ns).clock
                w.write("/camera/points", cloud, ns - S // 100)  # slightly late log time
    return path


def test_message_class_and_type_name() -> None:
    assert message_class("sensor_msgs/msg/PointCloud2") is PointCloud2
    assert message_class("sensor_msgs/PointCloud2") is PointCloud2
    assert type_name_of(PointCloud2()) == "sensor_msgs/msg/PointCloud2"
    for bad in ("nope_msgs/msg/Thing", "sensor_msgs/msg/Nope", "garbage"):
        with pytest.raises(BagError):
            message_class(bad)


def test_round_trip(tmp_path: Path) -> None:
    bag = write_sample(tmp_path / "rec")
    assert (bag / "metadata.yaml").is_file() and (bag / "rec_0.mcap").is_file()
    with BagReader(bag) as r:
        assert r.problems == []
        assert r.topics == {
            "/odom": "nav_msgs/msg/Odometry",
            "/clock": "rosgraph_msgs/msg/Clock",
            "/camera/points": "sensor_msgs/msg/PointCloud2",
        }
        assert r.message_count == 90
        msgs = list(r.messages())
        stamps = [m.stamp_ns for m in msgs]
        assert stamps == sorted(stamps) and len(msgs) == 90
        assert r.start_ns == stamps[0] and r.end_ns == stamps[-1]
        clouds = [r.deserialize(m) for m in msgs if m.topic == "/camera/points"]
        assert len(clouds) == 10
        np.testing.assert_array_equal(read_xyz(clouds[1]), np.full((1, 8, 3), 4.0))
        late = list(r.messages(start_ns=stamps[-1]))
        assert late and all(m.stamp_ns == stamps[-1] for m in late)


def test_topic_selection_notes_missing(tmp_path: Path) -> None:
    bag = write_sample(tmp_path / "rec")
    r = BagReader(bag, topics=["/odom", "/nothing"])
    assert set(r.topics) == {"/odom"} and r.message_count == 40
    assert {m.topic for m in r.messages()} == {"/odom"}
    assert any("/nothing" in p for p in r.problems)
    with pytest.raises(BagError, match="no readable messages"):
        BagReader(bag, topics=["/nothing"])


def test_metadata_yaml_is_rosbag2(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "q") as w:
        w.add_topic("/camera/points", "sensor_msgs/msg/PointCloud2",
                    offered_qos=[{"reliability": "best_effort", "depth": 5}])
        w.write("/camera/points", make_cloud({"x": [1.0], "y": [2.0], "z": [3.0]}), 5 * S)
    info = yaml.safe_load((tmp_path / "q" / "metadata.yaml").read_text())
    info = info["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["q_0.mcap"] and info["message_count"] == 1
    topic = info["topics_with_message_count"][0]
    assert topic["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
    r = BagReader(tmp_path / "q")
    assert r.offered_qos("/camera/points")[0]["reliability"] == "best_effort"
    assert r.offered_qos("/camera/points")[0]["depth"] == 5


def test_mcap_library_reads_it_with_crcs(tmp_path: Path) -> None:
    bag = write_sample(tmp_path / "rec", n=200, chunk_size=4096)
    path = bag / "rec_0.mcap"
    with path.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and len(summary.chunk_indexes) > 1
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert all(s.data for s in summary.schemas.values())  # Foxglove needs definitions
        assert reader.get_header().profile == "ros2"
        assert sum(1 for _ in reader.iter_messages()) == 450
    crcs, data_end = [], None
    with path.open("rb") as f:
        for rec in StreamReader(f, emit_chunks=True).records:
            if isinstance(rec, Chunk):
                crcs.append(rec.uncompressed_crc)
            elif isinstance(rec, DataEnd):
                data_end = rec
    assert crcs and all(c != 0 for c in crcs)
    assert data_end is not None and data_end.data_section_crc != 0
    with path.open("rb") as f:  # validates every chunk CRC and the data-section CRC
        assert sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages()) == 450


def test_rosbags_reads_it(tmp_path: Path) -> None:
    bag = write_sample(tmp_path / "rec")
    store = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([bag], default_typestore=store) as r:
        n = 0
        for conn, _, raw in r.messages():
            r.deserialize(raw, conn.msgtype)
            n += 1
    assert n == 90


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
def test_reads_rosbags_writer_output(tmp_path: Path, storage: StoragePlugin) -> None:
    store = get_typestore(Stores.ROS2_JAZZY)
    path = tmp_path / f"other_{storage.name.lower()}"
    with Writer(path, version=9, storage_plugin=storage) as w:
        odom = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=store)
        clock = w.add_connection("/clock", "rosgraph_msgs/msg/Clock", typestore=store)
        for i in range(30):
            ns = 3 * S + i * S // 10
            w.write(clock, ns, serialize_message(_clock(ns)))
            w.write(odom, ns, serialize_message(pose_to_odometry(ns / S, [i, 0, 0], [0, 0, 0, 1])))
    r = BagReader(path)
    assert r.problems == [] and r.message_count == 60
    msgs = list(r.messages())
    assert [m.stamp_ns for m in msgs] == sorted(m.stamp_ns for m in msgs)
    odoms = [r.deserialize(m) for m in msgs if m.topic == "/odom"]
    assert [o.pose.pose.position.x for o in odoms] == list(range(30))


def test_bare_mcap_file(tmp_path: Path) -> None:
    bag = write_sample(tmp_path / "rec")
    r = BagReader(bag / "rec_0.mcap")
    assert r.message_count == 90 and r.problems == []


def test_folder_without_metadata(tmp_path: Path) -> None:
    bag = write_sample(tmp_path / "rec")
    (bag / "metadata.yaml").unlink()
    r = BagReader(bag)
    assert r.message_count == 90 and any("metadata.yaml" in p for p in r.problems)


def test_truncated_mcap_salvages_the_first_part(tmp_path: Path) -> None:
    bag = write_sample(tmp_path / "rec", n=200, chunk_size=2048)
    data = (bag / "rec_0.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    r = BagReader(cut)
    msgs = list(r.messages())
    assert 0 < len(msgs) < 450 and r.message_count == len(msgs)
    assert [m.stamp_ns for m in msgs] == sorted(m.stamp_ns for m in msgs)
    assert any("truncated" in p for p in r.problems)
    assert msgs[0].stamp_ns == 10 * S - S // 100  # the beginning is there
    r.deserialize(msgs[-1])


def test_corrupt_chunk_is_skipped(tmp_path: Path) -> None:
    bag = write_sample(tmp_path / "rec", n=200, chunk_size=2048)
    path = bag / "rec_0.mcap"
    with path.open("rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes  # type: ignore[union-attr]
    target = sorted(chunks, key=lambda c: c.chunk_start_offset)[2]
    data = bytearray(path.read_bytes())
    middle = target.chunk_start_offset + target.chunk_length // 2
    data[middle:middle + 16] = bytes(16)
    path.write_bytes(bytes(data))
    r = BagReader(bag)
    msgs = list(r.messages())
    assert 0 < len(msgs) < 450
    assert any("damaged chunk" in p for p in r.problems)


def test_unknown_types_are_skipped(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "u") as w:
        w.write_raw("/weird", "fake_msgs/msg/Thing", b"\x00\x01\x00\x00", S)
        w.write("/clock", _clock(S), S)
    r = BagReader(tmp_path / "u")
    assert set(r.topics) == {"/clock"}
    assert any("fake_msgs/msg/Thing" in p for p in r.problems)
    with pytest.raises(BagError, match="no readable messages"):
        BagReader(tmp_path / "u", topics=["/weird"])


@pytest.mark.parametrize("kind", ["missing", "garbage", "empty_file", "empty_dir", "no_messages"])
def test_unreadable_is_one_line_bag_error(tmp_path: Path, kind: str) -> None:
    path = tmp_path / "x"
    if kind == "garbage":
        path = tmp_path / "x.mcap"
        path.write_bytes(b"this is not a bag\n" * 50)
    elif kind == "empty_file":
        path.write_bytes(b"")
    elif kind == "empty_dir":
        path.mkdir()
    elif kind == "no_messages":
        BagWriter(path).close()
    with pytest.raises(BagError) as info:
        BagReader(path)
    text = str(info.value)
    assert text and "\n" not in text and str(path) in text


def test_writer_refuses_to_overwrite(tmp_path: Path) -> None:
    bag = write_sample(tmp_path / "rec")
    with pytest.raises(BagError, match="exists"):
        BagWriter(bag)
    with BagWriter(bag, overwrite=True) as w:
        w.write("/clock", _clock(S), S)
    assert BagReader(bag).message_count == 1
    other = tmp_path / "notabag"
    other.mkdir()
    (other / "precious.txt").write_text("keep me")
    with pytest.raises(BagError, match="not a recording"):
        BagWriter(other, overwrite=True)
    assert (other / "precious.txt").exists()


def test_writer_rejects_a_second_type_on_a_topic(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "t") as w:
        w.write("/a", _clock(S), S)
        with pytest.raises(BagError, match="cannot also record"):
            w.write("/a", pose_to_odometry(1.0, [0, 0, 0], [0, 0, 0, 1]), S)
    with pytest.raises(BagError, match="closed"):
        w.write("/a", _clock(S), S)


@pytest.mark.parametrize(
    ("verb", "argv", "words"),
    [
        ("play", ["{missing}"], "no such file"),
        ("play", ["{bag}", "--rate", "0"], "--rate"),
        ("play", ["{bag}", "--start-offset", "-1"], "--start-offset"),
        ("play", ["{bag}", "--remap", "/a/b"], "FROM:=TO"),
        ("play", ["{bag}", "--domain-id", "999"], "--domain-id"),
        ("record", ["{bag}"], "exists already"),
        ("record", ["{new}", "--duration", "-2"], "--duration"),
    ],
)
def test_play_and_record_reject_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], verb: str, argv: list[str], words: str
) -> None:
    import argparse
    import importlib

    bag = write_sample(tmp_path / "rec", n=2)
    module = importlib.import_module(f"chair_perception.tools.{verb}")
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    values = {"bag": str(bag), "missing": str(tmp_path / "nope"), "new": str(tmp_path / "new")}
    args = parser.parse_args([a.format(**values) for a in argv])
    assert module.run(args) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1


def test_definitions_for_types_the_typestore_lacks() -> None:
    """Types rosbags does not ship are described from the installed rclpy classes."""
    from chair_perception.io.bags import _register_from_rclpy

    store = get_typestore(Stores.EMPTY)
    _register_from_rclpy(store, "visualization_msgs/msg/MarkerArray")
    text, _ = store.generate_msgdef("visualization_msgs/msg/MarkerArray", ros_version=2)
    assert text.startswith("visualization_msgs/Marker[] markers")
    assert "MSG: geometry_msgs/Pose" in text and "bool frame_locked" in text
