"""Time-of-flight range camera model: pinhole geometry, vectorised ray casting, sensor noise.

Geometry (SR-3000 by default): ``width`` × ``height`` pixels over ``hfov_deg`` × ``vfov_deg``,
a pinhole with the principal point at the image centre, fx = (W/2) / tan(hfov/2),
fy = (H/2) / tan(vfov/2). Pixel (u, v) looks along the unit ray
``normalise(((u - cx) / fx, (v - cy) / fy, 1))`` in the optical frame (z forward, x right,
y down). A ToF camera measures the *radial* distance r along that ray.

Measurement model, applied in this order to the true radial range r of every pixel:

1. Amplitude of the returned light, relative to a white (reflectance 1) target facing the
   camera at ``sigma_ref_range_m``: ``a = rho cos(theta) (r0 / r)^2 / v(q)``, with
   ``v(q) = 1 + vignetting_gain q^2`` the fall-off towards the border (q = 0 at the centre,
   1 in the corners).
2. Mixed ("flying") pixels at depth edges: a pixel whose 4-neighbour differs by more than
   ``flying_pixel_edge_m`` sees, with probability ``flying_pixel_probability``, a share
   f ~ U(0, 0.5) of the other surface; the phase of the sum of the two returns,
   ``(1-f) a1 exp(i phi1) + f a2 exp(i phi2)`` with ``phi = 2 pi r / ambiguity_range_m``,
   gives a range between the two surfaces, weighted by their amplitudes.
3. Range noise, Gaussian along the ray, the SR-4000 law (noise grows as the returned light
   falls, i.e. with r^2):
   ``sigma = max(sigma_min_m, sigma0_m (r / r0)^2 v(q) (reference_reflectance /
   (rho cos theta))^reflectance_noise_exponent)``.
   A systematic "wiggling" error ``wiggle_amplitude_m sin(4 pi r / ambiguity_range_m)``
   (the residual of a distance calibration) is added.
4. Outliers: a fraction ``outlier_fraction`` of pixels get a range uniform in
   [min_range_m, max_range_m] along their ray.
5. Invalid pixels (NaN): no return, beyond ``max_range_m`` or closer than ``min_range_m``,
   amplitude below ``min_amplitude`` (dark or far surfaces), grazing incidence
   (cos theta < ``min_cos_incidence``), and random dropouts (``dropout_fraction``).

Intensity (H, W) float32 is ``intensity_scale a`` with 2 % multiplicative noise, 0 where the
point is invalid.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from chair_perception.core.config import param, to_mapping, validate
from chair_perception.errors import ConfigError

_EPS_T = 1e-6
#: scenes.TRIANGLE and scenes.LEAF_BOUND: rows that belong to the BOUND row before them.
_TRIANGLE = 4
_LEAF_BOUND = 6


@dataclass(frozen=True)
class CameraModel:
    """ToF camera geometry and noise parameters (see the module docstring for the model)."""

    width: int = param(176, "image width in pixels", low=4, high=4096)
    height: int = param(144, "image height in pixels", low=4, high=4096)
    hfov_deg: float = param(47.5, "horizontal field of view, degrees", low=1.0, high=170.0)
    vfov_deg: float = param(39.6, "vertical field of view, degrees", low=1.0, high=170.0)
    max_range_m: float = param(7.5, "farthest valid range, metres", low=0.1, high=100.0)
    min_range_m: float = param(0.15, "closest valid range, metres", low=0.0, high=10.0)
    ambiguity_range_m: float = param(
        7.5, "unambiguous range of the modulation (c / 2 f_mod), metres", low=0.5, high=100.0
    )
    sigma0_m: float = param(0.004, "range noise 1 sigma at sigma_ref_range_m, metres",
                            low=0.0, high=1.0)
    sigma_ref_range_m: float = param(1.3, "reference range r0 of sigma0_m, metres",
                                     low=0.1, high=100.0)
    sigma_min_m: float = param(0.002, "floor of the range noise sigma, metres",
                               low=0.0, high=1.0)
    vignetting_gain: float = param(
        1.0, "light fall-off towards the corners: 1 + gain q^2 (q = 1 in a corner)",
        low=0.0, high=20.0,
    )
    reference_reflectance: float = param(
        0.8, "reflectance at which sigma0_m holds", low=0.01, high=1.0
    )
    reflectance_noise_exponent: float = param(
        0.5, "noise grows as (reference_reflectance / (rho cos theta))^exponent",
        low=0.0, high=2.0,
    )
    wiggle_amplitude_m: float = param(
        0.005, "systematic range error amplitude sin(4 pi r / ambiguity), metres",
        low=0.0, high=0.2,
    )
    flying_pixel_edge_m: float = param(
        0.05, "depth step between neighbours that makes a mixed pixel, metres",
        low=0.001, high=10.0,
    )
    flying_pixel_probability: float = param(
        0.6, "probability that an edge pixel mixes both surfaces", low=0.0, high=1.0
    )
    outlier_fraction: float = param(0.002, "share of pixels with a random range",
                                    low=0.0, high=1.0)
    dropout_fraction: float = param(0.01, "share of pixels randomly invalid (NaN)",
                                    low=0.0, high=1.0)
    min_amplitude: float = param(
        0.004, "relative amplitude below which a pixel is invalid", low=0.0, high=10.0
    )
    min_cos_incidence: float = param(
        0.06, "cosine of the incidence angle below which a pixel is invalid", low=0.0, high=1.0
    )
    intensity_scale: float = param(1000.0, "intensity of a relative amplitude of one",
                                   low=0.0, high=1e6)

    def __post_init__(self) -> None:
        validate(self)
        if self.min_range_m >= self.max_range_m:
            raise ConfigError(
                f"parameter 'min_range_m' ({self.min_range_m}) must be below 'max_range_m' "
                f"({self.max_range_m})"
            )

    def with_noise(self, scale: float, ideal: bool = False) -> CameraModel:
        """This camera with its range noise (``sigma0_m``, ``sigma_min_m``) times ``scale``
        (0: exact ranges); ``ideal``: also without mixed pixels, outliers, dropouts, range
        wiggle and vignetting (a game engine's depth camera)."""
        if not math.isfinite(scale) or scale < 0.0:
            raise ConfigError(f"noise scale {scale}; allowed: >= 0")
        changes: dict[str, Any] = {"sigma0_m": self.sigma0_m * scale,
                                   "sigma_min_m": self.sigma_min_m * scale}
        if ideal:
            changes.update(flying_pixel_probability=0.0, outlier_fraction=0.0,
                           dropout_fraction=0.0, wiggle_amplitude_m=0.0, vignetting_gain=0.0)
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ geometry
    @property
    def fx(self) -> float:
        return 0.5 * self.width / math.tan(0.5 * math.radians(self.hfov_deg))

    @property
    def fy(self) -> float:
        return 0.5 * self.height / math.tan(0.5 * math.radians(self.vfov_deg))

    @property
    def cx(self) -> float:
        return 0.5 * (self.width - 1)

    @property
    def cy(self) -> float:
        return 0.5 * (self.height - 1)

    def intrinsics(self) -> NDArray[np.float64]:
        """Pinhole matrix K (3, 3) in pixels."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def ray_directions(self) -> NDArray[np.float64]:
        """Unit rays (H, W, 3) float64 in the optical frame, one a pixel centre (read-only)."""
        return _ray_directions(self.width, self.height, self.fx, self.fy)

    def border_distance(self) -> NDArray[np.float64]:
        """q (H, W): 0 at the image centre, 1 in the corners (for the vignetting)."""
        return _border_distance(self.width, self.height)

    def project(self, points_optical: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Pixel coordinates (N, 2) (u, v) of optical-frame points (N, 3), and which of them
        are in front of the camera and inside the image."""
        p = np.atleast_2d(np.asarray(points_optical, dtype=np.float64))
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * p[:, 0] / z + self.cx
            v = self.fy * p[:, 1] / z + self.cy
        inside = (z > 1e-9) & (u >= -0.5) & (u <= self.width - 0.5) & (v >= -0.5) & (
            v <= self.height - 0.5)
        return np.stack([u, v], 1), inside

    # ------------------------------------------------------------------ noise law
    def range_sigma(
        self,
        range_m: ArrayLike,
        border_q: ArrayLike = 0.0,
        reflectance: ArrayLike | None = None,
        cos_incidence: ArrayLike = 1.0,
    ) -> NDArray[np.float64]:
        """Range noise 1σ (metres) at radial range ``range_m`` (step 3 of the model).

        ``reflectance`` None means the reference reflectance (the pure σ0 (r/r0)² law).
        """
        r = np.asarray(range_m, dtype=np.float64)
        rho = self.reference_reflectance if reflectance is None else reflectance
        light = np.maximum(np.asarray(rho, dtype=np.float64) * np.asarray(cos_incidence), 1e-3)
        sigma = (
            self.sigma0_m
            * (r / self.sigma_ref_range_m) ** 2
            * (1.0 + self.vignetting_gain * np.asarray(border_q) ** 2)
            * (self.reference_reflectance / light) ** self.reflectance_noise_exponent
        )
        return np.maximum(sigma, self.sigma_min_m)

    def to_mapping(self) -> dict[str, float | int]:
        """The parameters as a plain dict (for ground_truth.json)."""
        return to_mapping(self)

    # ------------------------------------------------------------------ rendering
    def cast(
        self, primitives: NDArray[np.float64], T_world_optical: ArrayLike
    ) -> RayHits:
        """Noise-free ray cast of a packed scene (``Scene.packed()``) from the optical frame
        pose ``T_world_optical`` (4, 4)."""
        t = np.asarray(T_world_optical, dtype=np.float64)
        dirs_opt = self.ray_directions().reshape(-1, 3)
        dirs_w = np.ascontiguousarray(dirs_opt @ t[:3, :3].T)
        origin = np.ascontiguousarray(t[:3, 3])
        prims = _cull(primitives, t, self)
        rng_m, index, cosang = _cast_kernel(origin, dirs_w, prims, self.max_range_m * 1.5)
        shape = (self.height, self.width)
        idx = index.reshape(shape)
        valid = idx >= 0
        safe = np.where(valid, idx, 0)
        refl = np.where(valid, prims[safe, 17], 0.0) if len(prims) else np.zeros(shape)
        obj = np.where(valid, prims[safe, 18], -1).astype(np.int32) if len(prims) else \
            np.full(shape, -1, np.int32)
        return RayHits(
            range_m=rng_m.reshape(shape),
            cos_incidence=cosang.reshape(shape),
            reflectance=refl,
            object_id=obj,
            hit=valid,
        )

    def measure(self, hits: RayHits, rng: np.random.Generator) -> tuple[
        NDArray[np.float32], NDArray[np.float32]
    ]:
        """Apply the sensor model to noise-free hits: returns ``points_optical`` (H, W, 3)
        float32 (NaN where invalid) and ``intensity`` (H, W) float32."""
        h, w = self.height, self.width
        r = np.where(hits.hit, hits.range_m, np.inf)
        q = self.border_distance()
        vig = 1.0 + self.vignetting_gain * q * q
        cosang = np.clip(hits.cos_incidence, 0.0, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            amp = np.where(hits.hit, hits.reflectance * cosang *
                           (self.sigma_ref_range_m / np.maximum(r, 1e-3)) ** 2 / vig, 0.0)
        r_meas, amp = self._flying_pixels(r, amp, rng)
        light = np.maximum(hits.reflectance * cosang, 1e-3)
        sigma = np.maximum(
            self.sigma0_m * (np.minimum(r_meas, 1e3) / self.sigma_ref_range_m) ** 2 * vig
            * (self.reference_reflectance / light) ** self.reflectance_noise_exponent,
            self.sigma_min_m,
        )
        noise = rng.standard_normal((h, w))
        r_meas = r_meas + sigma * noise
        if self.wiggle_amplitude_m > 0:
            r_meas = r_meas + self.wiggle_amplitude_m * np.sin(
                4.0 * np.pi * np.minimum(r_meas, 1e3) / self.ambiguity_range_m)
        outlier = rng.random((h, w)) < self.outlier_fraction
        r_out = rng.uniform(self.min_range_m, self.max_range_m, (h, w))
        r_meas = np.where(outlier & hits.hit, r_out, r_meas)
        drop = rng.random((h, w)) < self.dropout_fraction
        valid = (
            hits.hit
            & np.isfinite(r_meas)
            & (r_meas <= self.max_range_m)
            & (r_meas >= self.min_range_m)
            & (amp >= self.min_amplitude)
            & (cosang >= self.min_cos_incidence)
            & ~drop
        )
        gain = 1.0 + 0.02 * rng.standard_normal((h, w))
        intensity = np.where(valid, self.intensity_scale * amp * gain, 0.0).astype(np.float32)
        dirs = self.ray_directions()
        pts = (dirs * np.where(valid, r_meas, np.nan)[..., None]).astype(np.float32)
        return pts, intensity

    def render(
        self,
        primitives: NDArray[np.float64],
        T_world_optical: ArrayLike,
        rng: np.random.Generator,
    ) -> tuple[NDArray[np.float32], NDArray[np.float32], RayHits]:
        """Cast and measure one frame: (points_optical (H, W, 3) float32 NaN-invalid,
        intensity (H, W) float32, the noise-free hits)."""
        hits = self.cast(primitives, T_world_optical)
        pts, intensity = self.measure(hits, rng)
        return pts, intensity, hits

    def _flying_pixels(
        self, r: NDArray[np.float64], amp: NDArray[np.float64], rng: np.random.Generator
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Mix each depth-edge pixel with its most different 4-neighbour (step 2)."""
        h, w = r.shape
        pad_r = np.pad(r, 1, mode="edge")
        pad_a = np.pad(amp, 1, mode="edge")
        best_dr = np.zeros((h, w))
        nb_r = r.copy()
        nb_a = amp.copy()
        for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            rr = pad_r[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
            aa = pad_a[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
            with np.errstate(invalid="ignore"):
                dr = np.where(np.isfinite(rr) & np.isfinite(r), np.abs(rr - r), 0.0)
            better = dr > best_dr
            best_dr = np.where(better, dr, best_dr)
            nb_r = np.where(better, rr, nb_r)
            nb_a = np.where(better, aa, nb_a)
        mixed = (best_dr > self.flying_pixel_edge_m) & (
            rng.random((h, w)) < self.flying_pixel_probability)
        f_all = 0.5 * rng.random((h, w))
        if not np.any(mixed):
            return r, amp
        # The phasor sum only where pixels mix (a thin band along the depth edges).
        k = 2.0 * np.pi / self.ambiguity_range_m
        f = f_all[mixed]
        r1, r2 = r[mixed], nb_r[mixed]
        z = (1.0 - f) * amp[mixed] + f * nb_a[mixed] * np.exp(1j * k * (r2 - r1))
        out_r = r.copy()
        out_a = amp.copy()
        out_r[mixed] = r1 + np.angle(z) / k  # phase relative to the pixel's own surface
        out_a[mixed] = np.abs(z)
        return out_r, out_a


@dataclass(frozen=True, eq=False)
class RayHits:
    """Noise-free result of a ray cast, all (H, W): radial range (m, inf where no hit),
    |cos| of the incidence angle, reflectance and object id of the surface hit (-1: room or
    nothing), and whether anything was hit within the cast range."""

    range_m: NDArray[np.float64]
    cos_incidence: NDArray[np.float64]
    reflectance: NDArray[np.float64]
    object_id: NDArray[np.int32]
    hit: NDArray[np.bool_]

    def points_optical(self, camera: CameraModel) -> NDArray[np.float64]:
        """Noise-free points (H, W, 3) float64, NaN where nothing was hit."""
        r = np.where(self.hit, self.range_m, np.nan)
        return camera.ray_directions() * r[..., None]


@functools.lru_cache(maxsize=8)
def _ray_directions(width: int, height: int, fx: float, fy: float) -> NDArray[np.float64]:
    u = (np.arange(width) - 0.5 * (width - 1)) / fx
    v = (np.arange(height) - 0.5 * (height - 1)) / fy
    uu, vv = np.meshgrid(u, v)
    d = np.stack([uu, vv, np.ones_like(uu)], -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    d.flags.writeable = False
    return d


@functools.lru_cache(maxsize=8)
def _border_distance(width: int, height: int) -> NDArray[np.float64]:
    u = (np.arange(width) - 0.5 * (width - 1)) / max(0.5 * (width - 1), 1e-9)
    v = (np.arange(height) - 0.5 * (height - 1)) / max(0.5 * (height - 1), 1e-9)
    uu, vv = np.meshgrid(u, v)
    q = np.sqrt(0.5 * (uu * uu + vv * vv))
    q.flags.writeable = False
    return q


def _cull(primitives: NDArray[np.float64], T_world_optical: NDArray[np.float64],
          camera: CameraModel) -> NDArray[np.float64]:
    """Primitives whose bounding sphere meets the view frustum within range, nearest first
    (so that the kernel's early-out on the nearest hit so far skips most of them). A ``BOUND``
    row and the rows it holds (its leaf bounds and triangles) are kept, dropped and moved as
    one."""
    all_prims = np.ascontiguousarray(primitives, dtype=np.float64)
    if all_prims.ndim != 2 or all_prims.shape[1] < 19:
        raise ValueError(f"primitives must be (M, 20) packed rows, got {all_prims.shape}")
    if len(all_prims) == 0:
        return all_prims
    heads = (all_prims[:, 0] != _TRIANGLE) & (all_prims[:, 0] != _LEAF_BOUND)
    block = np.cumsum(heads) - 1  # the rows a BOUND holds belong to it
    prims = all_prims if heads.all() else all_prims[heads]
    t_ow = np.linalg.inv(T_world_optical)
    c = prims[:, 1:4] @ t_ow[:3, :3].T + t_ow[:3, 3]
    rad = prims[:, 16]
    finite = np.isfinite(rad)
    tan_x = math.tan(0.5 * math.radians(camera.hfov_deg))
    tan_y = math.tan(0.5 * math.radians(camera.vfov_deg))
    keep = ~finite.copy()
    rr = np.where(finite, rad, 0.0)
    # Distance of the sphere centre to each side plane of the frustum (outward normals).
    nx = 1.0 / math.sqrt(1.0 + tan_x * tan_x)
    ny = 1.0 / math.sqrt(1.0 + tan_y * tan_y)
    inside = (
        (c[:, 2] > -rr)
        & ((c[:, 0] - tan_x * c[:, 2]) * nx < rr)
        & ((-c[:, 0] - tan_x * c[:, 2]) * nx < rr)
        & ((c[:, 1] - tan_y * c[:, 2]) * ny < rr)
        & ((-c[:, 1] - tan_y * c[:, 2]) * ny < rr)
        & (np.linalg.norm(c, axis=1) - rr < 1.5 * camera.max_range_m)
    )
    keep |= finite & inside
    sel = np.nonzero(keep)[0]
    dist = np.where(finite[sel], np.linalg.norm(c[sel], axis=1) - rr[sel], np.inf)
    order = sel[np.argsort(dist, kind="stable")]
    if len(prims) == len(all_prims):
        return np.ascontiguousarray(prims[order])
    rank = np.full(len(prims), -1)
    rank[order] = np.arange(len(order))
    row_rank = rank[block]
    rows = np.nonzero(row_rank >= 0)[0]
    rows = rows[np.argsort(row_rank[rows], kind="stable")]
    return np.ascontiguousarray(all_prims[rows])


@numba.njit(cache=True, parallel=True, fastmath=False)
def _cast_kernel(
    origin: NDArray[np.float64],
    dirs: NDArray[np.float64],
    prims: NDArray[np.float64],
    max_t: float,
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
    """Nearest intersection of rays ``origin + t dirs[i]`` (unit dirs (N, 3)) with packed
    primitives (M, 20): t (N,) (inf: none within ``max_t``), primitive row (N,) (-1) and
    |cos| between the ray and the surface normal (N,). A ray that misses a bound row's
    sphere (``BOUND``, ``LEAF_BOUND``) skips the rows it holds."""
    n = dirs.shape[0]
    m = prims.shape[0]
    t_out = np.full(n, np.inf)
    idx_out = np.full(n, -1, dtype=np.int64)
    cos_out = np.zeros(n)
    ox, oy, oz = origin[0], origin[1], origin[2]
    for i in numba.prange(n):
        dx, dy, dz = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        best = max_t
        best_j = -1
        best_cos = 0.0
        j = -1
        while j + 1 < m:
            j += 1
            kind = int(prims[j, 0])
            cx, cy, cz = prims[j, 1], prims[j, 2], prims[j, 3]
            br = prims[j, 16]
            if kind != 0:
                # Bounding-sphere culling: skip when the ray misses the sphere or the sphere
                # lies beyond the nearest hit so far (a BOUND row: with its triangles).
                lx, ly, lz = cx - ox, cy - oy, cz - oz
                tca = lx * dx + ly * dy + lz * dz
                d2 = lx * lx + ly * ly + lz * lz - tca * tca
                if tca < -br or d2 > br * br or tca - br > best:
                    if kind >= 5:
                        j += int(prims[j, 19])
                    continue
            if kind >= 5:  # a bound whose sphere the ray meets: on to the rows it holds
                continue
            if kind == 0:  # plane through c with normal R[:, 2]
                nx, ny, nz = prims[j, 6], prims[j, 9], prims[j, 12]
                den = nx * dx + ny * dy + nz * dz
                if abs(den) < 1e-12:
                    continue
                t = (nx * (cx - ox) + ny * (cy - oy) + nz * (cz - oz)) / den
                if _EPS_T < t < best:
                    best = t
                    best_j = j
                    best_cos = abs(den)
            elif kind == 1:  # oriented box: slabs in the local frame
                px, py, pz = ox - cx, oy - cy, oz - cz
                t_near = -np.inf
                t_far = np.inf
                axis_near = -1
                ok = True
                for a in range(3):
                    ux, uy, uz = prims[j, 4 + a], prims[j, 7 + a], prims[j, 10 + a]
                    o_l = px * ux + py * uy + pz * uz
                    d_l = dx * ux + dy * uy + dz * uz
                    h = prims[j, 13 + a]
                    if abs(d_l) < 1e-12:
                        if abs(o_l) > h:
                            ok = False
                            break
                        continue
                    t1 = (-h - o_l) / d_l
                    t2 = (h - o_l) / d_l
                    if t1 > t2:
                        t1, t2 = t2, t1
                    if t1 > t_near:
                        t_near = t1
                        axis_near = a
                    if t2 < t_far:
                        t_far = t2
                    if t_near > t_far:
                        ok = False
                        break
                if not ok or axis_near < 0:
                    continue
                if _EPS_T < t_near < best:
                    a = axis_near
                    d_l = dx * prims[j, 4 + a] + dy * prims[j, 7 + a] + dz * prims[j, 10 + a]
                    best = t_near
                    best_j = j
                    best_cos = abs(d_l)
            elif kind == 2:  # capped cylinder about axis R[:, 2]
                ax, ay, az = prims[j, 6], prims[j, 9], prims[j, 12]
                rad = prims[j, 13]
                hl = prims[j, 15]
                px, py, pz = ox - cx, oy - cy, oz - cz
                o_par = px * ax + py * ay + pz * az
                d_par = dx * ax + dy * ay + dz * az
                opx, opy, opz = px - o_par * ax, py - o_par * ay, pz - o_par * az
                dpx, dpy, dpz = dx - d_par * ax, dy - d_par * ay, dz - d_par * az
                qa = dpx * dpx + dpy * dpy + dpz * dpz
                qb = 2.0 * (opx * dpx + opy * dpy + opz * dpz)
                qc = opx * opx + opy * opy + opz * opz - rad * rad
                if qa > 1e-14:
                    disc = qb * qb - 4.0 * qa * qc
                    if disc >= 0.0:
                        t = (-qb - np.sqrt(disc)) / (2.0 * qa)
                        if _EPS_T < t < best and abs(o_par + t * d_par) <= hl:
                            best = t
                            best_j = j
                            nxs = (opx + t * dpx) / rad
                            nys = (opy + t * dpy) / rad
                            nzs = (opz + t * dpz) / rad
                            best_cos = abs(nxs * dx + nys * dy + nzs * dz)
                if abs(d_par) > 1e-12:
                    for cap in (-hl, hl):
                        t = (cap - o_par) / d_par
                        if _EPS_T < t < best:
                            qx, qy, qz = opx + t * dpx, opy + t * dpy, opz + t * dpz
                            if qx * qx + qy * qy + qz * qz <= rad * rad:
                                best = t
                                best_j = j
                                best_cos = abs(d_par)
            elif kind == 4:  # triangle: corners c + R[:, a] (Moller-Trumbore)
                ax, ay, az = cx + prims[j, 4], cy + prims[j, 7], cz + prims[j, 10]
                e1x, e1y, e1z = prims[j, 5] - prims[j, 4], prims[j, 8] - prims[j, 7], \
                    prims[j, 11] - prims[j, 10]
                e2x, e2y, e2z = prims[j, 6] - prims[j, 4], prims[j, 9] - prims[j, 7], \
                    prims[j, 12] - prims[j, 10]
                px, py, pz = dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x
                det = e1x * px + e1y * py + e1z * pz
                if abs(det) < 1e-15:
                    continue
                inv = 1.0 / det
                sx, sy, sz = ox - ax, oy - ay, oz - az
                u = (sx * px + sy * py + sz * pz) * inv
                if u < 0.0 or u > 1.0:
                    continue
                qx, qy, qz = sy * e1z - sz * e1y, sz * e1x - sx * e1z, sx * e1y - sy * e1x
                v = (dx * qx + dy * qy + dz * qz) * inv
                if v < 0.0 or u + v > 1.0:
                    continue
                t = (e2x * qx + e2y * qy + e2z * qz) * inv
                if _EPS_T < t < best:
                    nx = e1y * e2z - e1z * e2y
                    ny = e1z * e2x - e1x * e2z
                    nz = e1x * e2y - e1y * e2x
                    nn = np.sqrt(nx * nx + ny * ny + nz * nz)
                    best = t
                    best_j = j
                    best_cos = abs(nx * dx + ny * dy + nz * dz) / nn
            else:  # sphere
                rad = prims[j, 13]
                px, py, pz = ox - cx, oy - cy, oz - cz
                b = px * dx + py * dy + pz * dz
                c = px * px + py * py + pz * pz - rad * rad
                disc = b * b - c
                if disc < 0.0:
                    continue
                t = -b - np.sqrt(disc)
                if _EPS_T < t < best:
                    best = t
                    best_j = j
                    hx = (px + t * dx) / rad
                    hy = (py + t * dy) / rad
                    hz = (pz + t * dz) / rad
                    best_cos = abs(hx * dx + hy * dy + hz * dz)
        if best_j >= 0:
            t_out[i] = best
            idx_out[i] = best_j
            cos_out[i] = best_cos
    return t_out, idx_out, cos_out


def warmup() -> None:
    """Compile (or load from the cache) the ray-casting kernel; nodes call this at start."""
    from chair_perception.core.scenes import (
        make_box,
        make_cylinder,
        make_plane,
        make_sphere,
        pack_solids,
    )

    prims = pack_solids([make_plane((0, 0, 0), (0, 0, 1)), make_box((2, 0, 0.5), (0.5, 0.5, 0.5)),
                         make_cylinder((2, 1, 0), (2, 1, 1), 0.1), make_sphere((2, -1, 0.5), 0.2)])
    dirs = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    _cast_kernel(np.array([0.0, 0.0, 1.0]), dirs, prims, 10.0)
