"""core.config: ranges, types, messages that name the parameter."""

from __future__ import annotations

import dataclasses

import pytest

from chair_perception.core.config import from_mapping, param, to_mapping, validate
from chair_perception.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class Example:
    voxel_size_m: tuple[float, ...] = param((0.015, 0.015, 0.07), "voxel edge", low=1e-4,
                                            high=1.0, length=3)
    window_voxels: tuple[int, ...] = param((21, 21, 15), "window", low=1, high=101, odd=True,
                                           length=3)
    normalization: str = param("sum", "shape factor normalisation",
                               choices=("sum", "max", "volume"))
    num_particles: int = param(1000, "particles", low=1, high=100000)
    enabled: bool = param(True, "on")

    def __post_init__(self) -> None:
        validate(self)


def test_defaults_validate():
    cfg = Example()
    assert to_mapping(cfg)["window_voxels"] == [21, 21, 15]


@pytest.mark.parametrize(
    ("values", "name"),
    [
        ({"voxel_size_m": [-0.1, 0.1, 0.1]}, "voxel_size_m"),
        ({"voxel_size_m": [0.1, 0.1]}, "voxel_size_m"),
        ({"window_voxels": [20, 21, 15]}, "window_voxels"),
        ({"window_voxels": [0, 21, 15]}, "window_voxels"),
        ({"normalization": "median"}, "normalization"),
        ({"num_particles": 0}, "num_particles"),
        ({"num_particles": 2.5}, "num_particles"),
        ({"enabled": "yes"}, "enabled"),
        ({"unknown_thing": 1}, "unknown_thing"),
    ],
)
def test_bad_values_name_the_parameter(values, name):
    with pytest.raises(ConfigError, match=name):
        from_mapping(Example, values)


def test_ints_accepted_for_floats():
    cfg = from_mapping(Example, {"voxel_size_m": [1, 1, 1]})
    assert cfg.voxel_size_m == (1.0, 1.0, 1.0)


def test_config_error_is_value_error():
    assert issubclass(ConfigError, ValueError)
