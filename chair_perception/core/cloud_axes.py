"""Which way a cloud's frame points: the optical convention, or another one read from its rays.

The topic contract has ``/camera/points`` in an optical frame (z forward, x right, y down), and
the camera drivers of real cameras publish so. A simulator's depth camera often does not:
Gazebo's gives its points in the camera link's own frame (x forward, y left, z up, REP 103),
under a frame name whose ``/tf_static`` pose is that link's. The points are the same rays in
other coordinates, so the preprocessor turns them into the optical convention before anything
else, and the mount read from ``/tf_static`` is turned the same way; the rest of the pipeline
(registration, the camera's focal length read from the rays, the chair map's field of view)
then sees an optical camera.

An organised cloud (H, W, 3) says which of its axes is which: its rays point, on the mean,
along the forward axis; a pixel's right-hand neighbour's ray is turned towards the right axis
and the one below towards the down axis, whatever the ranges measured (noise moves a point
along its ray). :func:`cloud_axes` reads the three from the rays and snaps them to the frame's
axes, so the answer is one of the 24 turns of a right-handed frame by quarter turns, exact.
An unorganised cloud has no pixel order: its rays give the forward axis only, and +z forward
is taken as optical, +x forward as x forward, y left, z up.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

_OPTICAL_NAMES = (("right", "left"), ("down", "up"), ("forward", "backward"))


@dataclass(frozen=True)
class CloudAxes:
    """A cloud frame's axes against the optical convention: optical coordinate ``i`` is
    ``sign[i]`` times the cloud's coordinate ``index[i]``."""

    index: tuple[int, int, int]
    sign: tuple[int, int, int]

    def __post_init__(self) -> None:
        if sorted(self.index) != [0, 1, 2] or any(s not in (-1, 1) for s in self.sign):
            raise ValueError(f"not a signed permutation: index {self.index}, sign {self.sign}")
        if np.linalg.det(self.R_cloud_optical) < 0.0:
            raise ValueError(f"index {self.index}, sign {self.sign} is a mirror, not a turn")

    @property
    def is_optical(self) -> bool:
        return self.index == (0, 1, 2) and self.sign == (1, 1, 1)

    @property
    def R_cloud_optical(self) -> NDArray[np.float64]:
        """3×3 rotation taking optical coordinates to the cloud frame's (``p_cloud = R
        p_optical``); its columns are the optical axes in cloud coordinates."""
        r = np.zeros((3, 3))
        for i, (k, s) in enumerate(zip(self.index, self.sign, strict=True)):
            r[k, i] = float(s)
        return r

    def to_optical(self, points: ArrayLike) -> Any:
        """``points`` (..., 3) in the optical convention: the same array when the frame is
        optical, else a new one of the same dtype (exact: a quarter turn moves and negates
        coordinates, NaN stays NaN)."""
        if self.is_optical:
            return points
        p = np.asarray(points)
        out = p[..., list(self.index)]
        for i, s in enumerate(self.sign):
            if s < 0:
                np.negative(out[..., i], out=out[..., i])
        return out

    def optical_pose(self, t_cloud: ArrayLike) -> NDArray[np.float64]:
        """``T_x_optical`` (4, 4) of a cloud frame whose pose is ``T_x_cloud``."""
        out = np.array(t_cloud, dtype=np.float64)
        out[:3, :3] = out[:3, :3] @ self.R_cloud_optical
        return out

    def cloud_pose(self, t_optical: ArrayLike) -> NDArray[np.float64]:
        """``T_x_cloud`` (4, 4) of a cloud frame whose optical frame's pose is
        ``T_x_optical`` (the inverse of :meth:`optical_pose`)."""
        out = np.array(t_optical, dtype=np.float64)
        out[:3, :3] = out[:3, :3] @ self.R_cloud_optical.T
        return out

    def describe(self) -> str:
        """The cloud frame's axes in words, e.g. ``x forward, y left, z up``."""
        words = []
        for k, axis in enumerate("xyz"):
            i = self.index.index(k)
            words.append(f"{axis} {_OPTICAL_NAMES[i][0 if self.sign[i] > 0 else 1]}")
        return ", ".join(words)


#: The topic contract's frame: z forward, x right, y down.
OPTICAL = CloudAxes((0, 1, 2), (1, 1, 1))
#: A camera body frame (REP 103): x forward, y left, z up.
X_FORWARD = CloudAxes((1, 2, 0), (-1, -1, 1))


def _snap(v: NDArray[np.float64], allowed: list[int], dominance: float) -> tuple[int, int] | None:
    """The axis among ``allowed`` that ``v`` points along and its sign, if that component is
    ``dominance`` times every other allowed one; else None."""
    mags = np.abs(v[allowed])
    order = np.argsort(mags)[::-1]
    best = allowed[int(order[0])]
    if len(allowed) > 1 and mags[order[0]] < dominance * mags[order[1]]:
        return None
    if not mags[order[0]] > 0.0:
        return None
    return best, (1 if v[best] > 0.0 else -1)


def cloud_axes(points: ArrayLike, min_rays: int = 50, stride: int = 2) -> CloudAxes | None:
    """The axes of the frame a camera's cloud is in (see the module docstring), or None when
    the cloud cannot tell: fewer than ``min_rays`` valid points (or neighbour pairs), rays
    that do not share a forward direction, pixel steps along no one axis, or a mirrored image.

    ``points``: (H, W, 3) organised or (P, 3) / (1, P, 3) unorganised, NaN invalid; every
    ``stride``-th row and column of an organised cloud is read.
    """
    p = np.asarray(points)
    if p.ndim == 2:
        p = p[None]
    if p.ndim != 3 or p.shape[-1] != 3 or not np.issubdtype(p.dtype, np.number):
        return None
    organised = min(p.shape[:2]) >= 2
    if organised and stride > 1 and min(p.shape[:2]) >= 2 * stride:
        p = p[::stride, ::stride]
    p = p.astype(np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        norm = np.sqrt(np.einsum("...i,...i->...", p, p))
        valid = np.isfinite(norm) & (norm > 0.0)
        if int(valid.sum()) < min_rays:
            return None
        u = np.where(valid[..., None], p / np.where(valid, norm, 1.0)[..., None], 0.0)
    forward = u[valid].mean(axis=0)
    a = int(np.argmax(np.abs(forward)))
    if abs(forward[a]) < 0.5:  # not the rays of one camera (wider than about 120 degrees)
        return None
    sa = 1 if forward[a] > 0.0 else -1
    if not organised:
        if (a, sa) == (2, 1):
            return OPTICAL
        if (a, sa) == (0, 1):
            return X_FORWARD
        return None
    pairs_c = valid[:, 1:] & valid[:, :-1]
    pairs_r = valid[1:] & valid[:-1]
    if int(pairs_c.sum()) < min_rays or int(pairs_r.sum()) < min_rays:
        return None
    step_c = (u[:, 1:] - u[:, :-1])[pairs_c].mean(axis=0)
    step_r = (u[1:] - u[:-1])[pairs_r].mean(axis=0)
    others = [k for k in range(3) if k != a]
    right = _snap(step_c, others, 3.0)
    down = _snap(step_r, others, 3.0)
    if right is None or down is None or right[0] == down[0]:
        return None
    index = (right[0], down[0], a)
    sign = (right[1], down[1], sa)
    r = np.zeros((3, 3))
    for i, (k, s) in enumerate(zip(index, sign, strict=True)):
        r[k, i] = float(s)
    if np.linalg.det(r) < 0.0:  # a mirrored image is no camera's
        return None
    return CloudAxes(index, sign)


class AxesReader:
    """The axes of each cloud frame, read from its clouds (:func:`cloud_axes`) until one tells
    them; a frame whose first ``tries`` clouds cannot tell is taken as optical for good, the
    topic contract's frame (reading costs up to tens of milliseconds a cloud)."""

    def __init__(self, tries: int = 10) -> None:
        self.tries = int(tries)
        self._axes: dict[str, CloudAxes] = {}
        self._fails: dict[str, int] = {}
        #: The axes of the last cloud's frame; None while its clouds have told none.
        self.last: CloudAxes | None = None
        #: Whether the last cloud was the first of its frame to tell axes that are not
        #: optical, after clouds that could not (and were taken as optical).
        self.found_late = False

    def axes_of(self, points: ArrayLike, frame_id: str = "") -> CloudAxes | None:
        """The axes of the frame ``frame_id`` this cloud is in (None: not told yet)."""
        axes = self._axes.get(frame_id)
        self.found_late = False
        if axes is None:
            axes = cloud_axes(points)
            fails = self._fails.get(frame_id, 0)
            if axes is not None:
                self._axes[frame_id] = axes
                self.found_late = fails > 0 and not axes.is_optical
            elif fails + 1 >= self.tries:
                self._axes[frame_id] = OPTICAL
            else:
                self._fails[frame_id] = fails + 1
        self.last = axes
        return axes

    def to_optical(self, points: ArrayLike, frame_id: str = "") -> Any:
        """The cloud in the optical convention (as it is while its frame's axes are untold)."""
        axes = self.axes_of(points, frame_id)
        return points if axes is None else axes.to_optical(points)
