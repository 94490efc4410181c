"""A differential-drive body simulated by MuJoCo MJX: wheels, casters, mass and friction.

``MJXDrive`` is a body part like ``Kinematic`` (the robot's ``body=``): the controllers'
speed and turn commands become the two wheels' speed targets (velocity servos), and MJX
integrates the rigid-body dynamics with contacts, ``substeps`` steps of
``dt / substeps`` per control period. Rollouts differentiate in forward mode
(``jax.jvp``, ``jax.jacfwd``: a few parameters at a time); reverse mode (``jax.grad``,
so ``diffnav.tune``) does not pass MJX's constraint solver, a ``while_loop`` until
convergence: with one solver iteration, which MJX runs without the loop, the robot's
motion was wrong (centring 72 % of the width off, measured). The robot (``robot_mjcf``): a chassis (a vertical
capsule of ``radius``, ``mass`` kg), two driven spherical wheels of ``wheel_radius`` m,
``track`` m apart, with friction ``params.friction``, and two frictionless casters.

The world's walls, boxes and cylinders are geoms of the same MJCF model, one per slot of
the scene's capacity (``world_mjcf``, in the layout ``rendering.mjcf.dump`` writes), so
one compiled model serves every world of a batch: each step writes the scene's geometry
(traced: it may differ per robot and be differentiated) into the model's geom positions,
sizes and orientations; unused slots stand far away. The floor is a plane at z = 0.
The chassis touching an object (its clearance under 5 mm: contacts are soft, and a
wheel or caster may touch first) sets the sticky ``collided`` flag;
unlike the kinematic body the robot is not stopped: it pushes, slides and turns as
the contact forces make it.

Checked against CPU MuJoCo (``mujoco.mj_step`` on the same MJCF): ``tests/test_mjx.py``.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rendering.checks import check_int, check_positive

from .dynamics import clearance
from .params import param, params_dataclass
from .part import Part, part

__all__ = ["MJXDrive", "MJXState", "robot_mjcf", "world_geometry", "world_mjcf"]

_AWAY = 1.0e3  # m: where unused slots stand
_WALL = 5e-4  # m: half the thickness of a wall's box (its faces 0.5 mm from the wall's plane)


def world_mjcf(walls: int, boxes: int, cylinders: int, geometry=None) -> str:
    """The world's geoms for a capacity: a floor plane and one geom per slot (placeholders
    far away, which ``MJXDrive`` moves each step; or ``geometry``, the (pos, size, quat)
    arrays of ``world_geometry``, written in). World geoms collide with the robot only."""
    g = ['<geom name="floor" type="plane" size="0 0 0.05" contype="1" conaffinity="2"/>']
    j = 0
    for kind, n, t in (("wall", walls, "box"), ("box", boxes, "box"), ("cylinder", cylinders, "cylinder")):
        for i in range(n):
            if geometry is None:
                where = f'pos="{_AWAY + 10 * i} {_AWAY} 5" size="{"0.01 0.01 0.01" if t == "box" else "0.01 0.01"}"'
            else:
                p, sz, q = (np.asarray(a, np.float64)[j].tolist() for a in geometry)
                num = lambda xs: " ".join(repr(x) for x in xs)  # noqa: E731
                where = f'pos="{num(p)}" size="{num(sz[:3 if t == "box" else 2])}" quat="{num(q)}"'

            g.append(f'<geom name="{kind}{i}" type="{t}" {where} contype="1" conaffinity="2"/>')
            j += 1
    return "\n    ".join(g)


def robot_mjcf(*, radius: float = 0.05, wheel_radius: float = 0.03, track: float = 0.12, mass: float = 1.0,
               timestep: float = 0.005, walls: int = 0, boxes: int = 0, cylinders: int = 0, geometry=None) -> str:
    """The MJCF model: the robot (chassis, wheels ``left``/``right`` with velocity servos,
    casters) standing at the origin, and the world slots of ``world_mjcf``."""
    r, b = wheel_radius, track / 2
    return f"""<mujoco model="diffnav_drive">
  <option timestep="{timestep}" integrator="implicitfast"/>
  <worldbody>
    {world_mjcf(walls, boxes, cylinders, geometry)}
    <body name="chassis" pos="0 0 {r}">
      <freejoint name="root"/>
      <geom name="chassis" type="capsule" fromto="0 0 {2 * radius} 0 0 {2 * radius + 0.03}" size="{radius}"
            mass="{mass}" contype="2" conaffinity="1"/>
      <geom name="caster_front" type="sphere" pos="{0.8 * radius} 0 {-r / 2}" size="{r / 2}" mass="0.01"
            condim="1" priority="1" friction="0 0 0" contype="2" conaffinity="1"/>
      <geom name="caster_back" type="sphere" pos="{-0.8 * radius} 0 {-r / 2}" size="{r / 2}" mass="0.01"
            condim="1" priority="1" friction="0 0 0" contype="2" conaffinity="1"/>
      <body name="left" pos="0 {b} 0">
        <joint name="left" type="hinge" axis="0 1 0" damping="0.0001"/>
        <geom name="wheel_left" type="sphere" size="{r}" mass="0.05" priority="1" friction="1 0.005 0.0001"
              contype="2" conaffinity="1"/>
      </body>
      <body name="right" pos="0 {-b} 0">
        <joint name="right" type="hinge" axis="0 1 0" damping="0.0001"/>
        <geom name="wheel_right" type="sphere" size="{r}" mass="0.05" priority="1" friction="1 0.005 0.0001"
              contype="2" conaffinity="1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <velocity name="left" joint="left" kv="0.01" forcerange="-0.5 0.5"/>
    <velocity name="right" joint="right" kv="0.01" forcerange="-0.5 0.5"/>
  </actuator>
</mujoco>"""


@functools.lru_cache(maxsize=16)
def _models(xml: str):
    """(mujoco.MjModel, mjx.Model) of ``xml`` (built once per capacity and robot)."""
    import mujoco
    from mujoco import mjx

    m = mujoco.MjModel.from_xml_string(xml)
    with jax.ensure_compile_time_eval():  # concrete arrays, also when first asked inside a trace
        return m, mjx.put_model(m)


def _quat_z(yaw):
    return jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw), jnp.sin(yaw / 2)], -1)


def _vertical(z):
    """Centre heights and half heights (at least 1 mm) of (K, 2) vertical extents."""
    return (z[:, 0] + z[:, 1]) / 2, jnp.maximum((z[:, 1] - z[:, 0]) / 2, 1e-3)


def world_geometry(scene):
    """(pos (G, 3), size (G, 3), quat (G, 4)) of the world slots (geoms 1.., after the
    floor), or None for a scene without walls, boxes or cylinders; unused slots far away."""
    pos, size, quat, mask = [], [], [], []
    w = scene.walls
    if w.mask.shape[0]:
        e = w.p1 - w.p0
        length = jnp.sqrt(jnp.sum(e * e, -1) + 1e-12)
        zc, hz = _vertical(w.z)
        pos.append(jnp.concatenate([(w.p0 + w.p1) / 2, zc[:, None]], -1))
        size.append(jnp.stack([length / 2, jnp.full_like(length, _WALL), hz], -1))
        quat.append(_quat_z(jnp.arctan2(e[:, 1], e[:, 0])))
        mask.append(w.mask)
    b = scene.boxes
    if b.mask.shape[0]:
        zc, hz = _vertical(b.z)
        pos.append(jnp.concatenate([b.center, zc[:, None]], -1))
        size.append(jnp.concatenate([b.half, hz[:, None]], -1))
        quat.append(_quat_z(b.yaw))
        mask.append(b.mask)
    c = scene.cylinders
    if c.mask.shape[0]:
        zc, hz = _vertical(c.z)
        pos.append(jnp.concatenate([c.center, zc[:, None]], -1))
        size.append(jnp.stack([c.radius, hz, jnp.zeros_like(hz)], -1))
        quat.append(_quat_z(jnp.zeros_like(hz)))
        mask.append(c.mask)
    if not pos:
        return None
    pos, size, quat, mask = (jnp.concatenate(x) for x in (pos, size, quat, mask))
    n = pos.shape[0]
    away = jnp.stack([_AWAY + 10.0 * jnp.arange(n), jnp.full(n, _AWAY), jnp.full(n, 5.0)], -1)
    return jnp.where(mask[:, None], pos, away), jnp.where(mask[:, None], size, 0.01), quat


class MJXState(NamedTuple):
    """The body's state: the ``Body`` fields (``pose`` (3,), ``speed``, ``turn``,
    ``travelled``, ``collided``, ``failed``) and MuJoCo's ``qpos`` (9,) and ``qvel`` (8,)."""

    pose: jax.Array
    speed: jax.Array
    turn: jax.Array
    travelled: jax.Array
    collided: jax.Array
    failed: jax.Array
    qpos: jax.Array
    qvel: jax.Array


@params_dataclass
class MJXParams:
    max_speed: float = param(0.3, low=0.0, high=2.0, low_open=True, unit="m/s", doc="speed limit of the command")
    max_turn: float = param(1.5, low=0.0, high=10.0, low_open=True, unit="rad/s", doc="turn-rate limit of the command")
    wheel_gain: float = param(0.01, low=0.0, high=1.0, low_open=True, unit="N m s/rad",
                              doc="the wheels' velocity servos: torque per rad/s of speed error")
    friction: float = param(1.0, low=0.0, high=3.0, low_open=True, doc="the wheels' sliding friction coefficient")
    actuator_noise: float = param(0.0, low=0.0, high=1.0, doc="relative standard deviation of the speed (noise=True)")


@part
class MJXDrive(Part):
    """A differential-drive body simulated by MJX (see the module docstring). Writes what
    ``Kinematic`` writes; ``clearance`` (m) from the chassis' edge."""

    radius: float = 0.05
    wheel_radius: float = 0.03
    track: float = 0.12
    mass: float = 1.0
    substeps: int = 20
    height: float = 0.3
    noise: bool = False

    name = "body"
    Params = MJXParams
    reads = ("speed_command", "turn_command", "scene", "dt")
    writes = ("pose", "speed", "travelled", "collided", "clearance", "speed_command", "turn_command", "failed")
    signals = writes

    def __post_init__(self):
        for f in ("radius", "wheel_radius", "track", "mass", "height"):
            check_positive(f"MJXDrive.{f}", getattr(self, f))
        check_int("MJXDrive.substeps", self.substeps, minimum=1)

    def mjcf(self, scene, dt: float, *, geometry: bool = False) -> str:
        """The MJCF model for ``scene``'s capacity and control period ``dt`` (with
        ``geometry``: the concrete ``scene``'s walls and obstacles written in, for CPU
        MuJoCo)."""
        cap = [scene.walls.mask.shape[-1], scene.boxes.mask.shape[-1], scene.cylinders.mask.shape[-1]]
        return robot_mjcf(radius=self.radius, wheel_radius=self.wheel_radius, track=self.track, mass=self.mass,
                          timestep=dt / self.substeps, walls=cap[0], boxes=cap[1], cylinders=cap[2],
                          geometry=world_geometry(scene) if geometry else None)

    def model(self, scene, dt: float):
        """(mujoco.MjModel, mjx.Model) for ``scene``'s capacity and control period ``dt``."""
        return _models(self.mjcf(scene, dt))

    def _mjx(self, params, scene, dt):
        """The MJX model with this step's world geometry and the parameters written in."""
        m, mx = self.model(scene, dt)
        geo = world_geometry(scene)
        if geo is not None:
            pos, size, quat = geo
            n = pos.shape[0]
            rb = jnp.sqrt(jnp.sum(size * size, -1))  # bounding spheres (for MJX's broadphase)
            mx = mx.replace(geom_pos=mx.geom_pos.at[1:1 + n].set(pos), geom_size=mx.geom_size.at[1:1 + n].set(size),
                            geom_quat=mx.geom_quat.at[1:1 + n].set(quat),
                            geom_rbound=mx.geom_rbound.at[1:1 + n].set(rb))
        wheels = jnp.asarray([m.geom("wheel_left").id, m.geom("wheel_right").id])
        kv = jnp.asarray(params.wheel_gain, jnp.float32)
        mx = mx.replace(geom_friction=mx.geom_friction.at[wheels, 0].set(jnp.asarray(params.friction, jnp.float32)),
                        actuator_gainprm=mx.actuator_gainprm.at[:, 0].set(kv),
                        actuator_biasprm=mx.actuator_biasprm.at[:, 2].set(-kv))
        return mx

    def init(self, params, bus):
        m, _ = self.model(bus["scene"], bus["dt"])
        pose = jnp.asarray(bus["pose"], jnp.float32)
        bad = ~jnp.all(jnp.isfinite(pose))
        pose = jnp.where(jnp.isfinite(pose), pose, 0.0)
        v0 = jnp.where(bad, 0.0, jnp.asarray(bus.get("speed_command", 0.0), jnp.float32))
        qpos = jnp.asarray(m.qpos0, jnp.float32)
        qpos = qpos.at[0].set(pose[0]).at[1].set(pose[1]).at[2].set(self.wheel_radius).at[3:7].set(_quat_z(pose[2]))
        qvel = jnp.zeros(m.nv, jnp.float32)
        qvel = qvel.at[0].set(v0 * jnp.cos(pose[2])).at[1].set(v0 * jnp.sin(pose[2]))
        qvel = qvel.at[6:8].set(v0 / self.wheel_radius)
        z = jnp.zeros((), jnp.float32)
        return MJXState(pose, v0, z, z, jnp.zeros((), bool), bad, qpos, qvel), {}

    def observe(self, body: MJXState) -> dict:
        return {"pose": body.pose, "speed": body.speed, "turn": body.turn}

    def step(self, params, body: MJXState, bus):
        from mujoco import mjx

        dt, scene = bus["dt"], bus["scene"]
        failed = body.failed | ~(jnp.isfinite(bus["speed_command"]) & jnp.isfinite(bus["turn_command"]))
        v_cmd = jnp.clip(jnp.where(failed, 0.0, bus["speed_command"]), 0.0, params.max_speed)
        w_cmd = jnp.clip(jnp.where(failed, 0.0, bus["turn_command"]), -params.max_turn, params.max_turn)
        if self.noise:
            v_cmd = v_cmd * (1 + params.actuator_noise * jax.random.normal(bus["key"]))
        half = self.track / 2
        ctrl = jnp.stack([(v_cmd - w_cmd * half) / self.wheel_radius, (v_cmd + w_cmd * half) / self.wheel_radius])
        # MJX relies on NumPy-style rank promotion (this project's tests raise on it)
        with jax.numpy_rank_promotion("allow"):
            mx = self._mjx(params, scene, dt)
            d = mjx.make_data(mx).replace(qpos=body.qpos, qvel=body.qvel, ctrl=ctrl)
            d = jax.lax.fori_loop(0, self.substeps, lambda i, d: mjx.step(mx, d), d)
        qpos, qvel = d.qpos, d.qvel
        w, x, y, z = qpos[3], qpos[4], qpos[5], qpos[6]
        yaw = jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        pose = jnp.stack([qpos[0], qpos[1], yaw])
        failed = failed | ~jnp.all(jnp.isfinite(qpos)) | ~jnp.all(jnp.isfinite(qvel))
        pose = jnp.where(failed, body.pose, pose)
        qpos, qvel = jnp.where(failed, body.qpos, qpos), jnp.where(failed, 0.0, qvel)
        speed = jnp.where(failed, 0.0, qvel[0] * jnp.cos(yaw) + qvel[1] * jnp.sin(yaw))
        # the rotation over the step (what a gyro integrates; the instantaneous rate jitters
        # with the contacts, and the lateral estimator takes this rotation out of its ring)
        dyaw = jnp.arctan2(jnp.sin(pose[2] - body.pose[2]), jnp.cos(pose[2] - body.pose[2]))
        turn = jnp.where(failed, 0.0, dyaw / dt)
        step = pose[:2] - body.pose[:2]
        travelled = body.travelled + jnp.sqrt(jnp.sum(step * step) + 1e-18)
        gap = clearance(scene, pose[:2], self.height) - self.radius
        collided = body.collided | (gap < 5e-3)
        new = MJXState(pose, speed, turn, travelled, collided, failed, qpos, qvel)
        return new, {"pose": pose, "speed": speed, "travelled": travelled, "collided": collided, "clearance": gap,
                     "speed_command": v_cmd, "turn_command": w_cmd, "failed": failed}

