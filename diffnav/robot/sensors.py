"""Sensors: cameras mounted on the robot, rendering the world at the body's pose.

Their images are differentiable in the pose only (``_pose_jacobian``: the ray caster's
reverse pass was most of a rollout gradient's cost); the scene and the time are constants.

Each writes its (filtered) images to the bus; none is recorded as a signal by default
(images are large: add their names to ``Robot(record=...)`` to keep them).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

import rendering as R

from ..vision.filters import blur_image, blur_ring
from ._pose_jacobian import intensity as look
from .params import param, params_dataclass
from .part import Part, part

__all__ = ["RingSensor", "RingPairSensor", "PinholeSensor", "ParaxialSensor"]

_BLUR_RADIUS = 36  # ring units: the static support of the Gaussian low-pass (3 x the largest blur)


@params_dataclass
class RingParams:
    blur: float = param(1.5, low=0.25, high=12.0, unit="ring units", doc="Gaussian low-pass before image motion")
    image_noise: float = param(0.0, low=0.0, high=1.0, doc="intensity standard deviation per unit (noise=True)")


def _noisy(img, params, bus, noise: bool):
    if not noise:
        return img
    return img + params.image_noise * jax.random.normal(bus["key"], img.shape)


class _Camera(Part):
    """A sensor that renders every step, at the start pose too (``_look``)."""

    def _look(self, params, bus) -> dict:
        raise NotImplementedError

    def init(self, params, bus):
        return (), self._look(params, bus)

    def step(self, params, state, bus):
        return (), self._look(params, bus)


@part
class RingSensor(_Camera):
    """A level panoramic ring of ``n_units`` photoreceptors at ``height`` m, each with an
    acceptance of ``acceptance`` units (FWHM) sampled by ``samples`` rays (``soft_edges``:
    see ``rendering.Ring``). Writes ``ring`` (n_units,) low-pass filtered by ``params.blur``
    and ``min_depth`` (m, the nearest object the ring sees; a signal)."""

    n_units: int = 250
    height: float = 0.15
    acceptance: float = 1.0
    samples: int = 1
    noise: bool = False
    soft_edges: bool = False

    name = "ring"
    Params = RingParams
    reads = ("scene", "pose", "t")
    writes = ("ring", "min_depth")
    signals = ("min_depth",)

    def camera(self) -> R.Ring:
        return R.Ring(n_units=self.n_units, acceptance=self.acceptance * 2 * math.pi / self.n_units, height=self.height,
                      samples=self.samples, soft_edges=self.soft_edges)

    def _look(self, params, bus):
        intensity, depth = look(bus["scene"], self.camera(), bus["pose"], bus["t"])
        img = _noisy(intensity, params, bus, self.noise)
        return {"ring": blur_ring(img, params.blur, radius=min(_BLUR_RADIUS, (img.shape[-1] - 1) // 2)),
                "min_depth": jnp.min(depth)}


@part
class RingPairSensor(RingSensor):
    """Two level rings ``separation`` m apart on the fore-aft axis, centred on the body.
    Writes ``rings`` (2, n_units) = (rear, front), low-pass filtered."""

    separation: float = 0.04

    name = "rings"
    writes = ("rings", "min_depth")

    def _look(self, params, bus):
        intensity, depth = look(bus["scene"], R.ring_pair(self.separation, self.camera()), bus["pose"], bus["t"])
        img = _noisy(intensity, params, bus, self.noise)
        return {"rings": blur_ring(img, params.blur, radius=min(_BLUR_RADIUS, (img.shape[-1] - 1) // 2)),
                "min_depth": jnp.min(depth)}


@params_dataclass
class ImageParams:
    blur: float = param(0.5, low=0.1, high=3.0, unit="px", doc="Gaussian low-pass before image motion")
    image_noise: float = param(0.0, low=0.0, high=1.0, doc="intensity standard deviation per pixel (noise=True)")


@part
class PinholeSensor(_Camera):
    """A forward-looking level pinhole camera (``width`` x ``height`` px, horizontal field
    ``fov_deg``). Writes ``image`` (height, width), low-pass filtered, and ``focal`` (px)."""

    width: int = 64
    height: int = 48
    fov_deg: float = 60.0
    mount_height: float = 0.15
    noise: bool = False

    name = "pinhole"
    Params = ImageParams
    reads = ("scene", "pose", "t")
    writes = ("image", "focal")
    signals = ()

    def camera(self):
        return R.Pinhole(width=self.width, height=self.height, fov=math.radians(self.fov_deg),
                         mount_height=self.mount_height)

    @property
    def focal(self) -> float:
        return (self.width / 2) / math.tan(math.radians(self.fov_deg) / 2)

    def _look(self, params, bus):
        img = look(bus["scene"], self.camera(), bus["pose"], bus["t"])[0]
        img = _noisy(img, params, bus, self.noise)
        return {"image": blur_image(img, params.blur, radius=3), "focal": self.focal}


@part
class ParaxialSensor(Part):
    """Two forward-looking pinholes ``baseline`` m apart side by side (virtual peering).
    Writes ``paraxial`` (2, height, width) = (left, right) views, ``paraxial_baseline`` (m)
    and ``paraxial_focal`` (px)."""

    baseline: float = 0.02
    width: int = 32
    height: int = 24
    fov_deg: float = 40.0

    name = "paraxial"
    reads = ("scene", "pose", "t")
    writes = ("paraxial", "paraxial_baseline", "paraxial_focal")
    signals = ()

    def _look(self, bus):
        cam = R.paraxial_pair(self.baseline, R.Pinhole(width=self.width, height=self.height,
                                                       fov=math.radians(self.fov_deg)))
        views = look(bus["scene"], cam, bus["pose"], bus["t"])[0]
        focal = (self.width / 2) / math.tan(math.radians(self.fov_deg) / 2)
        return {"paraxial": views, "paraxial_baseline": self.baseline, "paraxial_focal": focal}

    def init(self, params, bus):
        return (), {}

    def step(self, params, state, bus):
        return (), self._look(bus)
