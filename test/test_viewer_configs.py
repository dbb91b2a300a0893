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
    assert MARKERS <= set(topics) and "/chairs" in topics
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
    setup = (CONFIG.parent / "setup.py").read_text(encoding="utf-8")
    for name in ("chair_perception.rviz", "foxglove_layout.json"):
        assert f"config/{name}" in setup
