"""Dynamics: the body that the commands move, and its clearance from the world.

``Kinematic`` (the default) is a differential-drive robot moved by first-order actuators
with limits; a collision (its footprint, a disc of ``radius`` m, touching any wall, box
or cylinder) stops it for good and is reported in the ``collided`` signal, never hidden.
``clearance(scene, xy, height)`` is the distance from the body's axis to the nearest
object's surface, from the scene's geometry (no sensor involved).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import rendering as R
from rendering.checks import safe_div, safe_sqrt

from .params import param, params_dataclass
from .part import Part, part

__all__ = ["Body", "Kinematic", "clearance", "check_clearance"]

_FAR = 1e6  # m: clearance where no object is


def _segment_distance(p, a, b):
    e = b - a
    t = jnp.clip(jnp.sum((p - a) * e, -1) / jnp.maximum(jnp.sum(e * e, -1), 1e-12), 0.0, 1.0)
    d = a + t[..., None] * e - p
    return safe_sqrt(jnp.sum(d * d, -1))


def _box_distance(p, center, half, yaw):
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    d = p - center
    lx, ly = c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]
    qx, qy = jnp.abs(lx) - half[..., 0], jnp.abs(ly) - half[..., 1]
    ox, oy = jnp.maximum(qx, 0.0), jnp.maximum(qy, 0.0)
    return safe_sqrt(ox * ox + oy * oy) + jnp.minimum(jnp.maximum(qx, qy), 0.0)  # signed: < 0 inside


def _in_reach(z, height):
    """Objects whose vertical extent (K, 2) overlaps the body, from the floor to ``height``."""
    return (z[:, 0] <= height) & (z[:, 1] >= 0.0)


def _distances(scene: R.Scene, xy, height):
    """(kind, distances (K,)) for walls, boxes and cylinders, ``_FAR`` where masked out."""
    out = []
    w = scene.walls
    if w.mask.shape[0]:
        d = _segment_distance(xy[None, :], w.p0, w.p1)
        out.append(("wall", jnp.where(w.mask & _in_reach(w.z, height), d, _FAR)))
    b = scene.boxes
    if b.mask.shape[0]:
        d = _box_distance(xy[None, :], b.center, b.half, b.yaw)
        out.append(("box", jnp.where(b.mask & _in_reach(b.z, height), d, _FAR)))
    c = scene.cylinders
    if c.mask.shape[0]:
        r = xy[None, :] - c.center
        d = safe_sqrt(jnp.sum(r * r, -1)) - c.radius
        out.append(("cylinder", jnp.where(c.mask & _in_reach(c.z, height), d, _FAR)))
    return out


def clearance(scene: R.Scene, xy, height: float = 0.3):
    """Distance (m) from the point ``xy`` (2,) to the nearest wall, box or cylinder that
    reaches below ``height`` m (negative inside a box or cylinder; ``1e6`` in an empty
    world). Differentiable in ``xy`` and the geometry."""
    ds = [d for _, d in _distances(scene, jnp.asarray(xy, jnp.float32), height)]
    return jnp.min(jnp.concatenate(ds)) if ds else jnp.asarray(_FAR, jnp.float32)


# compiled (once a capacity and height): op by op, a task's first batch compiled each of
# its operations (0.8 s of its checks)
_distances_jit = jax.jit(lambda scene, xy, height: dict(_distances(scene, xy, height)), static_argnums=2)


def check_clearance(scene: R.Scene, pose, radius: float, *, height: float = 0.3) -> None:
    """Raise ``ValueError`` if a concrete start ``pose``'s footprint (a disc of ``radius``
    m) touches an object, naming the object's kind and the clearance."""
    R.check_pose(pose)
    p = np.asarray(pose, np.float64)
    ds = _distances_jit(scene, jnp.asarray(p[:2], jnp.float32), height)
    for kind in ("wall", "box", "cylinder"):  # ``_distances``'s order (a dict's keys come back sorted)
        if kind not in ds:
            continue
        d = np.asarray(ds[kind])
        k = int(np.argmin(d)) if d.size else 0
        if d.size and d[k] < radius:
            raise ValueError(f"start pose {p.tolist()} is within {radius} m of a {kind} (its footprint "
                             f"overlaps {kind} {k}: clearance {d[k]:.3f} m)")


class Body(NamedTuple):
    """The body's state: ``pose`` (3,) = (x m, y m, yaw rad), ``speed`` (m/s), ``turn``
    (rad/s), ``travelled`` (m, ground-truth path length), ``collided`` (bool, sticky),
    ``failed`` (bool, sticky: a command or pose was not finite)."""

    pose: jax.Array
    speed: jax.Array
    turn: jax.Array
    travelled: jax.Array
    collided: jax.Array
    failed: jax.Array


@params_dataclass
class KinematicParams:
    max_speed: float = param(0.3, low=0.0, high=2.0, low_open=True, unit="m/s", doc="speed limit")
    max_turn: float = param(1.5, low=0.0, high=10.0, low_open=True, unit="rad/s", doc="turn-rate limit")
    lag: float = param(0.2, low=0.0, high=5.0, low_open=True, unit="s", doc="first-order actuator time constant")
    actuator_noise: float = param(0.0, low=0.0, high=1.0, doc="relative standard deviation of the speed (noise=True)")


@part
class Kinematic(Part):
    """Differential drive: ``speed += a (clip(speed_command) - speed)`` and likewise the
    turn rate, ``a = dt / (lag + dt)``; then the pose moves by one Euler step, or, where
    that step would carry the footprint into an object, to the contact, where the robot
    stops for good (``collided``; continuous in the parameters). ``radius``
    (m): the footprint, a disc; ``height`` (m): objects reaching below it can be hit.
    Writes ``pose`` (after the step), ``speed``, ``travelled``, ``collided`` and
    ``clearance`` (m, from the footprint's edge at the start of the step) and ``failed``: a
    non-finite command, start pose or state (inside ``jit`` no error can be raised) stops
    the robot for good at its last finite pose (the origin if it never had one), flagged,
    instead of spreading NaN through the rollout."""

    radius: float = 0.05
    height: float = 0.3
    noise: bool = False

    name = "body"
    Params = KinematicParams
    reads = ("speed_command", "turn_command", "scene", "dt")
    writes = ("pose", "speed", "travelled", "collided", "clearance", "speed_command", "turn_command", "failed")
    signals = ("pose", "speed", "travelled", "collided", "clearance", "speed_command", "turn_command", "failed")

    def init(self, params, bus):
        z = jnp.zeros((), jnp.float32)
        v0 = jnp.asarray(bus.get("speed_command", 0.0), jnp.float32)
        pose = jnp.asarray(bus["pose"], jnp.float32)
        bad = ~jnp.all(jnp.isfinite(pose))
        pose = jnp.where(jnp.isfinite(pose), pose, 0.0)
        return Body(pose, jnp.where(bad, 0.0, v0), z, z, jnp.zeros((), bool), bad), {}

    def observe(self, body: Body) -> dict:
        """What the body puts on the bus at the start of a step."""
        return {"pose": body.pose, "speed": body.speed, "turn": body.turn}

    def step(self, params, body: Body, bus):
        dt = bus["dt"]
        failed = body.failed | ~(jnp.isfinite(bus["speed_command"]) & jnp.isfinite(bus["turn_command"]))
        v_cmd = jnp.clip(jnp.where(failed, 0.0, bus["speed_command"]), 0.0, params.max_speed)
        w_cmd = jnp.clip(jnp.where(failed, 0.0, bus["turn_command"]), -params.max_turn, params.max_turn)
        if self.noise:
            v_cmd = v_cmd * (1 + params.actuator_noise * jax.random.normal(bus["key"]))
        a = dt / (params.lag + dt)
        v = body.speed + a * (v_cmd - body.speed)
        w = body.turn + a * (w_cmd - body.turn)
        gap = clearance(bus["scene"], body.pose[:2], self.height) - self.radius
        collided = body.collided | (gap < 0)
        v = jnp.where(collided | failed, 0.0, v)
        w = jnp.where(collided | failed, 0.0, w)
        x, y, yaw = body.pose[0], body.pose[1], body.pose[2]
        pose = jnp.stack([x + v * jnp.cos(yaw) * dt, y + v * jnp.sin(yaw) * dt, yaw + w * dt])
        # a step that would carry the footprint into an object ends at the contact (the
        # fraction of the step at which the clearance, linear along the straight step,
        # reaches zero) and the robot stops there: the pose, speed and the time of contact
        # are continuous in the parameters. (Stopped at the start of the next step instead,
        # a robot moved a whole step or none, and the loss jumped as the contact crossed
        # a step: measured, the cruise task's blur gradient 23 % off a central difference.)
        end = clearance(bus["scene"], pose[:2], self.height) - self.radius
        hit = ~collided & (end < 0)
        frac = jnp.where(hit, jnp.clip(safe_div(gap, gap - end), 0.0, 1.0), 1.0)
        pose = body.pose + frac * (pose - body.pose)
        v, w, collided = frac * v, frac * w, collided | hit
        failed = failed | ~jnp.all(jnp.isfinite(pose))
        pose = jnp.where(failed, body.pose, pose)
        v, w = jnp.where(failed, 0.0, v), jnp.where(failed, 0.0, w)
        new = Body(pose, v, w, body.travelled + v * dt, collided, failed)
        return new, {"pose": pose, "speed": v, "travelled": new.travelled, "collided": collided, "clearance": gap,
                     "speed_command": v_cmd, "turn_command": w_cmd, "failed": failed}
