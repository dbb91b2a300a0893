"""The shipped rviz2 configuration and Foxglove layout name the graph's topics and frame."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from chair_perception.nodes.recorder import DEFAULT_TOPICS

CONFIG = Path(__file__).resolve().parents[1] / "config"
#: Published with the sensor-data QoS (best effort): a reliable subscriber never matches.
BEST_EFFORT_ONLY = {"/camera/points"}
MARKERS = {t for t in DEFAULT_TOPICS if t.endswith("/markers")}


def _rviz_displays() -> tuple[dict, list[dict]]:
    doc = yaml.safe_load((CONFIG / "chair_perception.rviz").read_text(encoding="utf-8"))
    manager = doc["Visualization Manager"]
    return manager, manager["Displays"]


def test_rviz_config_shows_every_marker_topic_in_the_odom_frame() -> None:
    from chair_perception.nodes.structure_verifier import VerifierNodeConfig

    manager, displays = _rviz_displays()
    assert manager["Global Options"]["Fixed Frame"] == VerifierNodeConfig().frame_id == "odom"
    topics = {}
    for d in displays:
        assert d["Class"].startswith("rviz_default_plugins/"), d["Class"]
        if "Topic" in d:
            topics[d["Topic"]["Value"]] = d
    assert set(topics) <= set(DEFAULT_TOPICS), set(topics) - set(DEFAULT_TOPICS)
    assert MARKERS <= set(topics) and "/chairs" in topics and "/camera/points" in topics
    for name, d in topics.items():
        if name in BEST_EFFORT_ONLY:
            assert d["Topic"]["Reliability Policy"] == "Best Effort", name


def test_foxglove_layout_names_the_graphs_topics_and_its_panels() -> None:
    layout = json.loads((CONFIG / "foxglove_layout.json").read_text(encoding="utf-8"))
    panels = layout["configById"]

    def leaves(node):
        if isinstance(node, str):
            yield node
        else:
            yield from leaves(node["first"])
            yield from leaves(node["second"])

    assert set(leaves(layout["layout"])) == set(panels)
    (scene,) = [v for k, v in panels.items() if k.startswith("3D!")]
    assert scene["followTf"] == "odom"
    assert set(scene["topics"]) <= set(DEFAULT_TOPICS)
    assert MARKERS <= set(scene["topics"]) and "/chairs" in scene["topics"]
    assert panels["RawMessages!chairs"]["topicPath"] == "/chairs"


def test_the_viewer_configs_are_installed() -> None:
    """setup.py's data_files put both into share/chair_perception/config (read from the
    file's syntax tree, not its text)."""
    import ast

    tree = ast.parse((CONFIG.parent / "setup.py").read_text(encoding="utf-8"))
    (call,) = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
               and getattr(n.func, "id", "") == "setup"]
    (data_files,) = [k.value for k in call.keywords if k.arg == "data_files"]
    installed = set()
    for entry in data_files.elts:
        target, files = entry.elts
        if "config" in ast.unparse(target) and "models" not in ast.unparse(target):
            installed |= {c.value for c in ast.walk(files) if isinstance(c, ast.Constant)}
    assert {"config/chair_perception.rviz", "config/foxglove_layout.json"} <= installed
    for name in installed - {"config/*.yaml"}:
        assert (CONFIG.parent / name).is_file(), name
