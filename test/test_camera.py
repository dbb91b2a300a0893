"""Ray casting against analytic intersections and the noise model against its parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest

from chair_perception.core.camera import CameraModel, warmup
from chair_perception.core.scenes import (
    make_box,
    make_cylinder,
    make_plane,
    make_sphere,
    pack_solids,
    rotation_y,
    rotation_z,
)
from chair_perception.errors import ConfigError

IDENTITY = np.eye(4)  # optical frame = world frame: rays look along +z

QUIET = dict(  # no noise at all: the measurement equals the cast
    sigma0_m=0.0, sigma_min_m=0.0, wiggle_amplitude_m=0.0, flying_pixel_probability=0.0,
    outlier_fraction=0.0, dropout_fraction=0.0, min_amplitude=0.0, min_cos_incidence=0.0,
)


def small(**kw: float) -> CameraModel:
    return CameraModel(width=40, height=30, **kw)


def march(solid, dirs: np.ndarray, max_t: float = 6.0, step: float = 5e-4) -> np.ndarray:
    """Oracle: first t along each ray (N, 3) from the origin inside ``solid`` (inf if none)."""
    ts = np.arange(step, max_t, step)
    out = np.full(len(dirs), np.inf)
    for i, d in enumerate(dirs):
        inside = solid.contains(ts[:, None] * d)
        hit = np.nonzero(inside)[0]
        if len(hit):
            out[i] = ts[hit[0]]
    return out


def test_intrinsics_from_fov() -> None:
    cam = CameraModel()
    assert cam.width == 176 and cam.height == 144
    assert cam.fx == pytest.approx(88.0 / math.tan(math.radians(47.5 / 2)))
    assert cam.fy == pytest.approx(72.0 / math.tan(math.radians(39.6 / 2)))
    dirs = cam.ray_directions()
    assert dirs.shape == (144, 176, 3)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=-1), 1.0)
    # The outer edges of the outer pixels span the field of view.
    half_px = 0.5 / cam.fx
    edge = math.atan(dirs[72, 0, 0] / dirs[72, 0, 2]) - math.atan(half_px)
    assert math.degrees(-edge) * 2 == pytest.approx(47.5, abs=0.05)
    uv, inside = cam.project(dirs.reshape(-1, 3) * 3.0)
    assert inside.all()
    vv, uu = np.mgrid[0:144, 0:176]
    np.testing.assert_allclose(uv[:, 0], uu.ravel(), atol=1e-9)
    np.testing.assert_allclose(uv[:, 1], vv.ravel(), atol=1e-9)


def test_config_rejects_bad_values() -> None:
    with pytest.raises(ConfigError, match="hfov_deg"):
        CameraModel(hfov_deg=0.0)
    with pytest.raises(ConfigError, match="min_range_m"):
        CameraModel(min_range_m=8.0, max_range_m=7.5)


def test_plane_hits_match_analytic() -> None:
    warmup()
    cam = small()
    plane = make_plane((0, 0, 2.5), (0, 0, -1))
    hits = cam.cast(pack_solids([plane]), IDENTITY)
    dirs = cam.ray_directions()
    assert hits.hit.all()
    np.testing.assert_allclose(hits.range_m, 2.5 / dirs[..., 2], rtol=1e-12)
    np.testing.assert_allclose(hits.cos_incidence, dirs[..., 2], rtol=1e-12)
    # A plane behind the camera is never hit.
    behind = cam.cast(pack_solids([make_plane((0, 0, -1.0), (0, 0, 1))]), IDENTITY)
    assert not behind.hit.any() and np.isinf(behind.range_m).all()


def test_sphere_hits_match_closed_form() -> None:
    cam = small()
    c, r = np.array([0.3, -0.2, 3.0]), 0.5
    hits = cam.cast(pack_solids([make_sphere(c, r)]), IDENTITY)
    d = cam.ray_directions().reshape(-1, 3)
    b = d @ c
    disc = b * b - (c @ c - r * r)
    expect = np.where(disc >= 0, b - np.sqrt(np.maximum(disc, 0)), np.inf)
    got = hits.range_m.ravel()
    assert ((disc >= 0) == hits.hit.ravel()).all()
    np.testing.assert_allclose(got[disc >= 0], expect[disc >= 0], rtol=1e-10)
    assert hits.hit.any() and not hits.hit.all()


@pytest.mark.parametrize("rotated", [False, True])
def test_box_hits_match_ray_marching(rotated: bool) -> None:
    cam = small()
    rot = rotation_z(0.5) @ rotation_y(0.3) if rotated else None
    box = make_box((0.2, 0.1, 3.0), (0.8, 0.6, 0.5), rot)
    hits = cam.cast(pack_solids([box]), IDENTITY)
    d = cam.ray_directions().reshape(-1, 3)
    expect = march(box, d)
    got = hits.range_m.ravel()
    edge = np.isfinite(expect) != np.isfinite(got)
    assert edge.mean() < 0.02  # disagreement only on grazing edge rays
    both = np.isfinite(expect) & np.isfinite(got)
    assert both.sum() > 100
    np.testing.assert_allclose(got[both], expect[both], atol=1e-3)


def test_cylinder_hits_match_ray_marching_any_axis() -> None:
    cam = small()
    # A splayed leg: axis tilted, and a horizontal bar seen end-on (caps).
    cyl = make_cylinder((-0.4, 0.5, 2.6), (0.3, -0.4, 3.2), 0.12)
    cap = make_cylinder((0.5, 0.0, 2.0), (0.5, 0.0, 2.4), 0.1)
    for solid in (cyl, cap):
        hits = cam.cast(pack_solids([solid]), IDENTITY)
        d = cam.ray_directions().reshape(-1, 3)
        expect = march(solid, d)
        got = hits.range_m.ravel()
        both = np.isfinite(expect) & np.isfinite(got)
        assert both.sum() > 10
        assert (np.isfinite(expect) != np.isfinite(got)).mean() < 0.02
        np.testing.assert_allclose(got[both], expect[both], atol=1e-3)
    # Central ray against a vertical cylinder straight ahead: d - r.
    pole = make_cylinder((0, -1, 2.0), (0, 1, 2.0), 0.05)  # along y (image vertical)
    cam_odd = CameraModel(width=41, height=31)
    hits = cam_odd.cast(pack_solids([pole]), IDENTITY)
    assert hits.range_m[15, 20] == pytest.approx(1.95, abs=1e-12)


def test_nearest_solid_wins_and_misses_are_nan() -> None:
    cam = small(**QUIET)
    near = make_box((0, 0, 2.0), (0.4, 0.4, 0.2))
    far = make_plane((0, 0, 4.0), (0, 0, -1))
    hits = cam.cast(pack_solids([far, near]), IDENTITY)
    assert hits.range_m[15, 20] == pytest.approx(1.9 / cam.ray_directions()[15, 20, 2])
    pts, inten = cam.measure(hits, np.random.default_rng(0))
    assert pts.dtype == np.float32 and pts.shape == (30, 40, 3)
    assert inten.dtype == np.float32 and inten.shape == (30, 40)
    assert np.isfinite(pts).all()
    # Nothing to hit: every point NaN, intensity zero.
    empty = cam.cast(pack_solids([make_sphere((0, 0, -5.0), 1.0)]), IDENTITY)
    pts, inten = cam.measure(empty, np.random.default_rng(0))
    assert np.isnan(pts).all() and (inten == 0).all()
    # Beyond max range: NaN.
    far_cam = small(**{**QUIET, "max_range_m": 3.0})
    pts, _ = far_cam.measure(far_cam.cast(pack_solids([far]), IDENTITY),
                             np.random.default_rng(0))
    assert np.isnan(pts).all()


def _plane_errors(cam: CameraModel, z: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    hits = cam.cast(pack_solids([make_plane((0, 0, z), (0, 0, -1), reflectance=0.8)]),
                    IDENTITY)
    pts, _ = cam.measure(hits, np.random.default_rng(seed))
    r = np.linalg.norm(pts.astype(np.float64), axis=-1)
    return r - hits.range_m, hits.range_m


@pytest.mark.parametrize("z", [0.8, 1.3, 2.5, 4.0, 6.0])
def test_range_noise_follows_sigma_law(z: float) -> None:
    params = {**QUIET, "sigma0_m": 0.004, "sigma_min_m": 0.001, "vignetting_gain": 0.0,
              "reflectance_noise_exponent": 0.0}
    cam = CameraModel(width=176, height=144, **params)
    err, r = _plane_errors(cam, z, seed=int(10 * z))
    sigma = np.maximum(0.004 * (r / 1.3) ** 2, 0.001)
    ratio = err / sigma
    assert abs(ratio.mean()) < 0.03
    assert ratio.std() == pytest.approx(1.0, rel=0.03)
    # The raw spread at the image centre is σ0 (r/r0)² itself.
    centre = err[62:82, 78:98]
    expect = max(0.004 * (z / 1.3) ** 2, 0.001)
    assert centre.std() == pytest.approx(expect, rel=0.1)


def test_noise_scale_scales_the_spread_and_ideal_drops_the_artefacts() -> None:
    base = CameraModel(width=176, height=144)
    err1, _ = _plane_errors(base, 3.0, seed=3)
    err_half, _ = _plane_errors(base.with_noise(0.5), 3.0, seed=3)
    # The same normal draws: the error halves pixel by pixel (outliers, wiggle aside).
    ok = np.isfinite(err1) & np.isfinite(err_half) & (np.abs(err1) < 0.2)
    assert np.nanstd(err_half[ok]) == pytest.approx(0.5 * np.nanstd(err1[ok]), rel=0.1)
    ideal = base.with_noise(0.0, ideal=True)
    err0, _ = _plane_errors(ideal, 3.0, seed=3)
    assert np.all(np.isfinite(err0))            # no dropouts, no outliers
    assert np.abs(err0).max() < 1e-5            # exact ranges (float32 points)
    assert ideal.with_noise(1.0) == ideal and base.with_noise(1.0) == base
    with pytest.raises(ConfigError, match="noise scale"):
        base.with_noise(-0.5)


def test_noise_grows_towards_border_and_for_dark_surfaces() -> None:
    params = {**QUIET, "sigma0_m": 0.004, "sigma_min_m": 0.0, "vignetting_gain": 1.5,
              "reflectance_noise_exponent": 0.5}
    cam = CameraModel(width=176, height=144, **params)
    hits = cam.cast(pack_solids([make_plane((0, 0, 2.0), (0, 0, -1), reflectance=0.3)]),
                    IDENTITY)
    pts, _ = cam.measure(hits, np.random.default_rng(5))
    err = np.linalg.norm(pts.astype(np.float64), axis=-1) - hits.range_m
    sigma = cam.range_sigma(hits.range_m, cam.border_distance(), 0.3, hits.cos_incidence)
    assert (err / sigma).std() == pytest.approx(1.0, rel=0.03)
    corner = np.concatenate([err[:20, :20].ravel(), err[-20:, -20:].ravel()])
    centre = err[62:82, 78:98].ravel()
    assert corner.std() > 1.5 * centre.std()
    assert cam.range_sigma(2.0, 0.0, 0.2) > cam.range_sigma(2.0, 0.0, 0.8)


def test_outliers_and_dropouts_have_their_rates() -> None:
    cam = CameraModel(width=176, height=144, **{**QUIET, "dropout_fraction": 0.1,
                                                 "outlier_fraction": 0.05})
    hits = cam.cast(pack_solids([make_plane((0, 0, 2.0), (0, 0, -1))]), IDENTITY)
    pts, inten = cam.measure(hits, np.random.default_rng(3))
    r = np.linalg.norm(pts, axis=-1)
    invalid = np.isnan(r)
    assert invalid.mean() == pytest.approx(0.1, abs=0.01)
    assert (inten[invalid] == 0).all()
    off = np.abs(r - hits.range_m) > 0.01
    assert off[~invalid].mean() == pytest.approx(0.05, abs=0.01)


def test_low_amplitude_and_grazing_pixels_drop_out() -> None:
    cam = CameraModel(width=60, height=40, **{**QUIET, "min_amplitude": 0.004,
                                              "min_cos_incidence": 0.2})
    dark = make_plane((0, 0, 5.0), (0, 0, -1), reflectance=0.05)
    pts, _ = cam.measure(cam.cast(pack_solids([dark]), IDENTITY), np.random.default_rng(0))
    assert np.isnan(pts).all()
    # A floor seen at a grazing angle: far rows (small cos) invalid, near rows valid.
    floor = make_plane((0, 1.0, 0), (0, -1, 0), reflectance=0.9)  # y down: the floor
    hits = cam.cast(pack_solids([floor]), IDENTITY)
    pts, _ = cam.measure(hits, np.random.default_rng(0))
    valid = np.isfinite(pts[..., 2])
    assert not valid[hits.cos_incidence < 0.2].any()
    assert valid[(hits.cos_incidence > 0.25) & (hits.range_m < 4.0)].all()


def test_flying_pixels_lie_between_foreground_and_background() -> None:
    scene = pack_solids([make_box((0.0, 0, 1.5), (0.6, 0.6, 0.1)),
                         make_plane((0, 0, 3.0), (0, 0, -1))])
    for prob, expect_any in ((0.0, False), (1.0, True)):
        cam = CameraModel(width=80, height=60, **{**QUIET, "flying_pixel_probability": prob})
        hits = cam.cast(scene, IDENTITY)
        pts, _ = cam.measure(hits, np.random.default_rng(1))
        r = np.linalg.norm(pts.astype(np.float64), axis=-1)
        between = (r > 1.5 + 0.02) & (r < 2.95 / cam.ray_directions()[..., 2] - 0.02)
        between &= np.abs(r - hits.range_m) > 0.02
        assert between.any() == expect_any
        if expect_any:
            # Only at the silhouette of the box: a thin band, not the interior.
            assert between.mean() < 0.1

