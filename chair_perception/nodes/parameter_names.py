"""The parameters each node of the graph declares, by node name, without starting a node:
for the commands that check ``--params`` files and for a node's warning about a parameter it
was given and does not declare."""

from __future__ import annotations

import dataclasses
import difflib
import functools
from collections.abc import Iterable, Sequence
from typing import Any

from chair_perception.core.pipeline import PREPROCESSOR_NODE, VERIFIER_NODE, part_filter_node

#: Parameters every ROS 2 node has (and the QoS overrides it may be given).
ROS_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})


def graph_parameter_names(part_types: Sequence[str]) -> dict[str, frozenset[str]]:
    """Node name -> every parameter that node of the graph declares (the pipeline's nodes
    with filters of ``part_types``, the simulator, the bag player and the recorder)."""
    from chair_perception.core.camera import CameraModel
    from chair_perception.core.chair_map import ChairMapConfig
    from chair_perception.core.particle_filter import PartFilterConfig
    from chair_perception.core.preprocess import PreprocessorConfig
    from chair_perception.core.robot import RobotConfig
    from chair_perception.core.verification import VerifierConfig
    from chair_perception.nodes.bag_player import BagPlayerConfig
    from chair_perception.nodes.camera_sim import CameraSimConfig
    from chair_perception.nodes.recorder import RecorderConfig
    from chair_perception.nodes.structure_verifier import VerifierNodeConfig
    from chair_perception.nodes.voxel_preprocessor import PreprocessorNodeConfig

    def names(*classes: Any, prefix: str = "") -> frozenset[str]:
        return frozenset(prefix + f.name for c in classes for f in dataclasses.fields(c))

    out = {
        "camera_sim": names(CameraSimConfig) | names(CameraModel, prefix="camera.")
        | names(RobotConfig, prefix="robot."),
        "bag_player": names(BagPlayerConfig),
        "recorder": names(RecorderConfig),
        PREPROCESSOR_NODE: names(PreprocessorConfig, PreprocessorNodeConfig),
        VERIFIER_NODE: names(VerifierConfig, ChairMapConfig, VerifierNodeConfig),
    }
    out.update({part_filter_node(t): names(PartFilterConfig) for t in part_types})
    return out


@functools.lru_cache(maxsize=1)
def every_graph_parameter() -> frozenset[str]:
    """Every parameter some node of the graph (with the default part types) declares: a
    ``/**`` block reaches every node, so a node is given its neighbours' parameters too."""
    return frozenset().union(*graph_parameter_names(("leg", "seat", "back")).values())


def is_ros_parameter(name: str) -> bool:
    """A parameter ROS 2 itself gives every node (``use_sim_time``, QoS overrides)."""
    return name in ROS_PARAMETERS or name.startswith("qos_overrides.")


def any_node_declares(name: str) -> bool:
    """True when ``name`` is a ROS 2 parameter or some node of the graph declares it."""
    return is_ros_parameter(name) or name in every_graph_parameter()


def nearest_hint(name: str, declared: Iterable[str]) -> str:
    """``"; did you mean 'x'?"`` with the declared name nearest ``name`` ("" for none)."""
    near = difflib.get_close_matches(name, sorted(declared), n=1)
    return f"; did you mean {near[0]!r}?" if near else ""
