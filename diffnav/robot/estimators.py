"""Estimators: image motion to the quantities controllers and odometers use.

- ``LateralSpeeds``: angular image speeds of the left and right lateral fields of a ring
  (rad/s, positive front-to-back; the robot's own rotation removed).
- ``Odometer``: Distance1 and Distance2, integrals of the lateral image speeds (Section 5).
- ``FrontalRange``: range ahead by virtual peering of a paraxial pair (Section 2).
- ``Egomotion``: distance and rotation of each step from two rings by interpolation,
  integrated into a path (Section 5, Fig. 9).
"""

from __future__ import annotations

import functools
import math

import jax.numpy as jnp
import numpy as np

import rendering as R
from rendering.checks import safe_div

from ..vision import egomotion as ego
from ..vision.dense import patch_origins
from ..vision.range import virtual_peering
from ..vision.ring import DERIVATIVES, contrast_energy, i2a_ring, i2a_ring_local, ring_windows, shift_ring, texture_gate
from .params import param, params_dataclass
from .part import Part, part

__all__ = ["Egomotion", "FrontalRange", "LateralSpeeds", "Odometer"]


@functools.lru_cache(maxsize=16)
def _lateral_windows(n: int, window_deg: float, shape: str = "box"):
    """Windows about +-90 deg (concrete: the local I2A reads their support), and the
    window's mean of sin^2: a wall parallel to the path moves at ``v sin^2(theta) / d``, so
    dividing by it converts the measured speed to the perpendicular value ``v / d``."""
    w = np.asarray(ring_windows(n, (math.pi / 2, -math.pi / 2), math.radians(window_deg), shape=shape))
    az = 2 * math.pi * np.arange(n) / n
    return w, float((w[0] * np.sin(az) ** 2).sum() / w[0].sum())


@params_dataclass
class LateralParams:
    ref_step: float = param(1.0, low=0.0, high=2.0, low_open=True, unit="ring units", doc="I2A reference step")
    min_texture: float = param(3e-4, low=0.0, high=1.0, low_open=True, unit="1/unit^2",
                               doc="texture energy relative to the rings' contrast (vision.relative_texture) "
                                   "below which a side's image speed is gated out")
    energy_floor: float = param(0.0, low=0.0, high=1.0, unit="1/unit^2",
                                doc="I2A's prior of no motion (with a warm start: of no change from the last step) "
                                    "worth a window of this texture energy relative to the rings' contrast, as "
                                    "min_texture (vision.i2a_ring_local's energy_floor times "
                                    "vision.contrast_energy); 0: none")


@part
class LateralSpeeds(Part):
    """Image speeds of the lateral fields (windows of ``window_deg`` about +-90 deg: ``"box"``,
    or ``"hann"``, tapering to zero at its edges) of the ``ring``, by I2A against the previous
    ring, after the robot's known rotation is taken out of the current ring in software. ``levels == 1``: local Lanczos I2A (fast); ``> 1``: FFT references, coarse to
    fine. Writes ``omega_left``, ``omega_right`` (rad/s, scaled to the perpendicular
    direction: ``v / d`` for a wall parallel to the path at ``d`` m) and ``texture`` (2,).
    ``derivative`` (local I2A): ``i2a_ring_local``'s, ``"exact"`` (default) or
    ``"linearised"`` (the last iteration's Jacobian standing for every iteration's: a
    forward-mode tuning step of the cruise task about 3.4x its forward rollouts against
    4.9x; at the 1-2 units a step that closed loops see, the derivative by the motion
    within 0.1 % of the exact one in the median and 3 % at most, off beyond 3 units and
    by the reference step:
    ``vision.ring.LINEARISED_NOTE``). ``warm_start``: each step's I2A iterations start from
    the previous step's (gated) shifts instead of 0 (``i2a_ring_local``'s ``guess``; the
    state then holds them beside the ring): image speeds change little from step to step,
    so the iterations start near the answer, and the linearised derivative, exact at
    convergence, holds where image motion is large (10 blurred random rings, 3-4 units:
    the derivative by the motion within 9e-4 from a guess 0.3 units off, against 0.46 and
    3.4 from 0). Where texture is faint, warm and cold runs part: on a 4.5 cm grating
    0.48 m away (relative texture energy 3e-7 against the other wall's 1e-4) a warm and a
    cold run of one robot read 0.41 and 0.37 rad/s by its 22nd step and then took
    different paths (the warm one into the wall at a damping of 0.48). Over 128 random
    moving-grating worlds the warm start hit walls less often (dampings 0.3 / 0.4 / 0.5 /
    0.6: 6 / 1 / 1 / 0 robots against 15 / 6 / 3 / 2) and settled 2-6x closer to the
    law's ratio (the task's loss 1.5e-5 against 9e-5 at damping 1). The parameter
    ``energy_floor`` (per unit^2, relative to the rings' contrast as ``min_texture``:
    times ``vision.contrast_energy``, so that a photograph's low contrast does not
    read as faint texture; traced and tunable): ``i2a_ring_local``'s (with ``levels >
    1``: ``i2a_ring``'s) prior of no motion (with a warm start: of no change from the
    last step) worth a window of that texture energy, 0 (default): none.
    In faint windows the iterates then hardly move and the linearised derivative holds
    there too. On the randomised gratings, warm and
    linearised, the damping's gradient at 0.6 / 0.7 / 0.8 s was 15 / 350 / 1700 % off
    without a floor, 0.6 / 1.4 / 0.6 % with an absolute floor of 1e-6 and 0.2 / 0.4 /
    0.5 % with 1e-5 (the faint grating's windows 3e-7, a textured wall's 1e-4); the task
    takes 3e-4 relative (``tasks/_corridor.linearised``)."""

    window_deg: float = 30.0
    window: str = "box"
    iterations: int = 4
    levels: int = 1
    max_shift: float = 6.0
    derivative: str = "exact"
    warm_start: bool = False

    name = "lateral"
    Params = LateralParams
    reads = ("ring", "turn", "t", "dt")
    writes = ("omega_left", "omega_right", "texture")
    signals = ("omega_left", "omega_right")

    def __post_init__(self):
        from rendering.checks import check_int, check_positive
        check_positive("LateralSpeeds.window_deg", self.window_deg)
        check_int("LateralSpeeds.iterations", self.iterations, minimum=1)
        check_int("LateralSpeeds.levels", self.levels, minimum=1)
        check_positive("LateralSpeeds.max_shift", self.max_shift)
        if self.warm_start and self.levels != 1:
            raise ValueError(f"LateralSpeeds.warm_start needs levels=1 (the local I2A), got levels={self.levels}")
        if self.derivative not in DERIVATIVES:
            raise ValueError(f"LateralSpeeds.derivative must be one of {', '.join(DERIVATIVES)}, "
                             f"got {self.derivative!r}")

    def init(self, params, bus):
        ring = bus["ring"]
        return ((ring, jnp.zeros(ring.shape[:-1] + (2,), ring.dtype)) if self.warm_start else ring), {}

    def step(self, params, state, bus):
        prev, last = state if self.warm_start else (state, None)
        ring, dt = bus["ring"], bus["dt"]
        n = ring.shape[-1]
        if n % (2 ** (self.levels - 1)):
            raise ValueError(f"LateralSpeeds.levels={self.levels} needs a ring size divisible by {2 ** (self.levels - 1)}")
        windows, sin2 = _lateral_windows(n, self.window_deg, self.window)
        unit = 2 * math.pi / n
        # the robot's own rotation (known: its turn rate) is taken out of the current ring by
        # an FFT shift before I2A measures what is left, the translation's image motion: the
        # pathwise derivative of the estimate with respect to a rotation then cancels (the
        # band-limited shift is exact for the filtered ring). Started instead from the known
        # rotation (I2A's own shift of the reference), the estimate responded to a rotation
        # by 0.1-0.7 rad/s per rad, which the centring law's rate term amplified into a
        # pathwise gradient growing several-fold a step at gains of 3 and more.
        rot = -bus["turn"] * dt / unit
        derotated = shift_ring(ring, -rot)
        floor = params.energy_floor * contrast_energy(prev, derotated)  # relative -> intensity^2 per unit^2
        if self.levels == 1:
            est = i2a_ring_local(prev, derotated, step=params.ref_step, window=windows, iterations=self.iterations,
                                 max_shift=self.max_shift, derivative=self.derivative, guess=last,
                                 energy_floor=floor)
        else:
            est = i2a_ring(prev, derotated, step=params.ref_step, window=windows, iterations=self.iterations,
                           levels=self.levels, energy_floor=floor)
        value = est.value
        # a side without texture gives no information: gated out smoothly. The gate reads the
        # texture energy relative to the rings' contrast: with an absolute threshold (1e-5)
        # photographs (RMS contrast 0.035) were gated on the nearer wall, whose pattern looks
        # coarser (energy 4e-6 there), read 0.15-0.5 of its speed and turned the robot into it
        gate = texture_gate(est.confidence, prev, derotated, params.min_texture)
        s = value * gate  # (2,) units this step
        out = {"omega_left": s[0] * unit / dt / sin2, "omega_right": -s[1] * unit / dt / sin2,
               "texture": est.confidence}
        return ((ring, s) if self.warm_start else ring), out


def distance1_rate(omega_left, omega_right):
    """Integrand of Distance1: ``omega_L + omega_R``."""
    return omega_left + omega_right


def distance2_rate(omega_left, omega_right):
    """Integrand of Distance2: ``4 / (1/omega_L + 1/omega_R) = 4 wL wR / (wL + wR)``
    (independent of the lateral position); zero when either side has no image motion."""
    wl, wr = jnp.maximum(omega_left, 0.0), jnp.maximum(omega_right, 0.0)
    return safe_div(4.0 * wl * wr, wl + wr, eps=1e-9)


@part
class Odometer(Part):
    """Visual odometers: ``distance1`` and ``distance2`` (rad), the integrals of
    ``distance1_rate`` and ``distance2_rate`` of the lateral image speeds."""

    name = "odometer"
    reads = ("omega_left", "omega_right", "dt")
    writes = ("distance1", "distance2")

    def init(self, params, bus):
        z = jnp.zeros((), jnp.float32)
        return (z, z), {}

    def step(self, params, state, bus):
        wl, wr, dt = bus["omega_left"], bus["omega_right"], bus["dt"]
        d1 = state[0] + distance1_rate(wl, wr) * dt
        d2 = state[1] + distance2_rate(wl, wr) * dt
        return (d1, d2), {"distance1": d1, "distance2": d2}


@params_dataclass
class FrontalParams:
    blur: float = param(1.5, low=0.0, high=8.0, unit="px",
                        doc="Gaussian low-pass of both views before I2A (traced: at least 0.1)")
    agreement: float = param(0.15, low=0.0, high=10.0,
                             doc="spread of the central patches' log depths at which the confidence falls to "
                                 "1/e (0: no check, confidence 1)")


@part
class FrontalRange(Part):
    """Range ahead (m) by virtual peering of the ``paraxial`` views: the median depth of
    the central 2 x 2 patches (``patch`` px, ``iterations`` of I2A), both views low-passed
    by ``blur`` px first. Writes ``frontal_range``.

    Why the low-pass: texture near the pixel's period aliases. The frontal task's
    checkered end wall seen by the 32 x 24 px pair: beyond 1.1 m its squares are under
    1.5 px and, unfiltered, the wall 2 m away read 0.44-0.56 m (0.68 m at 1.5 m, 0.86 at
    1.2), while 0.25 m away read 1.12 m; the robot slowed on such readings 1.7-2 m from
    the wall and the task's loss was chaotic in its parameters (the stop's softness:
    gradient 2.6e4 against a difference of 0.0034). With 1.5 px: 1.2 m reads 0.88, beyond
    it 3.3 m and more, 1 m to 0.25 m within 2 % (measured at 13 distances).

    Why the agreement check: beyond about 1.1 m the squares are unresolved and the four
    central patches disagree (log depths spread by 0.15 to over 1 at 1.2-2.7 m, 0.87-0.95
    m read at 2.2-2.7 m by three of them 2 cm off the midline), while at 0.25-1.1 m they
    agree within 2 % (spread under 0.02). ``frontal_confidence`` is ``exp(-(s /
    agreement)^2)`` of that spread ``s``, and the range blends nearness, ``1 / range = c /
    median + (1 - c) / MAX_RANGE``: a disagreeing reading reads as nothing near. With 0.2,
    up to 3 cm off the midline and 0.03 rad turned, no wall at 1.2 m or beyond reads
    nearer than 1.1 m, and 0.25-1 m within 3 % at a confidence of at least 0.9 (the same
    bounds hold at the default 0.15); it made the frontal task's loss smooth in the stop's
    softness up to 0.5 m (there: 330 % off unchecked, 0.07 % checked), but a 1 m ramp,
    slowing from 1.3 m, was 47 % off. 0.15 makes softness 0.05-1 m within 1.4 % and keeps
    the blur 0.8-3 within 2.7 %; 0.1 rejected more but left the blur's gradient rough at
    0.8 px (17 % off)."""

    patch: int = 8
    iterations: int = 3

    name = "frontal"
    Params = FrontalParams
    reads = ("paraxial", "paraxial_baseline", "paraxial_focal")
    writes = ("frontal_range", "frontal_confidence")

    def init(self, params, bus):
        return (), {"frontal_range": jnp.asarray(R.MAX_RANGE, jnp.float32),
                    "frontal_confidence": jnp.zeros((), jnp.float32)}

    def step(self, params, state, bus):
        H, W = bus["paraxial"].shape[-2:]
        oy, ox = patch_origins(H, W, self.patch, self.patch)
        h, w = len(oy) // 2, len(ox) // 2  # the central 2 x 2 patches of the grid, measured alone
        region = (int(oy[h - 1]), int(oy[h]) + self.patch, int(ox[w - 1]), int(ox[w]) + self.patch)
        centre = virtual_peering(bus["paraxial"], baseline=bus["paraxial_baseline"], focal=bus["paraxial_focal"],
                                 patch=self.patch, iterations=self.iterations, levels=1, blur=params.blur,
                                 region=region).depth
        median = jnp.median(centre)
        logs = jnp.log(jnp.clip(centre, 1e-3, R.MAX_RANGE))
        spread2 = jnp.mean((logs - jnp.mean(logs)) ** 2)
        k = params.agreement
        on = k > 0
        c = jnp.where(on, jnp.exp(-spread2 / jnp.maximum(k * k, 1e-12)), 1.0)  # k^2 may underflow; 0: no check
        near = c / jnp.maximum(median, 1e-3) + (1.0 - c) / R.MAX_RANGE
        return (), {"frontal_range": jnp.where(on, 1.0 / near, median), "frontal_confidence": c}


@params_dataclass
class EgomotionParams:
    rotation_step: float = param(math.radians(2.0), low=0.0, high=0.2, low_open=True, unit="rad",
                                 doc="software rotation of the reference rings")


@part
class Egomotion(Part):
    """Each step's distance (m) and rotation (rad, CCW) from the ``rings`` (rear, front)
    of the previous step and the rear ring now, by interpolation alone (``separation``
    must be the ``RingPairSensor``'s), integrated into a path estimate. Writes
    ``ego_distance``, ``ego_rotation``, ``ego_confidence`` and ``ego_pose`` (3,): the
    integrated (x, y, yaw) from the start pose. Sensors see the world at the start of a
    step, before the body moves: step k's estimate is the motion of step k - 1, and its
    ``ego_pose`` estimates the ``pose`` signal of step k - 1."""

    separation: float = 0.04
    iterations: int = 2
    refine: int = 0

    name = "egomotion"
    Params = EgomotionParams
    reads = ("rings", "pose")
    writes = ("ego_distance", "ego_rotation", "ego_confidence", "ego_pose")

    def init(self, params, bus):
        return (bus["rings"], jnp.asarray(bus["pose"], jnp.float32)), {}

    def step(self, params, state, bus):
        refs, p = state
        e = ego.egomotion(refs[0], refs[1], bus["rings"][0], separation=self.separation,
                          rotation_step=params.rotation_step, iterations=self.iterations, refine=self.refine)
        # the step's translation along the heading halfway through its rotation
        mid = p[2] + 0.5 * e.rotation
        new = jnp.stack([p[0] + e.distance * jnp.cos(mid), p[1] + e.distance * jnp.sin(mid), p[2] + e.rotation])
        out = {"ego_distance": e.distance, "ego_rotation": e.rotation, "ego_confidence": e.confidence,
               "ego_pose": new}
        return (bus["rings"], new), out
