"""Parameter files given on top of the nodes' own (``--params``): a name no node declares is
refused by the offline tools with the nearest declared name, and every shipped file names only
parameters its node declares."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from chair_perception.errors import ConfigError
from chair_perception.nodes.parameter_names import any_node_declares, graph_parameter_names
from chair_perception.tools.detect import check_parameter_names, load_pipeline_config

CONFIG = Path(__file__).resolve().parents[1] / "config"
KNOWN = graph_parameter_names(("leg", "seat", "back"))


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "p.yaml"
    path.write_text(text)
    return path


def test_every_shipped_file_names_only_parameters_its_node_declares() -> None:
    graph = yaml.safe_load((CONFIG / "graph.yaml").read_text())
    files = {n["name"]: n["params"] for n in graph["nodes"]}
    files["bag_player"] = ["bag_player.yaml"]
    for node, names in files.items():
        for name in names:
            doc = yaml.safe_load((CONFIG / name).read_text())
            # Each file's /** block is read as that node's own block.
            check_parameter_names({node: doc["/**"]}, name, {node: KNOWN[node]})


def test_a_misspelt_parameter_is_refused_with_the_nearest_name(tmp_path: Path) -> None:
    path = _write(tmp_path, "structure_verifier:\n  ros__parameters:\n"
                            "    seat_support_hidden_weight: 0.0\n")
    with pytest.raises(ConfigError, match=r"node 'structure_verifier' has no parameter "
                                          r"'seat_support_hidden_weight'; did you mean "
                                          r"'seat_hidden_weight'\?"):
        load_pipeline_config([path])
    path = _write(tmp_path, "/**:\n  ros__parameters:\n    support_max_wieght: 2.78\n")
    with pytest.raises(ConfigError, match="no node of the graph has parameter "
                                          "'support_max_wieght'; did you mean "
                                          "'support_max_weight'"):
        load_pipeline_config([path])


def test_names_of_other_nodes_nested_names_and_ros_parameters_pass(tmp_path: Path) -> None:
    path = _write(tmp_path, (
        "/**:\n  ros__parameters:\n    use_sim_time: true\n    rate: 2.0\n"  # bag_player's
        "camera_sim:\n  ros__parameters:\n    camera:\n      sigma0_m: 0.002\n"
        "my_driver:\n  ros__parameters:\n    anything: 1\n"                  # not our node
        "part_filter_leg:\n  ros__parameters:\n    num_particles: 100\n"
        "    qos_overrides:\n      /voxels:\n        subscription:\n          depth: 2\n"))
    cfg = load_pipeline_config([path])
    assert cfg.part_filters[0].num_particles == 100
    assert any_node_declares("support_max_weight") and any_node_declares("camera.sigma0_m")
    assert not any_node_declares("vote_treshold")
    path = _write(tmp_path, "camera_sim:\n  ros__parameters:\n    camera:\n      sigma_0: 1\n")
    with pytest.raises(ConfigError, match=r"'camera\.sigma_0'"):
        load_pipeline_config([path])
