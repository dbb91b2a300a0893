"""Registration through a known mount and pose; class and pure function agree."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from chair_perception.core.config import from_mapping
from chair_perception.core.geometry import (
    camera_mount_transform,
    invert_transform,
    pose_to_transform,
    transform_points,
    yaw_to_quat,
)
from chair_perception.core.preprocess import (
    Preprocessor,
    PreprocessorConfig,
    cloud_focal_px,
    point_support,
    preprocess_clouds,
    register_points,
    smooth_ranges,
    support_range_m,
)
from chair_perception.core.shape_factors import shape_factors
from chair_perception.errors import CloudFormatError, ConfigError

SIZE = (0.015, 0.015, 0.07)


def robot_pose(x=0.5, y=0.2, yaw=0.3):
    return pose_to_transform([x, y, 0.0], yaw_to_quat(yaw))


def post_points(rng, centre_xy=(2.0 + 0.0075, 1.0 + 0.0075), n=400):
    """A thin vertical post (1 mm jitter) from z = 0.05 to 0.95 m in odom."""
    z = rng.uniform(0.05, 0.95, n)
    xy = np.asarray(centre_xy) + rng.uniform(-0.001, 0.001, (n, 2))
    return np.column_stack([xy, z])


def to_optical(points_odom, t_odom_base, cfg):
    t_odom_optical = t_odom_base @ cfg.T_base_optical
    return transform_points(invert_transform(t_odom_optical), points_odom).astype(np.float32)


def test_optical_axis_lands_where_the_mount_says():
    """Analytic: a point d ahead on the optical axis, camera 1.1 m high tilted 15° down."""
    cfg = PreprocessorConfig(z_min_m=-5.0)
    d = 3.0
    pts = np.array([[0.0, 0.0, d], [1.0, 0.0, d], [0.0, 1.0, d]], np.float32)
    out = register_points(pts, np.eye(4), cfg)
    pitch = 0.2618
    np.testing.assert_allclose(out[0], [d * np.cos(pitch), 0.0, 1.1 - d * np.sin(pitch)],
                               atol=1e-5)
    np.testing.assert_allclose(out[1] - out[0], [0.0, -1.0, 0.0], atol=1e-5)  # x right
    np.testing.assert_allclose(out[2] - out[0], [-np.sin(pitch), 0.0, -np.cos(pitch)],
                               atol=1e-5)  # y down


def test_post_registered_at_its_odom_coordinates():
    rng = np.random.default_rng(0)
    cfg = PreprocessorConfig()
    pose = robot_pose()
    post = post_points(rng)
    optical = to_optical(post, pose, cfg)
    # organised cloud with NaN and Inf holes
    cloud = np.full((10, 50, 3), np.nan, np.float32)
    cloud.reshape(-1, 3)[: len(optical)] = optical
    cloud[9, 49] = [np.inf, 0.0, 1.0]
    out = register_points(cloud, pose, cfg)
    np.testing.assert_allclose(out, post, atol=1e-5)


def test_post_voxels_and_shape_factors():
    rng = np.random.default_rng(1)
    cfg = PreprocessorConfig(min_points_per_voxel=2)
    pose = robot_pose()
    pre = Preprocessor(cfg)
    post = post_points(rng, n=600)
    frame = pre.process(to_optical(post, pose, cfg), pose, 4.0)
    assert frame.stamp_s == 4.0
    np.testing.assert_array_equal(np.unique(frame.ijk[:, :2], axis=0), [[133, 67]])
    assert frame.ijk[:, 2].min() == 0 and frame.ijk[:, 2].max() == 13
    assert np.all(frame.shape_factors[:, 0] > 0.999)  # a post is a line
    assert set(pre.last_timings_ms) == {"registration", "voxels", "shape_factors", "total"}


def _rays(h=40, w=50, fov=0.8):
    u, v = np.meshgrid(np.linspace(-fov / 2, fov / 2, w), np.linspace(-fov / 2, fov / 2, h))
    d = np.stack([u, v, np.ones_like(u)], -1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def test_smoothing_divides_the_range_noise_and_keeps_each_ray():
    rng = np.random.default_rng(5)
    d = _rays()
    true_r = 4.0 / d[..., 2]
    noisy = (d * (true_r + 0.04 * rng.standard_normal(true_r.shape))[..., None]).astype(
        np.float32)
    out = smooth_ranges(noisy, radius_px=1, gate=0.05, min_support=1)
    err_before = np.linalg.norm(noisy, axis=-1) - true_r
    err_after = np.linalg.norm(out, axis=-1) - true_r
    inner = (slice(1, -1), slice(1, -1))
    assert np.std(err_after[inner]) < 0.45 * np.std(err_before[inner])  # 1/3 for 9 pixels
    unit = out / np.linalg.norm(out, axis=-1, keepdims=True)
    np.testing.assert_allclose(unit, d, atol=1e-5)  # each point stays on its ray


def test_smoothing_keeps_depth_edges_thin_legs_and_drops_isolated_pixels():
    d = _rays()
    r = np.full(d.shape[:2], 5.0)  # a wall 5 m away
    r[:, 20] = 3.0  # a one-pixel-wide leg in front of it
    r[10, 40] = 1.5  # an isolated outlier
    cloud = (d * r[..., None]).astype(np.float32)
    cloud[30, 30] = np.nan
    out = smooth_ranges(cloud, radius_px=1, gate=0.03, min_support=1)
    got = np.linalg.norm(out, axis=-1)
    np.testing.assert_allclose(got[:, 20], 3.0, rtol=1e-5)  # the leg is not pulled back
    np.testing.assert_allclose(got[:, 19], 5.0, rtol=1e-5)  # nor the wall beside it forward
    assert np.isnan(got[10, 40]) and np.isnan(got[30, 30])
    assert not np.isnan(got[29, 30])
    kept = smooth_ranges(cloud, radius_px=1, gate=0.03, min_support=0)
    np.testing.assert_allclose(np.linalg.norm(kept[10, 40]), 1.5, rtol=1e-5)
    with pytest.raises(CloudFormatError):
        smooth_ranges(cloud.reshape(-1, 3))


def test_only_organised_clouds_are_smoothed():
    d = _rays(8, 8)
    rng = np.random.default_rng(6)
    cloud = (d * (3.0 + 0.05 * rng.standard_normal((8, 8)))[..., None]).astype(np.float32)
    cfg = PreprocessorConfig(z_min_m=-5.0, range_smoothing_px=1)
    flat = register_points(cloud.reshape(-1, 3), np.eye(4), cfg)
    np.testing.assert_array_equal(register_points(cloud.reshape(1, -1, 3), np.eye(4), cfg),
                                  flat)  # height 1: a list of points, not an image
    off = register_points(cloud, np.eye(4), PreprocessorConfig(z_min_m=-5.0,
                                                                range_smoothing_px=0))
    on = register_points(cloud, np.eye(4), cfg)
    np.testing.assert_array_equal(flat, off)
    assert on.shape == off.shape and not np.allclose(on, off)


def test_range_height_and_floor_crops():
    cfg = PreprocessorConfig(min_range_m=0.5, max_range_m=4.0, floor_crop_m=0.02)
    pose = np.eye(4)
    odom = np.array([
        [2.0, 0.0, 0.5],     # kept
        [2.0, 0.0, 0.01],    # floor band: dropped
        [2.0, 0.0, -0.01],   # floor band: dropped
        [2.0, 0.0, 2.5],     # above z_max: dropped
        [6.0, 0.0, 0.5],     # beyond max range: dropped
        [0.2, 0.0, 1.05],    # nearer than min range: dropped
    ])
    out = register_points(to_optical(odom, pose, cfg), pose, cfg)
    np.testing.assert_allclose(out, odom[:1], atol=1e-5)
    keep_floor = PreprocessorConfig(min_range_m=0.5, max_range_m=4.0)
    assert len(register_points(to_optical(odom, pose, keep_floor), pose, keep_floor)) == 3


def test_class_and_function_agree():
    rng = np.random.default_rng(2)
    cfg = PreprocessorConfig(accumulate_clouds=3, window_voxels=(11, 11, 3))
    pre = Preprocessor(cfg)
    history = []
    for n in range(6):
        pose = robot_pose(0.1 * n, 0.02 * n, 0.05 * n)
        scene = np.concatenate([
            post_points(rng, n=300),
            np.column_stack([rng.uniform(1.5, 3.0, (800, 2)), np.zeros(800)]),  # floor
            np.column_stack([np.full(500, 3.2), rng.uniform(0.0, 2.0, 500),
                             rng.uniform(0.0, 1.8, 500)]),  # wall
        ])
        cloud = to_optical(scene, pose, cfg)
        frame = pre.process(cloud, pose, float(n))
        history.append((cloud, pose, float(n)))
        pure = preprocess_clouds(history, cfg)
        np.testing.assert_array_equal(frame.ijk, pure.ijk)
        np.testing.assert_array_equal(frame.counts, pure.counts)
        np.testing.assert_array_equal(frame.shape_factors, pure.shape_factors)
        assert pre.clouds_held == min(n + 1, 3)
        assert np.all(frame.counts >= cfg.min_points_per_voxel)
    np.testing.assert_array_equal(
        frame.shape_factors, shape_factors(frame.ijk, SIZE, (11, 11, 3), "sum")
    )
    pre.reset()
    assert pre.clouds_held == 0


def test_bad_cloud_leaves_state_untouched():
    rng = np.random.default_rng(3)
    cfg = PreprocessorConfig()
    pre = Preprocessor(cfg)
    pose = robot_pose()
    cloud = to_optical(post_points(rng), pose, cfg)
    first = pre.process(cloud, pose, 1.0)
    for bad, pose_bad in (
        (np.zeros((5, 4), np.float32), pose),
        (np.array(["a", "b", "c"]).reshape(1, 3), pose),
        (cloud, np.full((4, 4), np.nan)),
        (cloud, np.eye(3)),
    ):
        with pytest.raises((CloudFormatError, ValueError)):
            pre.process(bad, pose_bad, 2.0)
    assert pre.clouds_held == 1
    again = Preprocessor(cfg)
    again.process(cloud, pose, 1.0)
    np.testing.assert_array_equal(first.ijk, pre.process(np.zeros((0, 3)), pose, 3.0).ijk)


def test_config_validation():
    with pytest.raises(ConfigError, match="window_voxels"):
        PreprocessorConfig(window_voxels=(20, 21, 15))
    with pytest.raises(ConfigError, match="normalization"):
        PreprocessorConfig(normalization="mean")
    with pytest.raises(ConfigError, match="min_range_m"):
        PreprocessorConfig(min_range_m=8.0)
    with pytest.raises(ConfigError, match="z_min_m"):
        PreprocessorConfig(z_min_m=3.0)
    cfg = from_mapping(PreprocessorConfig, {"voxel_size_m": [0.02, 0.02, 0.05],
                                            "window_voxels": [11, 11, 3]})
    assert cfg.voxel_size_m == (0.02, 0.02, 0.05) and cfg.window_voxels == (11, 11, 3)
    np.testing.assert_allclose(
        cfg.T_base_optical, camera_mount_transform((0.0, 0.0, 1.1), (0.0, 0.2618, 0.0))
    )


def test_point_support_weights_far_points_by_the_spread_of_the_rays():
    assert point_support([1.0, 5.0], 0.0) is None
    np.testing.assert_allclose(point_support([1.0, 3.0, 4.0, 6.0], 3.0),
                               [1.0, 1.0, 16 / 9, 4.0])


def test_point_support_bounded_by_max_weight():
    np.testing.assert_allclose(point_support([1.0, 4.0, 5.0, 7.5], 3.0, 25 / 9),
                               [1.0, 16 / 9, 25 / 9, 25 / 9])
    np.testing.assert_allclose(point_support([7.5], 3.0, 0.0), [6.25])  # 0: no bound
    assert point_support([7.5], 0.0, 2.0) is None
    with pytest.raises(ConfigError, match="support_max_weight"):
        PreprocessorConfig(support_max_weight=0.5)


def test_bounded_support_needs_two_far_points_a_voxel():
    """At 7 m a point counts (7/3)^2 = 5.4 >= n = 3 alone; bounded below n (2.78: the
    weight of 5 m) a voxel of one far point is dropped and one of two is kept."""
    pose = np.eye(4)
    plain = PreprocessorConfig(accumulate_clouds=1, support_reference_range_m=3.0)
    bounded = dataclasses.replace(plain, support_max_weight=2.78)
    vs = np.asarray(plain.voxel_size_m)
    lone = (np.array([[7.0, 0.0, 0.5], [7.0, 0.3, 0.5], [7.0, 0.6, 0.5]]) // vs + 0.5) * vs
    paired = np.repeat(lone + np.array([0.0, 1.0, 0.0]), 2, axis=0)
    cloud = to_optical(np.vstack([lone, paired]), pose, plain)
    a = Preprocessor(plain).process(cloud, pose, 0.0)
    b = Preprocessor(bounded).process(cloud, pose, 0.0)
    assert len(a) == 6
    assert len(b) == 3 and np.all(b.counts == 2)
    np.testing.assert_array_equal(
        preprocess_clouds([(cloud, pose, 0.0)], bounded).ijk, b.ijk)


def test_range_weighted_support_keeps_a_far_surface_and_leaves_near_ones_alone():
    """A wall sampled as sparsely as a camera samples it at 6 m (one point in most voxels)
    loses most voxels at n = 3; weighted from r0 = 3 m its points count 4 each and it stays.
    A post at 1.5 m is the same either way."""
    rng = np.random.default_rng(4)
    pose = np.eye(4)
    plain_cfg = PreprocessorConfig(accumulate_clouds=1)
    cfg = PreprocessorConfig(accumulate_clouds=1, support_reference_range_m=3.0)
    far = np.column_stack([np.full(600, 6.0), rng.uniform(-1.0, 1.0, 600),
                           rng.uniform(0.2, 1.2, 600)])
    near = post_points(rng, centre_xy=(1.5075, 0.0075), n=400)
    for scene in (far, near):
        cloud = to_optical(scene, pose, plain_cfg)
        a = Preprocessor(plain_cfg).process(cloud, pose, 0.0)
        b = Preprocessor(cfg).process(cloud, pose, 0.0)
        if scene is near:
            np.testing.assert_array_equal(a.ijk, b.ijk)
            np.testing.assert_array_equal(a.counts, b.counts)
        else:
            assert len(b) > 3 * len(a)
            assert np.all(b.counts >= 1) and np.all(a.counts >= 3)
            pure = preprocess_clouds([(cloud, pose, 0.0)], cfg)
            np.testing.assert_array_equal(pure.ijk, b.ijk)


@pytest.mark.parametrize("width,height", [(176, 144), (352, 288), (160, 124)])
def test_focal_length_read_from_the_rays_of_an_organised_cloud(width, height):
    """Noise, flying pixels and outliers move a point along its ray: the cloud's own rays
    give its camera's focal length, and so the range weighting of another camera."""
    from chair_perception.core.camera import CameraModel
    from chair_perception.core.simulation import Simulator

    cam = CameraModel(width=width, height=height)
    cloud = Simulator.from_seed("cafeteria", 3, camera=cam).frame(10).points_optical
    assert cloud_focal_px(cloud) == pytest.approx(math.sqrt(cam.fx * cam.fy), rel=1e-4)
    cfg = PreprocessorConfig(support_reference_range_m=3.0, support_reference_focal_px=200.0)
    want = 3.0 * round(math.sqrt(cam.fx * cam.fy) / 200.0, 2)
    assert support_range_m(cfg, cloud) == pytest.approx(want)
    # The SR-3000-like camera is the reference: r0 exactly as configured.
    if width == 176:
        assert support_range_m(cfg, cloud) == 3.0
    # An unorganised cloud tells its focal length by the grid its rays lie on (valid points
    # only, as a RealSense driver publishes them by default); one whose rays lie on no grid,
    # a nearly empty cloud, or the scaling off: r0 as it is.
    flat = cloud.reshape(-1, 3)
    flat = flat[np.isfinite(flat).all(axis=1)]
    assert cloud_focal_px(flat) == pytest.approx(cloud_focal_px(cloud), rel=1e-3)
    assert support_range_m(cfg, flat) == support_range_m(cfg, cloud)
    rng = np.random.default_rng(5)
    scattered = flat * (1.0 + rng.uniform(-0.02, 0.02, flat.shape)).astype(np.float32)
    assert cloud_focal_px(scattered) is None and support_range_m(cfg, scattered) == 3.0
    empty = np.full_like(cloud, np.nan)
    empty[0, 0] = [0.0, 0.0, 1.0]
    assert cloud_focal_px(empty) is None and support_range_m(cfg, empty) == 3.0
    off = PreprocessorConfig(support_reference_range_m=3.0)
    assert support_range_m(off, cloud) == 3.0


def test_pixel_stride_keeps_every_sth_pixel_and_the_camera_it_makes():
    """pixel_stride: a 352 x 288 camera's cloud with every second row and column kept is a
    176 x 144 camera's (its rays, hence its focal length and range weighting); the voxels are
    those of that smaller cloud. Unorganised clouds keep the points of every s-th row and
    column of the pixel grid their rays lie on (every s-th point when on none)."""
    from chair_perception.core.camera import CameraModel
    from chair_perception.core.preprocess import decimate
    from chair_perception.core.simulation import Simulator

    cloud = Simulator.from_seed("cafeteria", 3, camera=CameraModel(width=352, height=288)
                                ).frame(10).points_optical
    half = decimate(cloud, 2)
    assert half.shape == (144, 176, 3)
    np.testing.assert_array_equal(half, cloud[::2, ::2])
    assert cloud_focal_px(half) == pytest.approx(cloud_focal_px(cloud) / 2.0, rel=1e-3)
    # Unorganised (valid points only): the points of every second row and column of the
    # pixel grid the rays lie on, counted from the optical axis: here those kept above.
    flat = cloud.reshape(-1, 3)
    flat = flat[np.isfinite(flat).all(axis=1)]
    kept = half.reshape(-1, 3)
    kept = kept[np.isfinite(kept).all(axis=1)]
    np.testing.assert_array_equal(decimate(flat, 2), kept)
    np.testing.assert_array_equal(decimate(flat[None], 2), kept)
    # Rays on no grid: every s-th point.
    rng = np.random.default_rng(2)
    scattered = flat * (1.0 + rng.uniform(-0.02, 0.02, flat.shape)).astype(np.float32)
    np.testing.assert_array_equal(decimate(scattered, 3), scattered[::3])
    assert decimate(cloud, 1) is cloud
    pose = robot_pose()
    cfg = PreprocessorConfig(accumulate_clouds=1, support_reference_range_m=3.0)
    strided = dataclasses.replace(cfg, pixel_stride=2)
    a = Preprocessor(strided).process(cloud, pose, 0.0)
    b = Preprocessor(cfg).process(half, pose, 0.0)
    np.testing.assert_array_equal(a.ijk, b.ijk)
    np.testing.assert_array_equal(a.counts, b.counts)
    assert len(a) < len(Preprocessor(cfg).process(cloud, pose, 0.0))
    with pytest.raises(ConfigError, match="pixel_stride"):
        PreprocessorConfig(pixel_stride=-1)
    # What registration refuses it still refuses, whole.
    with pytest.raises((CloudFormatError, ValueError)):
        Preprocessor(strided).process(np.zeros((10, 4), np.float32), pose, 0.0)


@pytest.mark.parametrize("width,height,want", [(176, 144, 1), (352, 288, 1), (640, 480, 2),
                                               (1280, 960, 4)])
def test_pixel_stride_0_follows_the_cameras_focal_length(width, height, want):
    from chair_perception.core.camera import CameraModel
    from chair_perception.core.preprocess import auto_pixel_stride
    from chair_perception.core.simulation import Simulator

    cloud = Simulator.from_seed("single_chair", 1, camera=CameraModel(width=width, height=height)
                                ).frame(3).points_optical
    cfg = PreprocessorConfig(pixel_stride=0, accumulate_clouds=1, support_reference_focal_px=200.0)
    assert auto_pixel_stride(cfg, cloud) == want
    pre = Preprocessor(cfg)
    assert pre.pixel_stride(cloud) == want
    flat = cloud.reshape(-1, 3)
    assert Preprocessor(cfg).pixel_stride(flat[np.isfinite(flat).all(axis=1)]) == want
    assert pre.pixel_stride(cloud.reshape(-1, 3)) == want  # NaN points left in, too
    fixed = dataclasses.replace(cfg, pixel_stride=want)
    pose = robot_pose()
    a, b = pre.process(cloud, pose, 0.0), Preprocessor(fixed).process(cloud, pose, 0.0)
    np.testing.assert_array_equal(a.ijk, b.ijk)
    pure = preprocess_clouds([(cloud, pose, 0.0)], cfg)
    np.testing.assert_array_equal(pure.ijk, a.ijk)


def test_an_unorganised_cloud_gives_the_organised_ones_voxels():
    """A 352 x 288 camera's clouds as a RealSense driver publishes them by default (height
    1, valid points only): with pixel_stride 2 and the range weighting scaled by the focal
    length, the very voxels of the organised clouds."""
    from chair_perception.core.camera import CameraModel
    from chair_perception.core.simulation import Simulator

    sim = Simulator.from_seed("cafeteria", 3, camera=CameraModel(width=352, height=288))
    cfg = PreprocessorConfig(pixel_stride=2, support_reference_range_m=3.0,
                             support_reference_focal_px=200.0, window_voxels=(11, 11, 3))
    organised, unorganised = Preprocessor(cfg), Preprocessor(cfg)
    for k in range(3):
        frame = sim.frame(4 * k)
        flat = frame.points_optical.reshape(-1, 3)
        flat = flat[np.isfinite(flat).all(axis=1)][None]
        pose = robot_pose(x=0.1 * k)
        a = organised.process(frame.points_optical, pose, 0.1 * k)
        b = unorganised.process(flat, pose, 0.1 * k)
        np.testing.assert_array_equal(a.ijk, b.ijk)
        np.testing.assert_array_equal(a.counts, b.counts)
        np.testing.assert_array_equal(a.shape_factors, b.shape_factors)
