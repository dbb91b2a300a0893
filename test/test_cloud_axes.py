"""A cloud frame's axes read from its rays, and the preprocessor turning them to optical."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pytest

from chair_perception.core.cloud_axes import OPTICAL, X_FORWARD, CloudAxes, cloud_axes
from chair_perception.core.geometry import pose_to_transform, yaw_to_quat
from chair_perception.core.preprocess import Preprocessor, PreprocessorConfig, preprocess_clouds
from chair_perception.io.bags import BagReader
from chair_perception.io.pointcloud import read_xyz

BAG = Path(__file__).resolve().parents[1] / "bags" / "single_chair_short"


@pytest.fixture(scope="module")
def clouds() -> list[np.ndarray]:
    """The first clouds of the sample recording (160 x 124, optical frame, NaN holes)."""
    out = []
    with BagReader(BAG, topics=["/camera/points"]) as reader:
        for m in reader.messages():
            out.append(read_xyz(reader.deserialize(m)))
            if len(out) == 5:
                break
    return out


def every_turn() -> list[CloudAxes]:
    turns = []
    for index in itertools.permutations(range(3)):
        for sign in itertools.product((-1, 1), repeat=3):
            try:
                turns.append(CloudAxes(index, sign))
            except ValueError:  # a mirror
                continue
    return turns


def in_frame(points: np.ndarray, axes: CloudAxes) -> np.ndarray:
    """Optical points written in a frame of ``axes``."""
    return (points @ axes.R_cloud_optical.T).astype(np.float32)


def test_there_are_24_turns_and_mirrors_are_refused():
    assert len(every_turn()) == 24
    with pytest.raises(ValueError, match="mirror"):
        CloudAxes((0, 1, 2), (1, 1, -1))
    with pytest.raises(ValueError, match="signed permutation"):
        CloudAxes((0, 0, 2), (1, 1, 1))
    assert X_FORWARD.describe() == "x forward, y left, z up"
    assert OPTICAL.describe() == "x right, y down, z forward"
    # X_FORWARD is the optical frame seen from the camera body frame (REP 103).
    from chair_perception.core.geometry import R_BODY_OPTICAL
    np.testing.assert_array_equal(X_FORWARD.R_cloud_optical, R_BODY_OPTICAL)


@pytest.mark.parametrize("axes", every_turn(), ids=lambda a: a.describe())
def test_every_turn_of_an_organised_cloud_is_read_and_undone_exactly(clouds, axes):
    cloud = clouds[0]
    turned = in_frame(cloud, axes)
    assert cloud_axes(turned) == axes
    back = axes.to_optical(turned)
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, cloud)  # NaN where NaN, every other bit the same


def test_optical_clouds_are_left_as_they_are(clouds):
    for cloud in clouds:
        assert cloud_axes(cloud) == OPTICAL
        assert OPTICAL.to_optical(cloud) is cloud


def test_unorganised_clouds_tell_their_forward_axis_only(clouds):
    flat = clouds[0].reshape(-1, 3)
    assert cloud_axes(flat) == OPTICAL
    assert cloud_axes(in_frame(flat, X_FORWARD)[None]) == X_FORWARD
    # Forward along -y: no convention a camera's unorganised cloud is published in.
    other = next(a for a in every_turn() if a.index[2] == 1 and a.sign[2] < 0)
    assert cloud_axes(in_frame(flat, other)) is None


def test_a_cloud_that_cannot_tell_gives_none(clouds):
    cloud = clouds[0]
    assert cloud_axes(np.full((20, 30, 3), np.nan, np.float32)) is None
    assert cloud_axes(cloud[:3, :3]) is None  # too few rays
    assert cloud_axes(cloud[:, ::-1]) is None  # a mirrored image
    rng = np.random.default_rng(0)
    assert cloud_axes(rng.normal(size=(40, 50, 3))) is None  # no camera's rays
    assert cloud_axes(np.zeros((4, 3), np.int64)) is None
    assert cloud_axes("not a cloud") is None


def test_a_rolled_or_tilted_frame_snaps_to_its_nearest_turn(clouds):
    """A cloud frame a little off a quarter turn (the image rolled 10 degrees, the optical
    axis tilted 30 degrees) still gives the turn it is nearest."""
    c, s = np.cos(np.radians(10.0)), np.sin(np.radians(10.0))
    roll = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    t = np.radians(30.0)
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(t), -np.sin(t)], [0.0, np.sin(t), np.cos(t)]])
    for r in (roll, tilt):
        cloud = (clouds[0] @ (X_FORWARD.R_cloud_optical @ r).T).astype(np.float32)
        assert cloud_axes(cloud) == X_FORWARD


def _poses(n: int) -> list[np.ndarray]:
    return [pose_to_transform([0.1 * k, 0.05 * k, 0.0], yaw_to_quat(0.02 * k)) for k in range(n)]


def test_the_preprocessor_gives_the_same_voxels_from_a_body_frame_cloud(clouds):
    """Clouds in the camera body frame (x forward, as Gazebo's depth camera gives them) make
    the optical clouds' voxels to the bit with cloud_axes auto, and other voxels when they
    are taken as optical."""
    cfg = PreprocessorConfig(window_voxels=(11, 11, 3))
    poses = _poses(len(clouds))
    optical, turned, trusted = (Preprocessor(cfg), Preprocessor(cfg),
                                Preprocessor(dataclasses.replace(cfg, cloud_axes="optical")))
    assert turned.axes is None
    for k, (cloud, pose) in enumerate(zip(clouds, poses, strict=True)):
        a = optical.process(cloud, pose, 0.1 * k)
        b = turned.process(in_frame(cloud, X_FORWARD), pose, 0.1 * k)
        c = trusted.process(in_frame(cloud, X_FORWARD), pose, 0.1 * k)
        np.testing.assert_array_equal(a.ijk, b.ijk)
        np.testing.assert_array_equal(a.counts, b.counts)
        np.testing.assert_array_equal(a.shape_factors, b.shape_factors)
        assert a.ijk.shape != c.ijk.shape or not np.array_equal(a.ijk, c.ijk)
    assert turned.axes == X_FORWARD and optical.axes == OPTICAL and trusted.axes == OPTICAL
    turned_clouds = [(in_frame(cl, X_FORWARD), p, 0.1 * k)
                     for k, (cl, p) in enumerate(zip(clouds, poses, strict=True))]
    pure = preprocess_clouds(turned_clouds, cfg)
    np.testing.assert_array_equal(pure.ijk, a.ijk)
    np.testing.assert_array_equal(pure.counts, a.counts)
