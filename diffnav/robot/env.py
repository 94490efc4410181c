"""A robot composed of parts, and its closed loop: ``reset``, ``step``, ``rollout``.

``Robot(parts, body)`` runs, every ``dt`` seconds, its parts in order (sensors,
estimators, controllers, odometers: see ``diffnav.robot.part``) and then its ``body``
(the dynamics), which the commands move. The robot is static and hashable (a pytree with
no leaves), so it is an ordinary argument of jitted functions; its parameters are a
``Bundle`` of the parts' parameters by part name (``robot.default_params()``), every
number a traced leaf::

    robot = corridor_robot()
    params = robot.default_params()
    final, signals = jax.jit(rollout)(robot, params, scene, key, pose)
    signals.pose            # (horizon, 3), after each step

Signals are a ``Bundle`` of per-step arrays stacked on a leading time axis, by name; the
parts document each one's shape and unit (``robot.signal_names()``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

import rendering as R
from rendering.checks import check_int, is_concrete

from . import params as P
from .clutter import AvoidAhead, ObstacleMap, Segments
from .controllers import Centring, CruiseSpeed, FrontalStop, SpeedControl
from .dynamics import Kinematic, check_clearance
from .estimators import FrontalRange, LateralSpeeds, Odometer
from .part import Part
from .sensors import ParaxialSensor, RingSensor

__all__ = ["Robot", "State", "corridor_robot", "rollout"]

_BASE = ("scene", "pose", "speed", "turn", "t", "dt")


class State(NamedTuple):
    """A robot's state: each part's state by name (``parts.body`` is the body's), the
    time (s) and the PRNG key."""

    parts: P.Bundle
    t: jax.Array
    key: jax.Array

    @property
    def body(self):
        return self.parts["body"]

    @property
    def pose(self):
        return self.parts["body"].pose

    @property
    def collided(self):
        return self.parts["body"].collided


@dataclasses.dataclass(frozen=True)
class Robot:
    """Parts run in order each step, then the ``body``. ``dt`` (s) is the control period;
    ``horizon`` the number of steps a ``rollout`` takes; ``checkpoint`` rematerialises each
    step in the gradient (memory ~ horizon); ``record`` names the signals kept per step
    (default: every part's ``signals``). ``grad_decay`` in (0, 1]: the gradient carried
    back through the state is multiplied by it at every step (values unchanged): below 1
    the distant past's influence fades, which bounds the exponential growth of a closed
    loop's pathwise gradient at high gains; 1 (default): the exact gradient.
    ``tangent_bound`` (forward mode only: a ``jvp``, as ``diffnav.tune`` takes gradients
    for a few parameters): before every step the tangent of each of the state's arrays is
    scaled down, where it is larger, to a largest element of ``tangent_bound`` (values unchanged),
    so that a chaotic run's derivative, which grows by a factor every step, stays finite
    in float32 instead of overflowing to inf and NaN; None (default): the exact
    derivative. Reverse mode cannot pass it (its rule is not linear in the tangent: JAX
    fails with an AssertionError); ``diffnav.tune`` refuses ``gradient="reverse"`` for such
    a robot and takes forward mode for it with ``"auto"``. ``cotangent_bound`` is its
    reverse-mode twin (a ``grad``, as ``diffnav.tune`` takes gradients for many
    parameters): the cotangent each step passes back to the one before, leaf by leaf,
    scaled down to a largest element of ``cotangent_bound``; forward mode cannot pass it
    (a ``custom_vjp``), and ``diffnav.tune`` takes reverse mode for it."""

    parts: tuple[Part, ...]
    body: Part = dataclasses.field(default_factory=Kinematic)
    dt: float = 0.1
    horizon: int = 200
    checkpoint: bool = True
    record: tuple[str, ...] | None = None
    grad_decay: float = 1.0
    tangent_bound: float | None = None
    cotangent_bound: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "parts", tuple(self.parts))
        if not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"robot dt must be a finite number > 0 (s), got {self.dt!r}")
        check_int("robot horizon", self.horizon, minimum=1)
        if not (isinstance(self.grad_decay, (int, float)) and 0 < self.grad_decay <= 1):
            raise ValueError(f"robot grad_decay must be a number in (0, 1], got {self.grad_decay!r}")
        for nm in ("tangent_bound", "cotangent_bound"):
            b = getattr(self, nm)
            if b is not None and not (isinstance(b, (int, float)) and not isinstance(b, bool) and math.isfinite(b)
                                      and b > 0):
                raise ValueError(f"robot {nm} must be None or a finite number > 0, got {b!r}")
        if self.tangent_bound is not None and self.cotangent_bound is not None:
            raise ValueError("robot tangent_bound (forward mode) and cotangent_bound (reverse mode) exclude each "
                             "other: set one")
        names = [p.name for p in self.all_parts]
        for p in self.all_parts:
            if not isinstance(p, Part):
                raise ValueError(f"robot parts must be diffnav.robot.Part instances, got {type(p).__name__}")
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"robot part names must be unique, got {sorted(dup)} more than once")
        if "body" not in names or self.body.name != "body":
            raise ValueError("the robot's body part must be named 'body'")
        avail = set(_BASE)
        for p in self.all_parts:
            missing = [r for r in p.reads if r not in avail]
            if missing:
                raise ValueError(f"part {p.name!r} ({type(p).__name__}) reads {missing}, which no earlier part "
                                 f"writes; available: {sorted(avail)}")
            avail |= set(p.writes)
        if self.record is not None:
            unknown = [r for r in self.record if r not in avail]
            if unknown:
                raise ValueError(f"record names {unknown}, which no part writes; available: {sorted(avail)}")

    @property
    def all_parts(self) -> tuple[Part, ...]:
        return self.parts + (self.body,)

    def replace(self, **kwargs) -> "Robot":
        return dataclasses.replace(self, **kwargs)

    def part(self, name: str) -> Part:
        for p in self.all_parts:
            if p.name == name:
                return p
        raise ValueError(f"no part named {name!r}; parts: {[p.name for p in self.all_parts]}")

    def default_params(self) -> P.Bundle:
        """Every part's default parameters, by part name."""
        return P.Bundle({p.name: p.default_params() for p in self.all_parts})

    def signal_names(self) -> tuple[str, ...]:
        if self.record is not None:
            return tuple(self.record)
        out = []
        for p in self.all_parts:
            out += [s for s in p.recorded() if s not in out]
        return tuple(out)

    def check_params(self, params) -> P.Bundle:
        """Raise ``ValueError`` unless ``params`` has every part's parameters, each in range."""
        if not isinstance(params, P.Bundle):
            raise ValueError(f"params must be a diffnav.robot.Bundle of the parts' parameters "
                             f"(robot.default_params()), got {type(params).__name__}")
        want = [p.name for p in self.all_parts]
        if sorted(params) != sorted(want):
            raise ValueError(f"params must hold the parameters of the parts {want}, got {list(params)}")
        for p in self.all_parts:
            if not isinstance(params[p.name], p.Params):
                raise ValueError(f"params.{p.name} must be {type(p).__name__}.Params, "
                                 f"got {type(params[p.name]).__name__}")
        return P.check(params)

    # -- the loop ----------------------------------------------------------------
    def _keys(self, key):
        rnd = [p.name for p in self.all_parts if p.random]
        if not rnd:  # no random draws at all: threefry is costly on the CPU
            return key, {}
        ks = jax.random.split(key, len(rnd) + 1)
        return ks[0], dict(zip(rnd, ks[1:]))

    def _run(self, part, fn, params, bus, keys, *state):
        if part.name in keys:
            bus = {**bus, "key": keys[part.name]}
        return fn(params[part.name], *state, bus)

    def reset(self, key, params, scene: R.Scene, pose) -> State:
        """The state at ``pose`` (3,) = (x, y, yaw) before the first step. A concrete start
        whose footprint touches an object raises ``ValueError``."""
        self.check_params(params)
        if not isinstance(scene, R.Scene):
            raise ValueError(f"scene must be a rendering.Scene, got {type(scene).__name__}")
        R.check_pose(pose)
        if is_concrete(pose) and is_concrete(scene) and scene.walls.mask.ndim == 1:
            check_clearance(scene, pose, getattr(self.body, "radius", 0.0))
        pose = jnp.asarray(pose, jnp.float32)
        key, keys = self._keys(key)
        z = jnp.zeros((), jnp.float32)
        bus = {"scene": scene, "pose": pose, "speed": z, "turn": z, "t": z, "dt": self.dt}
        states = {}
        for p in self.all_parts:
            states[p.name], out = self._run(p, p.init, params, bus, keys)
            bus.update(out)
        return State(P.Bundle(states), z, key)

    def step(self, state: State, params, scene: R.Scene) -> tuple[State, P.Bundle]:
        """One control period: the new state and this step's signals."""
        key, keys = self._keys(state.key)
        bus = {"scene": scene, "t": state.t, "dt": self.dt, **self.body.observe(state.body)}
        states = {}
        for p in self.all_parts:
            states[p.name], out = self._run(p, p.step, params, bus, keys, state.parts[p.name])
            bus.update(out)
        signals = P.Bundle({k: jnp.asarray(bus[k]) for k in self.signal_names()})
        return State(P.Bundle(states), state.t + self.dt, key), signals


def _fade(x, a: float):
    """``x`` in value; its gradient times ``a`` (integer leaves such as keys pass)."""
    if not jnp.issubdtype(jnp.result_type(x), jnp.inexact):
        return x
    sg = jax.lax.stop_gradient(x)
    return sg + a * (x - sg)


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def bound_tangent(x, bound: float):
    """``x`` (a pytree) in value; in forward mode the tangent of each of its leaves scaled
    down, where its largest element exceeds ``bound``, to that (a NaN tangent passes).
    Under ``vmap`` each batch element (a robot, a tangent of a batched ``jvp``) is scaled
    on its own. (Leaf by leaf: one scale for the whole state, batched over robots, made
    the tangents of leaves the robots share batched, which a ``scan``'s carry refuses.)"""
    return x


def _bound_leaf(v, bound):
    if not jnp.issubdtype(v.dtype, jnp.inexact) or not v.size:
        return v
    m = jnp.max(jnp.abs(v))
    return v * jnp.where(m > bound, bound / jnp.where(m > bound, m, 1.0), 1.0)


def _is_zero(v) -> bool:
    return isinstance(v, jax.custom_derivatives.SymbolicZero)


def _bound_tangent_jvp(bound, primals, tangents):
    # a symbolic zero (a leaf no tuned parameter reaches, such as a detached map) stays one:
    # instantiated, every leaf's tangent would be carried through the whole loop
    (x,), (t,) = primals, tangents
    return x, jax.tree_util.tree_map(lambda v: v if _is_zero(v) else _bound_leaf(v, bound), t, is_leaf=_is_zero)


bound_tangent.defjvp(_bound_tangent_jvp, symbolic_zeros=True)


def bound_cotangent(x, bound: float):
    """``x`` (a pytree) in value; in reverse mode the cotangent of each of its leaves
    scaled down, where its largest element exceeds ``bound``, to that (a NaN cotangent
    passes): ``bound_tangent``'s twin. Under ``vmap`` each robot is scaled on its own.
    (A ``custom_vjp`` a leaf: a leaf no parameter reaches stays without a derivative,
    which one call for the whole state gave every leaf, carried through the loop.)"""
    return jax.tree_util.tree_map(
        lambda v: _bound_cotangent_leaf(v, bound) if jnp.issubdtype(jnp.result_type(v), jnp.inexact) else v, x)


@functools.partial(jax.custom_vjp, nondiff_argnums=(1,))
def _bound_cotangent_leaf(v, bound: float):
    return v


def _bound_cotangent_fwd(v, bound):
    return v, None


def _bound_cotangent_bwd(bound, _, ct):
    return (_bound_leaf(ct, bound),)


_bound_cotangent_leaf.defvjp(_bound_cotangent_fwd, _bound_cotangent_bwd)


def rollout(robot: Robot, params, scene: R.Scene, key, pose) -> tuple[State, P.Bundle]:
    """Run ``robot.horizon`` steps from ``pose``: the final state and the per-step signals
    stacked along a leading time axis. Batch with ``vmap`` over ``params``, ``scene``,
    ``key`` or ``pose``; ``jax.jit(rollout)`` needs no wrapper (the robot is static)."""
    state = robot.reset(key, params, scene, pose)
    a = robot.grad_decay

    def body(s, _):
        if a != 1.0:
            s = jax.tree_util.tree_map(lambda x: _fade(x, a), s)
        if robot.tangent_bound is not None:
            s = bound_tangent(s, float(robot.tangent_bound))
        if robot.cotangent_bound is not None:
            s = bound_cotangent(s, float(robot.cotangent_bound))
        return robot.step(s, params, scene)

    if robot.checkpoint:
        body = jax.checkpoint(body)
    return jax.lax.scan(body, state, None, length=robot.horizon)


jax.tree_util.register_static(Robot)


def corridor_robot(*, speed_control: bool = False, frontal_stop: bool = False, n_units: int = 250,
                   acceptance: float = 2.0, noise: bool = False, radius: float = 0.05, horizon: int = 200,
                   dt: float = 0.1, lateral: LateralSpeeds | None = None, avoid: bool = False,
                   soft_edges: bool = False, obstacle_map: ObstacleMap | None = None) -> Robot:
    """The paper's corridor robot (Section 3): a ring, lateral image speeds, odometers,
    centring, and a cruise speed or speed control, optionally stopping before a frontal
    obstacle seen by virtual peering. ``avoid``: also map obstacles from the ring's image
    motion (``clutter.Segments``, ``clutter.ObstacleMap``) and steer round one ahead
    (``clutter.AvoidAhead``; ``obstacle_map``: that map part, default ``ObstacleMap()``).
    ``acceptance``: the ring's photoreceptor acceptance
    (units, FWHM). ``soft_edges``: the ring's (``rendering.Ring``; about 8x the render's
    cost), for worlds whose vertical edges the lateral windows see (an obstacle's ends).
    A convenience: any other composition is a ``Robot(parts)``."""
    parts: list[Part] = [RingSensor(n_units=n_units, acceptance=acceptance, noise=noise, soft_edges=soft_edges),
                         lateral or LateralSpeeds(window="hann", window_deg=40.0),
                         Odometer(), Centring(),
                         SpeedControl() if speed_control else CruiseSpeed()]
    if avoid:
        parts[1:1] = [Segments(length=0.1), obstacle_map if obstacle_map is not None else ObstacleMap()]
        parts.append(AvoidAhead())
    if frontal_stop:
        parts += [ParaxialSensor(), FrontalRange(), FrontalStop()]
    return Robot(tuple(parts), Kinematic(radius=radius, noise=noise), dt=dt, horizon=horizon)
