"""The launcher: graph files, the plan for --bag / --scene, and how a run ends."""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

import pytest

from chair_perception.errors import ConfigError
from chair_perception.tools import cli, launch


def _args(**kw) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    launch.add_arguments(parser)
    ns = parser.parse_args([])
    for k, v in kw.items():
        setattr(ns, k, v)
    return ns


def test_default_graph_has_the_five_kinds_of_node():
    specs = launch.load_graph(launch.config_dir() / "graph.yaml")
    kinds = {s.executable for s in specs}
    assert {"camera_sim", "voxel_preprocessor", "part_filter", "structure_verifier"} <= kinds
    assert sum(s.executable == "part_filter" for s in specs) == 3
    assert [s.name for s in specs if s.source] == ["camera_sim"]


def test_bag_replaces_the_simulator_and_turns_on_sim_time(tmp_path):
    bag = tmp_path / "rec"
    bag.mkdir()
    specs = launch.plan(_args(bag=str(bag), rate=2.0))
    assert specs[0].executable == "bag_player"
    assert "camera_sim" not in {s.executable for s in specs}
    assert f"bag:={bag.resolve()}" in specs[0].command()
    assert f"wait_for_subscribers_s:={launch.BAG_WAIT_S}" in specs[0].command()
    for s in specs[1:]:
        assert "use_sim_time:=true" in s.command()


def test_a_recorded_bag_plays_once_the_recorder_takes_the_chairs(tmp_path):
    bag = tmp_path / "rec"
    bag.mkdir()
    player = launch.plan(_args(bag=str(bag), record=str(tmp_path / "out")))[0]
    assert "wait_for_topics:=[/camera/points,/odom,/chairs]" in player.command()
    assert "recorder" in next(a for a in player.command() if a.startswith("wait_for_nodes"))
    unrecorded = launch.plan(_args(bag=str(bag)))[0]
    assert "wait_for_topics:=[/camera/points,/odom]" in unrecorded.command()


def test_a_replay_waits_for_the_graph_unless_realtime(tmp_path):
    """``launch --bag`` holds each cloud until the verifier's /chairs answers the one
    before; ``--realtime`` plays on the recording's clock; a graph without a verifier has
    nothing to wait for."""
    bag = tmp_path / "rec"
    bag.mkdir()
    assert "pace_topic:=/chairs" in launch.plan(_args(bag=str(bag)))[0].command()
    realtime = launch.plan(_args(bag=str(bag), realtime=True))[0]
    assert not any(a.startswith("pace_topic") for a in realtime.command())
    graph = tmp_path / "graph.yaml"
    graph.write_text("nodes:\n  - {name: camera_sim, executable: camera_sim, source: true}\n"
                     "  - {name: voxel_preprocessor, executable: voxel_preprocessor}\n")
    player = launch.plan(_args(graph=str(graph), bag=str(bag)))[0]
    assert not any(a.startswith("pace_topic") for a in player.command())


def test_scene_and_record(tmp_path):
    specs = launch.plan(_args(scene="cafeteria", record=str(tmp_path / "out")))
    sim = next(s for s in specs if s.source)
    assert "scene:=cafeteria" in sim.command()
    assert specs[-1].executable == "recorder"


def test_every_node_gets_its_parameter_file_and_name():
    for s in launch.plan(_args()):
        cmd = s.command()
        assert f"__node:={s.name}" in cmd
        assert all(str(p) in cmd for p in s.params)


def test_params_files_reach_every_node_after_its_own(tmp_path):
    extra = tmp_path / "faster.yaml"
    extra.write_text("/**:\n  ros__parameters:\n    support_max_weight: 2.78\n")
    specs = launch.plan(_args(scene="cafeteria", record=str(tmp_path / "out"),
                              params=[str(extra)]))
    for s in specs:
        cmd = s.command()
        files = [cmd[i + 1] for i, a in enumerate(cmd) if a == "--params-file"]
        assert files[-1] == str(extra), s.name
        assert files[:-1] == [str(p) for p in s.params[:-1]]
    with pytest.raises(ConfigError, match=r"missing\.yaml"):
        launch.plan(_args(params=[str(tmp_path / "missing.yaml")]))
    typo = tmp_path / "typo.yaml"
    typo.write_text("part_filter_seat:\n  ros__parameters:\n    num_particle: 100\n")
    with pytest.raises(ConfigError, match="'part_filter_seat' has no parameter 'num_particle'; "
                                          "did you mean 'num_particles'"):
        launch.plan(_args(params=[str(typo)]))


def test_the_realtime_file_bounds_the_support_and_nothing_else():
    from chair_perception.tools.detect import load_pipeline_config

    shipped = load_pipeline_config([])
    fast = load_pipeline_config([str(launch.config_dir() / "realtime.yaml")])
    assert shipped.preprocessor.support_max_weight == 0.0
    assert fast.preprocessor.support_max_weight == pytest.approx(2.78)
    assert fast.part_filters == shipped.part_filters and fast.verifier == shipped.verifier


def test_a_recordings_own_topics_are_played_as_the_graphs_inputs(tmp_path):
    """--cloud-topic / --odom-topic: the player remaps them onto /camera/points and /odom,
    moves a recorded topic of the input's name aside, and waits for the graph's inputs and
    nodes, not for a subscriber on every recorded topic."""
    from chair_perception.io.bags import BagReader, BagWriter

    sample = Path(__file__).resolve().parents[1] / "bags" / "single_chair_short"
    rec = tmp_path / "rec"
    with BagReader(sample) as reader, BagWriter(rec) as writer:
        for m in reader.messages():
            writer.write_raw(m.topic, m.type_name, m.data, m.stamp_ns)
            if m.topic in ("/camera/points", "/odom"):
                writer.write_raw({"/camera/points": "/depth/points"}.get(m.topic, "/base/odom"),
                                 m.type_name, m.data, m.stamp_ns)

    def player(**kw) -> list[str]:
        specs = launch.plan(_args(bag=str(rec), camera_mount="parameters", **kw))
        assert specs[0].name == "bag_player"
        return specs[0].command()

    plain = player()
    assert not any(a.startswith("remap:=") for a in plain)
    assert "wait_for_every_topic:=false" in plain
    assert "wait_for_topics:=[/camera/points,/odom]" in plain
    cmd = player(cloud_topic="/depth/points", odom_topic="base/odom")
    assert ("remap:=['/depth/points:=/camera/points','/camera/points:=/recorded/camera/points',"
            "'/base/odom:=/odom','/odom:=/recorded/odom']") in cmd
    with pytest.raises(ConfigError, match="no /scan topic"):
        player(cloud_topic="/scan")
    with pytest.raises(ConfigError, match="/odom holds nav_msgs/msg/Odometry, not "
                                          "sensor_msgs/msg/PointCloud2"):
        player(cloud_topic="/odom")
    with pytest.raises(ConfigError, match="is for a recording"):
        launch.plan(_args(cloud_topic="/depth/points"))


def test_a_recording_of_the_graph_has_only_its_inputs_played_again(tmp_path, capsys):
    """A recording of an earlier run (make demo, launch --record) holds the graph's outputs:
    the player plays the rest, so that the nodes' new /chairs, /parts/... and /diagnostics
    are the only ones on their topics."""
    from chair_perception.io.bags import BagReader, BagWriter

    sample = Path(__file__).resolve().parents[1] / "bags" / "single_chair_short"
    rec = tmp_path / "rec"
    outputs = {"/chairs": "geometry_msgs/msg/PoseArray",
               "/parts/leg/count": "std_msgs/msg/Float32MultiArray",
               "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray"}
    with BagReader(sample) as reader, BagWriter(rec) as writer:
        recorded = set(reader.topics)
        for m in reader.messages():
            writer.write_raw(m.topic, m.type_name, m.data, m.stamp_ns)
        for topic, type_name in outputs.items():
            writer.add_topic(topic, type_name, offered_qos=[])
    cmd = launch.plan(_args(bag=str(rec), camera_mount="parameters"))[0].command()
    played = [a for a in cmd if a.startswith("topics:=")]
    assert played == [f"topics:=[{','.join(repr(t) for t in sorted(recorded))}]"]
    assert "not playing the recording's /chairs, /diagnostics, /parts/leg/count" in (
        capsys.readouterr().err)
    # A recording without them: every topic is played, as before.
    plain = launch.plan(_args(bag=str(sample), camera_mount="parameters"))[0].command()
    assert not any(a.startswith("topics:=") for a in plain)

    # With the inputs the player makes: /tf for odom_from_tf, the camera_info beside depth
    # images for cloud_from_depth stay among the played topics.
    from test_tf_odometry import tf_recording

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import as_depth_images

    def with_outputs(src: Path, dst: Path) -> set[str]:
        with BagReader(src, typestore_types=True) as reader, BagWriter(dst) as writer:
            kept = set(reader.topics)
            for m in reader.messages():
                writer.write_raw(m.topic, m.type_name, m.data, m.stamp_ns)
            for topic, type_name in outputs.items():
                writer.add_topic(topic, type_name, offered_qos=[])
        return kept

    tf_recording(tmp_path / "tf")
    assert as_depth_images.main([str(sample), str(tmp_path / "depth")]) == 0
    for name, made in (("tf", "odom_from_tf:=/odom"),
                       ("depth", "cloud_from_depth:=/camera/depth/image_rect_raw")):
        kept = with_outputs(tmp_path / name, tmp_path / f"{name}_out")
        cmd = launch.plan(_args(bag=str(tmp_path / f"{name}_out"),
                                camera_mount="parameters"))[0].command()
        assert made in cmd
        assert [a for a in cmd if a.startswith("topics:=")] == [
            f"topics:=[{','.join(repr(t) for t in sorted(kept))}]"]
    assert "/tf" in with_outputs(tmp_path / "tf", tmp_path / "again")
    assert "/camera/depth/camera_info" in kept


def test_a_recording_with_odometry_only_on_tf_has_the_player_make_it(tmp_path):
    """No Odometry topic, a /tf: the player publishes /odom from /tf's odom -> robot
    transforms (odom_from_tf); a recorded /odom of another type moves aside."""
    from test_tf_odometry import tf_recording

    tf_recording(tmp_path / "a")
    tf_recording(tmp_path / "b", other_odom=True)
    a = launch.plan(_args(bag=str(tmp_path / "a"), camera_mount="parameters"))[0].command()
    assert "odom_from_tf:=/odom" in a and not any(x.startswith("remap:=") for x in a)
    b = launch.plan(_args(bag=str(tmp_path / "b"), camera_mount="parameters"))[0].command()
    assert "odom_from_tf:=/odom" in b and "remap:=['/odom:=/recorded/odom']" in b
    c = launch.plan(_args(bag=str(tmp_path / "a"), camera_mount="parameters",
                          odom_topic="/tf"))[0].command()
    assert "odom_from_tf:=/odom" in c
    # Depth images, no cloud: the player makes /camera/points from them.
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import as_depth_images

    sample = Path(__file__).resolve().parents[1] / "bags" / "single_chair_short"
    assert as_depth_images.main([str(sample), str(tmp_path / "d")]) == 0
    d = launch.plan(_args(bag=str(tmp_path / "d"), camera_mount="parameters"))[0].command()
    assert "cloud_from_depth:=/camera/depth/image_rect_raw" in d
    assert "cloud_from_depth_topic:=/camera/points" in d and "odom_from_tf:=/odom" not in d
    # ... also when the recording has its depth images on /camera/points: moved aside.
    from chair_perception.io.bags import BagReader, BagWriter

    with BagReader(tmp_path / "d") as reader, BagWriter(tmp_path / "on_points") as writer:
        for m in reader.messages():
            topic = {"/camera/depth/image_rect_raw": "/camera/points",
                     "/camera/depth/camera_info": "/camera/camera_info"}.get(m.topic, m.topic)
            writer.write_raw(topic, m.type_name, m.data, m.stamp_ns)
    e = launch.plan(_args(bag=str(tmp_path / "on_points"),
                          camera_mount="parameters"))[0].command()
    assert "cloud_from_depth:=/camera/points" in e
    assert "remap:=['/camera/points:=/recorded/camera/points']" in e
    with pytest.raises(ConfigError, match="live graph takes nav_msgs/Odometry"):
        launch.plan(_args(live=True, odom_topic="/tf"))


def test_a_robots_depth_images_feed_the_live_preprocessor():
    """launch --live --depth-topic: the preprocessor takes the images and the camera_info
    beside them; the recorder keeps them in place of the clouds; refused with --bag or
    with --cloud-topic."""
    specs = launch.plan(_args(live=True, depth_topic="/cam/depth/image_rect_raw"))
    pre = next(s for s in specs if s.executable == "voxel_preprocessor").command()
    assert "depth_images:=true" in pre
    assert "/camera/depth/image:=/cam/depth/image_rect_raw" in pre
    assert "/camera/depth/camera_info:=/cam/depth/camera_info" in pre
    others = [s.command() for s in specs if s.executable == "part_filter"]
    assert others and not any("depth_images:=true" in c for c in others)
    rec = launch.plan(_args(live=True, depth_topic="/cam/depth/image_rect_raw",
                            record="runs/x"))
    topics = next(a for a in next(s for s in rec if s.name == "recorder").command()
                  if a.startswith("topics:="))
    assert "/cam/depth/image_rect_raw" in topics and "/camera/points" not in topics
    with pytest.raises(ConfigError, match="one of them"):
        launch.plan(_args(live=True, depth_topic="/d/image", cloud_topic="/pts"))
    with pytest.raises(ConfigError, match="is for a robot"):
        launch.plan(_args(bag=str(Path(__file__).resolve().parents[1] / "bags" /
                                  "single_chair_short"), depth_topic="/d/image"))


def test_the_paper_file_is_taken_by_every_node_of_the_graph():
    paper = launch.config_dir() / "paper.yaml"
    specs = launch.plan(_args(params=[str(paper)]))  # its names are checked against the graph's
    assert all(s.params[-1] == paper for s in specs)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("nodes: 3", "'nodes' list"),
        ("nodes: []", "no nodes"),
        ("nodes:\n  - name: a\n", "executable"),
        ("nodes:\n  - {executable: x, params: [missing.yaml]}\n", "not found"),
        ("nodes:\n  - {executable: x}\n  - {executable: x}\n", "twice"),
        ("nodes: [", "not valid YAML"),
    ],
)
def test_bad_graph_files(tmp_path, text, match):
    path = tmp_path / "graph.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        launch.load_graph(path)


_SLEEPER = "import time\ntry:\n    time.sleep(60)\nexcept KeyboardInterrupt:\n    print('stopped')"


def _fake(name: str, code: str, source: bool = False) -> launch.NodeSpec:
    spec = launch.NodeSpec(name, "unused", [], {}, source)
    spec.command = lambda: [sys.executable, "-u", "-c", code]  # type: ignore[method-assign]
    return spec


def test_a_dying_node_ends_the_run_and_is_named():
    out = io.StringIO()
    specs = [
        _fake("sleeper", _SLEEPER),
        _fake("crasher", "import sys; print('bye'); sys.exit(3)"),
    ]
    code = launch.run_graph(specs, duration_s=30.0, domain_id=None, out=out)
    text = out.getvalue()
    assert code == 1
    assert "crasher exited with code 3" in text
    assert "[crasher] bye" in text


def test_time_limit_stops_every_node_cleanly():
    out = io.StringIO()
    code = launch.run_graph([_fake("a", _SLEEPER), _fake("b", _SLEEPER)], duration_s=1.0,
                            domain_id=None, out=out)
    assert code == 0, out.getvalue()
    assert out.getvalue().count("stopped") == 2
    assert "time limit" in out.getvalue()


def test_cli_lists_verbs_and_rejects_bad_launch_arguments(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    assert "launch" in capsys.readouterr().out
    assert cli.main(["launch", "--domain-id", "999"]) == 2
    assert "domain-id" in capsys.readouterr().err
    assert cli.main(["launch", "--bag", str(Path("/nonexistent/bag"))]) == 2


def test_interrupt_found_through_nested_system_errors() -> None:
    # Ctrl-C inside a numba kernel: SystemError <- SystemError <- KeyboardInterrupt.
    from chair_perception.nodes.common import _caused_by_interrupt

    def nested() -> SystemError:
        try:
            try:
                try:
                    raise KeyboardInterrupt
                except KeyboardInterrupt as k:
                    raise SystemError("unpickle") from k
            except SystemError as inner:
                raise SystemError("dispatcher") from inner
        except SystemError as outer:
            return outer

    assert _caused_by_interrupt(nested())
    assert not _caused_by_interrupt(SystemError("a real error"))
    loop = SystemError("loop")
    loop.__context__ = SystemError("back")
    loop.__context__.__context__ = loop
    assert not _caused_by_interrupt(loop)


def test_live_runs_the_graph_on_a_robots_own_topics(tmp_path):
    specs = launch.plan(_args(live=True, cloud_topic="depth/points", record=str(tmp_path / "o")))
    kinds = [s.executable for s in specs]
    assert "camera_sim" not in kinds and "bag_player" not in kinds
    pre = next(s for s in specs if s.executable == "voxel_preprocessor").command()
    assert pre[pre.index("/camera/points:=/depth/points") - 1] == "-r"
    assert "/odom:=" not in " ".join(pre)  # /odom is the robot's too
    assert not any("use_sim_time" in " ".join(s.command()) for s in specs)  # the wall clock
    recorder = " ".join(specs[-1].command())
    assert "topics:=[/depth/points,/odom,/clock," in recorder
    on_clock = launch.plan(_args(live=True, use_sim_time=True, odom_topic="/base/odom"))
    for s in on_clock:
        assert "use_sim_time:=true" in s.command()
        assert "/odom:=/base/odom" in s.command()
    still = launch.plan(_args(live=True, static_base=True))
    for s in still:
        has = "static_base:=true" in s.command()
        assert has == (s.executable in ("voxel_preprocessor", "structure_verifier"))
    with pytest.raises(ConfigError, match="--loop is for a recording"):
        launch.plan(_args(live=True, loop=True))
    with pytest.raises(ConfigError, match="--camera-mount is for a recording"):
        launch.plan(_args(live=True, camera_mount="floor"))
    with pytest.raises(ConfigError, match="--use-sim-time is for a robot"):
        launch.plan(_args(use_sim_time=True))
    with pytest.raises(ConfigError, match="or a robot"):
        launch.plan(_args(cloud_topic="/depth/points"))
