"""Cameras: panoramic rings, pinholes, and rigs of several views.

All cameras here are level (no pitch or roll), so every pixel column shares one azimuth:
a camera is a grid of ``columns x rows`` rays given by per-column azimuths and per-ray
elevation slopes, which lets the caster intersect vertical geometry once per column.

Sign conventions: azimuth is measured counter-clockwise from the robot's heading
(positive to the left); elevation is positive upwards. Integer sizes are static; angles,
heights and offsets are traced leaves (differentiable, batchable).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._cpu import cos_sin
from .checks import check_finite, check_int, check_positive, pytree_dataclass

FWHM_TO_SIGMA = 1.0 / (2.0 * math.sqrt(2.0 * math.log(2.0)))


def _is_number(x) -> bool:
    """True for concrete numbers (not tracers or the placeholders JAX unflattens with)."""
    return isinstance(x, (int, float, np.number)) or (isinstance(x, np.ndarray) and x.ndim == 0)


def _checkable(x) -> bool:
    """A concrete number or array (not a tracer, nor a placeholder JAX unflattens with)."""
    return _is_number(x) or (isinstance(x, (jax.Array, np.ndarray)) and not isinstance(x, jax.core.Tracer))


class RayGrid(NamedTuple):
    """Rays of a camera in its own frame.

    azimuth: (C,) rad; tan_el: (C, R) tangent of elevation; sigma_h, sigma_v: (C, R)
    angular standard deviations (rad) of each ray's Gaussian footprint, horizontal and
    vertical.
    """

    azimuth: jax.Array
    tan_el: jax.Array
    sigma_h: jax.Array
    sigma_v: jax.Array


def _sample_spread(s: int) -> tuple[np.ndarray, float, float]:
    """For ``s`` > 1 rays per unit: their offsets in units of sigma_w (+-1.5), sigma_w and
    the ray spacing in units of the acceptance sigma: spacing = 3 sigma_w / (s - 1), and
    sigma_w^2 + spacing^2 = 1."""
    r = 3.0 / (s - 1)
    sw = 1.0 / math.sqrt(1.0 + r * r)
    return np.linspace(-1.5, 1.5, s), sw, r * sw


@pytree_dataclass(static=("n_units", "samples", "soft_edges"))
class Ring:
    """A panoramic ring of ``n_units`` photoreceptors around the horizon.

    Unit ``i`` looks at azimuth ``2 pi i / n_units`` (unit 0 straight ahead, then
    counter-clockwise: unit ``n/4`` looks left). Each unit has a Gaussian acceptance
    function of full width at half maximum ``acceptance`` (rad) and integrates over an
    elevation band of ``elevation_band`` (rad) about the horizon. ``samples`` rays per
    unit spread across the acceptance function smooth occlusion edges (1: a single ray
    whose texture lookup is filtered by the acceptance function). ``height`` (m) is the
    ring's height above z = 0. ``soft_edges``: each ray sees the nearest vertical edge
    (silhouettes, box corners, wall ends) as its footprint covers it, so the image is
    continuous in the camera's pose and the scene's geometry and gradients by them include
    what crossing an edge changes (about 8x the render's cost: ``rendering/_edges.py``);
    otherwise an edge crossing a ray is a jump. Renders to shape ``(n_units,)``.
    """

    n_units: int = 250
    samples: int = 1
    acceptance: float = 2 * math.pi / 250
    elevation_band: float = math.radians(1.0)
    height: float = 0.15
    soft_edges: bool = False

    def __post_init__(self):
        check_int("n_units", self.n_units, minimum=1)
        check_int("samples", self.samples, minimum=1)
        if not isinstance(self.soft_edges, bool):
            raise ValueError(f"soft_edges must be True or False, got {self.soft_edges!r}")
        if _is_number(self.acceptance):
            check_positive("acceptance", self.acceptance)
            check_positive("elevation_band", self.elevation_band)
        if _checkable(self.height):  # a traced height (jit, vmap, grad) is not inspected
            check_finite("height", self.height)

    @property
    def image_shape(self) -> tuple[int, ...]:
        return (self.n_units,)

    def grid(self) -> RayGrid:
        n, s = self.n_units, self.samples
        sig = jnp.asarray(self.acceptance) * FWHM_TO_SIGMA
        base = (np.arange(n) * (2 * math.pi / n)).astype(np.float32)  # static: constant trigonometry
        if s > 1:
            # samples at +-1.5 sigma_w (Gaussian weights of sigma_w), each filtered by a
            # Gaussian as wide as the sample spacing (narrower ones alias: the comb of
            # samples then passes texture detail that moves erratically as the ring
            # turns), with sigma_w^2 + spacing^2 = sigma^2: the acceptance is kept
            off, sw, step = _sample_spread(s)
            off = jnp.asarray(off * sw, jnp.float32)  # in units of sigma
            az = (base[:, None] + off[None, :] * sig).reshape(-1)
            sig_h = sig * step + jnp.zeros_like(az)
        else:
            az = base
            sig_h = sig + jnp.zeros_like(az)
        sig_v = jnp.asarray(self.elevation_band) / math.sqrt(12.0) + jnp.zeros_like(az)
        return RayGrid(az, jnp.zeros_like(az)[:, None], sig_h[:, None], sig_v[:, None])

    def combine(self, x: jax.Array) -> jax.Array:
        """Reduce a (C, R) rendered grid to the image: acceptance-weighted over samples."""
        if self.samples == 1:
            return x[:, 0]
        off = _sample_spread(self.samples)[0]  # in units of sigma_w
        w = np.exp(-0.5 * off**2)
        w = jnp.asarray(w / w.sum(), jnp.float32)
        return x[:, 0].reshape(self.n_units, self.samples) @ w

    def combine_ids(self, ids: jax.Array) -> jax.Array:
        """Object ids of the unit's central sample (ids are not averaged)."""
        return ids[:, 0].reshape(self.n_units, self.samples)[:, (self.samples - 1) // 2]


@pytree_dataclass(static=("width", "height"))
class Pinhole:
    """A level pinhole camera of ``width x height`` pixels and horizontal ``fov`` (rad).

    Image column 0 is the left edge, row 0 the top. Pixels are square; the focal length
    is ``F = (width / 2) / tan(fov / 2)`` pixels. Each pixel's footprint is a Gaussian of
    ``blur`` pixels standard deviation (0.5 by default, close to a box filter's).
    ``mount_height`` (m) is the optical centre's height. Renders to ``(height, width)``.
    """

    width: int = 64
    height: int = 48
    fov: float = math.radians(60.0)
    mount_height: float = 0.15
    blur: float = 0.5

    def __post_init__(self):
        check_int("width", self.width, minimum=1)
        check_int("height", self.height, minimum=1)
        if _is_number(self.fov):
            f = float(self.fov)
            if not (0 < f < math.pi):
                raise ValueError(f"fov must be in (0, pi) rad, got {f!r}")
            check_positive("blur", self.blur)
        if _checkable(self.mount_height):
            check_finite("mount_height", self.mount_height)

    @property
    def image_shape(self) -> tuple[int, ...]:
        return (self.height, self.width)

    @property
    def focal(self):
        """Focal length in pixels."""
        return (self.width / 2) / jnp.tan(jnp.asarray(self.fov) / 2)

    def grid(self) -> RayGrid:
        F = self.focal
        x = jnp.arange(self.width, dtype=jnp.float32) - (self.width - 1) / 2  # right
        y = (self.height - 1) / 2 - jnp.arange(self.height, dtype=jnp.float32)  # up
        rho = jnp.sqrt(x * x + F * F)
        az = jnp.arctan2(-x, F)
        tan_el = y[None, :] / rho[:, None]
        sig_h = (self.blur * F / (rho * rho))[:, None] + jnp.zeros_like(tan_el)
        sig_v = self.blur / rho[:, None] / (1 + tan_el**2)
        return RayGrid(az, tan_el, sig_h, sig_v)

    def combine(self, x: jax.Array) -> jax.Array:
        """(C, R) = (width, height) grid to the (height, width) image."""
        return x.T

    combine_ids = combine


@pytree_dataclass
class Rig:
    """Several copies of one camera mounted on the robot.

    ``mounts`` (V, 3): per view ``(forward, left, yaw)`` in the robot frame (m, m, rad).
    Renders to ``(V, *camera.image_shape)``.
    """

    camera: Ring | Pinhole
    mounts: jax.Array

    @property
    def image_shape(self) -> tuple[int, ...]:
        return (self.mounts.shape[0],) + self.camera.image_shape

    def poses(self, pose) -> jax.Array:
        """(V, 3): each view's world pose ``(x, y, yaw)`` from the robot's ``pose`` (3,)
        (``mount_pose`` of each mount); ``render_each(scene, rig.camera, rig.poses(pose))``
        is ``render(scene, rig, pose)``."""
        return jax.vmap(mount_pose, (None, 0))(pose, self.mounts)


def mount_pose(pose, mount) -> jax.Array:
    """(3,): the world pose ``(x, y, yaw)`` of a camera mounted at ``mount = (forward,
    left, yaw)`` (m, m, rad, the robot's frame) on a robot at ``pose = (x, y, yaw)``."""
    pose, mount = jnp.asarray(pose, jnp.float32), jnp.asarray(mount, jnp.float32)
    c, s = cos_sin(pose[2])
    return jnp.stack([pose[0] + c * mount[0] - s * mount[1], pose[1] + s * mount[0] + c * mount[1],
                      pose[2] + mount[2]])


def lateral_pair(camera: Pinhole | None = None) -> Rig:
    """Left- and right-looking views (yaw +90 and -90 deg) for viewing corridor walls."""
    cam = camera or Pinhole()
    return Rig(cam, jnp.array([[0.0, 0.0, math.pi / 2], [0.0, 0.0, -math.pi / 2]]))


def paraxial_pair(baseline: float, camera: Pinhole | None = None) -> Rig:
    """Two forward views ``baseline`` metres apart, left view first (virtual peering)."""
    b = check_positive("baseline", baseline)
    cam = camera or Pinhole()
    return Rig(cam, jnp.array([[0.0, b / 2, 0.0], [0.0, -b / 2, 0.0]]))


def ring_pair(separation: float, camera: Ring | None = None) -> Rig:
    """Two rings ``separation`` metres apart on the fore-aft axis, rear ring first."""
    L = check_positive("separation", separation)
    cam = camera or Ring()
    return Rig(cam, jnp.array([[-L / 2, 0.0, 0.0], [L / 2, 0.0, 0.0]]))
