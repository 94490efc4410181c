"""Closed-loop simulation: a differential-drive robot that sees with a panoramic ring.

Functional API (Brax/gymnax style): ``env = Env(config)``; ``state = env.reset(key,
params, scene, pose)``; ``state, signals = env.step(state, params, scene)``;
``rollout(env, params, scene, key, pose)`` scans ``step`` over ``config.horizon`` steps.
Every gain, set point, filter width, reference step and noise level is a traced leaf of
``Params`` (differentiable, batchable with ``vmap``); sizes, horizon and structural
switches are static fields of the frozen ``Config``.

Each step renders the ring at the robot's pose, low-pass filters it, measures the image
shift of the left and right lateral fields against the previous ring by I2A, removes the
known rotation (the robot's own yaw rate), and converts it to angular image speeds
``omega_L``, ``omega_R`` (rad/s, positive front-to-back, scaled to the perpendicular
direction: ``v / d`` for a wall parallel to the path at distance ``d``). Controllers turn these into
speed and turn-rate commands; first-order actuators with limits move the robot.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import rendering as R
from rendering._util import pytree_dataclass

from . import controllers, filters, flow
from ._checks import check_positive_int

_PARAM_RANGES = {
    # name: (low, high) allowed; None = unbounded
    "centring_gain": (0.0, None), "centring_damping": (0.0, None), "speed_setpoint": (0.0, None), "speed_gain": (0.0, None),
    "cruise_speed": (0.0, None), "stop_distance": (0.0, None), "stop_softness": (0.0, None), "blur": (0.0, None), "ref_step": (0.0, None),
    "min_texture": (0.0, None), "max_speed": (0.0, None), "max_turn": (0.0, None), "lag": (0.0, None), "image_noise": (0.0, None),
    "actuator_noise": (0.0, None),
}
_STRICT = {"stop_softness", "min_texture", "speed_setpoint", "blur", "ref_step", "max_speed", "max_turn", "lag", "stop_distance"}


@pytree_dataclass
class Params:
    """Tunable parameters (all traced leaves). Units: rad/s, m/s, m, s, ring units."""

    centring_gain: float = 2.0  # rad/s per unit normalised imbalance
    centring_damping: float = 3.0  # s, rate term of the centring law
    speed_setpoint: float = 1.0  # rad/s, target omega_L + omega_R (speed control)
    speed_gain: float = 0.3
    cruise_speed: float = 0.12  # m/s, commanded speed without speed control; initial speed
    stop_distance: float = 0.2  # m, frontal stop distance (frontal control)
    stop_softness: float = 0.15  # m, the speed ramps down over this range above the stop distance
    blur: float = 1.5  # ring units, Gaussian low-pass before I2A
    ref_step: float = 1.0  # ring units, I2A reference step
    max_speed: float = 0.3
    max_turn: float = 1.5
    lag: float = 0.2  # s, first-order actuator time constant
    min_texture: float = 1e-5  # texture energy below which a side's image speed is ignored
    image_noise: float = 0.0  # intensity standard deviation per unit
    actuator_noise: float = 0.0  # relative standard deviation of the speed actuator

    def check(self) -> "Params":
        """Raise ``ValueError`` naming any non-finite or out-of-range concrete parameter."""
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, jax.core.Tracer):
                continue
            a = np.asarray(v, np.float64)
            if not np.all(np.isfinite(a)):
                raise ValueError(f"params.{f.name} must be finite, got {a.tolist()}")
            lo, _ = _PARAM_RANGES[f.name]
            if f.name in _STRICT and np.any(a <= lo):
                raise ValueError(f"params.{f.name} must be > {lo}, got {a.tolist()}")
            if np.any(a < lo):
                raise ValueError(f"params.{f.name} must be >= {lo}, got {a.tolist()}")
        return self


@dataclasses.dataclass(frozen=True)
class Config:
    """Static configuration: shapes, horizon and which controllers run."""

    n_units: int = 250
    dt: float = 0.1  # s
    horizon: int = 200
    window_deg: float = 30.0  # width of each lateral field (box windows about +-90 deg)
    iterations: int = 4  # I2A iterations per measurement
    levels: int = 1  # I2A pyramid levels (n_units divisible by 2**(levels-1)); 1: local I2A
    max_shift: float = 6.0  # ring units: largest image shift per step beyond the known rotation
    speed_control: bool = False
    frontal_control: bool = False
    frontal_baseline: float = 0.02  # m, virtual peering baseline
    frontal_size: tuple[int, int] = (32, 24)  # paraxial views (width, height) px
    robot_radius: float = 0.05  # m, a ring depth below this is a collision
    checkpoint: bool = True  # jax.checkpoint the step inside rollouts (memory ~ horizon)
    noise: bool = False  # draw image and actuator noise (params.image_noise, actuator_noise)

    def __post_init__(self):
        check_positive_int("config.n_units", self.n_units, minimum=8)
        check_positive_int("config.horizon", self.horizon, minimum=1)
        check_positive_int("config.iterations", self.iterations)
        check_positive_int("config.levels", self.levels)
        if self.n_units % (2 ** (self.levels - 1)):
            raise ValueError(f"config.n_units ({self.n_units}) must be divisible by 2**(levels-1)")
        for name in ("dt", "window_deg", "frontal_baseline", "robot_radius", "max_shift"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"config.{name} must be a finite number > 0, got {v!r}")


class State(NamedTuple):
    pose: jax.Array  # (3,) x, y, yaw
    speed: jax.Array  # m/s
    turn: jax.Array  # rad/s
    ring: jax.Array  # (N,) filtered previous ring
    distance1: jax.Array  # rad (integral of wL + wR)
    distance2: jax.Array
    imbalance: jax.Array  # previous normalised lateral imbalance
    travelled: jax.Array  # m, ground truth path length
    t: jax.Array
    collided: jax.Array  # bool, sticky
    key: jax.Array


class Signals(NamedTuple):
    pose: jax.Array
    speed: jax.Array
    omega_left: jax.Array
    omega_right: jax.Array
    speed_command: jax.Array
    turn_command: jax.Array
    distance1: jax.Array
    distance2: jax.Array
    travelled: jax.Array
    frontal_range: jax.Array
    min_depth: jax.Array
    collided: jax.Array


class Env:
    """The corridor robot (see the module docstring)."""

    def __init__(self, config: Config | None = None):
        self.config = config or Config()
        c = self.config
        self.ring = R.Ring(n_units=c.n_units, acceptance=2 * math.pi / c.n_units)
        # concrete (NumPy) weights: i2a_ring_local reads the windows' supports statically
        self.windows = np.asarray(flow.ring_windows(c.n_units, (math.pi / 2, -math.pi / 2), math.radians(c.window_deg),
                                                    shape="box"))
        # a wall parallel to the path moves at v sin^2(theta) / d: the window's mean of sin^2
        # converts its measured speed to the perpendicular (theta = 90 deg) value v / d
        az = 2 * math.pi * np.arange(c.n_units) / c.n_units
        w0 = self.windows[0]
        self.sin2 = float((w0 * np.sin(az) ** 2).sum() / w0.sum())
        w, h = c.frontal_size
        self.frontal = R.paraxial_pair(c.frontal_baseline, R.Pinhole(width=w, height=h, fov=math.radians(40)))
        self.frontal_focal = (w / 2) / math.tan(math.radians(40) / 2)

    # -- sensing ---------------------------------------------------------------
    def _look(self, params, scene, pose, t, key):
        out = R.render(scene, self.ring, pose, t)
        img = out.intensity
        if self.config.noise:
            img = img + params.image_noise * jax.random.normal(key, out.intensity.shape)
        return filters.blur_ring(img, params.blur, radius=6), jnp.min(out.depth)

    def _frontal_range(self, scene, pose, t):
        if not self.config.frontal_control:
            return jnp.asarray(R.MAX_RANGE, jnp.float32)
        from . import peering

        views = R.render(scene, self.frontal, pose, t).intensity
        rm = peering.virtual_peering(views, baseline=self.config.frontal_baseline, focal=self.frontal_focal,
                                     patch=8, iterations=3, levels=1)
        d = rm.depth[rm.depth.shape[0] // 2 - 1: rm.depth.shape[0] // 2 + 1,
                     rm.depth.shape[1] // 2 - 1: rm.depth.shape[1] // 2 + 1]
        return jnp.median(d)

    # -- API -------------------------------------------------------------------
    def reset(self, key, params: Params, scene: R.Scene, pose) -> State:
        if not isinstance(params, Params):
            raise ValueError(f"params must be diffnav.sim.Params, got {type(params).__name__}")
        params.check()
        R.check_pose(pose)
        pose = jnp.asarray(pose, jnp.float32)
        k1, k2 = jax.random.split(key)
        ring, _ = self._look(params, scene, pose, jnp.zeros(()), k1)
        z = jnp.zeros((), jnp.float32)
        return State(pose, jnp.asarray(params.cruise_speed, jnp.float32), z, ring, z, z, z, z, z,
                     jnp.zeros((), bool), k2)

    def step(self, state: State, params: Params, scene: R.Scene) -> tuple[State, Signals]:
        c = self.config
        dt = c.dt
        if c.noise:
            key, k_img, k_act = jax.random.split(state.key, 3)
        else:  # no random draws at all: threefry is costly on the CPU
            key = k_img = k_act = state.key
        ring, min_depth = self._look(params, scene, state.pose, state.t, k_img)
        unit = 2 * math.pi / c.n_units
        # remove the known rotation: the previous ring, turned in software as the robot
        # turned, is the reference (the rotation is the estimate's starting point)
        rot = -state.turn * dt / unit
        if c.levels == 1:
            est = flow.i2a_ring_local(state.ring, ring, step=params.ref_step, window=self.windows,
                                      iterations=c.iterations, initial=rot, max_shift=c.max_shift)
            value = est.value - rot
        else:  # coarse to fine needs the whole ring: FFT shifts
            prev = flow.shift_ring(state.ring, rot)
            est = flow.i2a_ring(prev, ring, step=params.ref_step, window=self.windows,
                                iterations=c.iterations, levels=c.levels)
            value = est.value
        # a side without texture (or motion) gives no information: gate it out smoothly
        gate = est.confidence**2 / (est.confidence**2 + params.min_texture**2)
        s = value * gate  # (2,) units this step
        omega_l = s[0] * unit / dt / self.sin2
        omega_r = -s[1] * unit / dt / self.sin2
        imb = controllers.imbalance(omega_l, omega_r)
        # the first step sees no motion yet (no imbalance) and the second has no previous
        # imbalance to differentiate against
        imb = jnp.where(state.t > dt / 2, imb, 0.0)
        prev = jnp.where(state.t > 1.5 * dt, state.imbalance, imb)
        turn_cmd = controllers.centring(imb, prev, gain=params.centring_gain, damping=params.centring_damping, dt=dt)
        if c.speed_control:
            v_cmd = controllers.speed_control(state.speed, omega_l, omega_r, setpoint=params.speed_setpoint,
                                              gain=params.speed_gain)
        else:
            v_cmd = jnp.asarray(params.cruise_speed, jnp.float32) + 0 * state.speed
        frange = self._frontal_range(scene, state.pose, state.t)
        if c.frontal_control:
            v_cmd = controllers.frontal_stop(v_cmd, frange, stop_distance=params.stop_distance,
                                             softness=params.stop_softness)
        v_cmd = jnp.clip(v_cmd, 0.0, params.max_speed)
        turn_cmd = jnp.clip(turn_cmd, -params.max_turn, params.max_turn)
        a = dt / (params.lag + dt)
        if c.noise:
            v_cmd = v_cmd * (1 + params.actuator_noise * jax.random.normal(k_act))
        v = state.speed + a * (v_cmd - state.speed)
        w = state.turn + a * (turn_cmd - state.turn)
        collided = state.collided | (min_depth < c.robot_radius)
        v = jnp.where(collided, 0.0, v)
        w = jnp.where(collided, 0.0, w)
        x, y, yaw = state.pose[0], state.pose[1], state.pose[2]
        pose = jnp.stack([x + v * jnp.cos(yaw) * dt, y + v * jnp.sin(yaw) * dt, yaw + w * dt])
        d1 = state.distance1 + controllers.distance1_rate(omega_l, omega_r) * dt
        d2 = state.distance2 + controllers.distance2_rate(omega_l, omega_r) * dt
        new = State(pose, v, w, ring, d1, d2, imb, state.travelled + v * dt, state.t + dt, collided, key)
        sig = Signals(pose, v, omega_l, omega_r, v_cmd, turn_cmd, d1, d2, new.travelled, frange, min_depth, collided)
        return new, sig


def check_start(scene: R.Scene, pose, *, clearance: float = 0.05) -> None:
    """Raise ``ValueError`` if a start ``pose`` is inside an obstacle or outside the walls.

    Outside means that the rays to the left and right of the robot hit nothing.
    """
    R.check_pose(pose)
    p = np.asarray(pose, np.float64)
    cy = scene.cylinders
    for c, r, m in zip(np.asarray(cy.center), np.asarray(cy.radius), np.asarray(cy.mask)):
        if m and np.hypot(*(p[:2] - c)) < r + clearance:
            raise ValueError(f"start pose {p.tolist()} is inside (or within {clearance} m of) a cylinder at {c.tolist()}")
    bx = scene.boxes
    for c, h, yaw, m in zip(np.asarray(bx.center), np.asarray(bx.half), np.asarray(bx.yaw), np.asarray(bx.mask)):
        if not m:
            continue
        d = p[:2] - c
        lx = math.cos(yaw) * d[0] + math.sin(yaw) * d[1]
        ly = -math.sin(yaw) * d[0] + math.cos(yaw) * d[1]
        if abs(lx) < h[0] + clearance and abs(ly) < h[1] + clearance:
            raise ValueError(f"start pose {p.tolist()} is inside (or within {clearance} m of) a box at {c.tolist()}")
    side = R.Ring(n_units=4)
    dep = np.asarray(R.render(scene, side, jnp.asarray(p, jnp.float32)).depth)
    if dep[1] >= R.MAX_RANGE or dep[3] >= R.MAX_RANGE:
        raise ValueError(f"start pose {p.tolist()} is outside the corridor (no wall to its left or right)")
    if min(dep) < clearance:
        raise ValueError(f"start pose {p.tolist()} is within {clearance} m of a wall")


def rollout(env: Env, params: Params, scene: R.Scene, key, pose) -> tuple[State, Signals]:
    """Run ``env.config.horizon`` steps from ``pose``; returns the final state and the
    per-step ``Signals`` stacked along a leading time axis. Batch with ``vmap`` over
    ``params``, ``scene``, ``key`` or ``pose``."""
    state = env.reset(key, params, scene, pose)
    body = (lambda s, _: env.step(s, params, scene))
    if env.config.checkpoint:
        body = jax.checkpoint(body)
    return jax.lax.scan(body, state, None, length=env.config.horizon)
