"""Egomotion from two panoramic rings by interpolation (Section 5, Fig. 9). Open loop.

Two level rings ``separation`` m apart on the fore-aft axis record references; after a
step that translates and turns, the rear ring's view gives the step's distance and
rotation by interpolation alone (no knowledge of the scene). Textured rooms with objects;
steps of 3/4 and one separation. Reference: distance within 3.5 % and rotation within
0.5 deg of each step.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

import rendering as R
from rendering.checks import to_device
from diffnav.robot import Bundle
from diffnav.robot.estimators import EgomotionParams
from diffnav.robot import params as P
from diffnav.robot.params import param, params_dataclass
from diffnav.vision import blur_ring
from diffnav.vision import egomotion as ego

from .base import OpenLoopTask, Ref, Worlds

STEPS = ((0.04, 1.0), (0.03, -5.0), (0.04, 10.0))  # (distance m, turn deg)


@dataclasses.dataclass(frozen=True)
class RingPairRig:
    """Two rings (250 units, acceptance 2 units, 4 rays a unit: nearly free of aliasing)
    and ``iterations`` of the interpolation; the rings' low-pass (``params.ring.blur``,
    default 1 unit) and their separation (``params.ring.separation``, default 4 cm: the
    translation reference step) are parameters. ``soft_edges`` (``rendering.Ring``): the
    separation moves the cameras, and with hard edges the loss jumps as edges cross rays
    (its gradient was up to 205 % off central differences; now within 0.2 %)."""

    n_units: int = 250
    iterations: int = 4
    soft_edges: bool = True

    def rig(self, separation):
        return R.ring_pair(separation, R.Ring(n_units=self.n_units, samples=4,
                                              acceptance=2 * (2 * math.pi / self.n_units),
                                              soft_edges=self.soft_edges))


jax.tree_util.register_static(RingPairRig)


@params_dataclass
class RigParams:
    blur: float = param(1.0, low=0.25, high=6.0, unit="ring units", doc="Gaussian low-pass of both rings")
    separation: float = param(0.04, low=0.01, high=0.1, unit="m",
                              doc="distance between the rings: the reference step in translation")


_MAX_SEPARATION = P.ranges(RigParams())["separation"].high  # m: starts are checked for any separation
_BLUR_RADIUS = 18  # ring units: 3 x the largest blur


def _render_views(setup, scene, separation, poses):
    """(2, 2, n_units): the rig's (rear, front) rings at ``poses`` (2, 3); the second
    pose's front ring is not rendered (zeros): its rear ring is the current view."""
    # the three rings one after another (render_each: one copy of the ray caster in the
    # compiled code for any number of views)
    rig = setup.rig(separation)
    three = jnp.concatenate([rig.poses(poses[0]), rig.poses(poses[1])[:1]])
    img = R.render_each(scene, rig.camera, three).intensity
    return jnp.stack([img[:2], jnp.stack([img[2], jnp.zeros_like(img[2])])])


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _views(setup, scene, separation, poses):
    """``_render_views``, whose derivative by the (scalar) separation is one tangent
    through the ray caster, scaled: tuning's forward mode carries every parameter's tangent
    (blur, rotation step, separation) through the whole program, and only the
    separation's reaches the cameras (measured, 8 robots, one tuning step from an empty
    cache: 11.6x the forward rollouts and compiled in 31.2 s with the three tangents
    through the ray caster; 4.27x and 21.0 s with this rule)."""
    return _render_views(setup, scene, separation, poses)


def _views_jvp(setup, primals, tangents):
    scene, sep, poses = primals
    dscene, dsep, dposes = tangents
    zero = jax.custom_derivatives.SymbolicZero
    is_zero = lambda t: isinstance(t, zero)  # noqa: E731
    if not all(map(is_zero, jax.tree_util.tree_leaves(dscene, is_leaf=is_zero))) or not is_zero(dposes):
        # the scene's or the poses' tangents too: the plain derivative
        def inst(t):
            if not is_zero(t):
                return t
            return np.zeros(t.shape, t.dtype) if t.dtype == jax.dtypes.float0 else jnp.zeros(t.shape, t.dtype)

        dscene = jax.tree_util.tree_map(inst, dscene, is_leaf=is_zero)
        return jax.jvp(lambda a, b, c: _render_views(setup, a, b, c), primals, (dscene, inst(dsep), inst(dposes)))
    if is_zero(dsep):
        out = _render_views(setup, scene, sep, poses)
        return out, jnp.zeros_like(out)
    out, d = jax.jvp(lambda s: _render_views(setup, scene, s, poses), (sep,), (jnp.ones_like(sep),))
    return out, d * dsep


_views.defjvp(_views_jvp, symbolic_zeros=True)


def _step(setup, params, scene, p0, p1):
    blur = params.ring.blur
    views = _views(setup, scene, params.ring.separation, jnp.stack([p0, p1]))
    views = blur_ring(views, blur, radius=_BLUR_RADIUS)
    refs, cur = views[0], views[1, 0]
    return ego.egomotion(refs[0], refs[1], cur, separation=params.ring.separation,
                         rotation_step=params.egomotion.rotation_step, iterations=setup.iterations)


@jax.jit
def _batch(setup, params, scenes, p0, p1):
    return jax.vmap(_step, (None, None, 0, 0, 0))(setup, params, scenes, p0, p1)


class EgomotionSteps(OpenLoopTask):
    name = "egomotion"
    description = "Egomotion steps from two rings by interpolation (Fig. 9): distance and rotation"
    reference = {"max_distance_error": Ref.at_most(0.035, "Section 5: distance of each step"),
                 "max_rotation_error_deg": Ref.at_most(0.5, "Section 5: rotation of each step")}
    n_default, n_quick = 3, 2
    tunable = ("ring.blur", "egomotion.rotation_step", "ring.separation")

    def __init__(self, *, steps=STEPS, room_seeds=(1,), randomise: bool = False, distance_range=(0.02, 0.04),
                 turn_range_deg=(-10.0, 10.0)):
        self.steps, self.room_seeds, self.randomise = tuple(steps), tuple(room_seeds), randomise
        self.distance_range, self.turn_range_deg = tuple(distance_range), tuple(turn_range_deg)

    def _draw(self, key, n):
        from .base import rng_from

        rng = rng_from(key)
        seeds = rng.integers(0, 10_000, n)
        st = list(zip(rng.uniform(*self.distance_range, n), rng.uniform(*self.turn_range_deg, n)))
        r, a = 0.3 * np.sqrt(rng.uniform(0, 1, n)), rng.uniform(-math.pi, math.pi, n)
        poses = np.stack([r * np.cos(a), r * np.sin(a), rng.uniform(-math.pi, math.pi, n)], 1)
        return seeds, st, poses

    def worlds(self, key, n):
        """World i: room ``room_seeds[i % len]`` and step ``steps[i % len]``; with
        ``randomise``, drawn from ``key``: a random room, a step distance in
        ``distance_range`` (m) and a turn in ``turn_range_deg``."""
        if self.randomise:
            seeds, st, _ = self._draw(key, n)
        else:
            st = [self.steps[i % len(self.steps)] for i in range(n)]
            seeds = [self.room_seeds[i % len(self.room_seeds)] for i in range(n)]
        rooms = [R.worlds.textured_room(n_objects=4, seed=int(sd)) for sd in seeds]
        return Worlds(R.stack(rooms), Bundle(distance=to_device([d for d, _ in st], np.float32),
                                             rotation=to_device(np.radians(np.asarray([t for _, t in st], np.float32)))))

    def robot(self):
        return RingPairRig(), Bundle(ring=RigParams(), egomotion=EgomotionParams())

    def starts(self, key, n, worlds):
        """A fixed pose near the room's centre; with ``randomise``, a random pose within
        0.3 m of it (objects stand 0.5 m or more away) and a random heading."""
        if self.randomise:
            return self._draw(key, n)[2]
        return np.tile(np.array([[0.1, -0.2, 0.3]]), (n, 1))

    def check_start(self, scene, pose, setup):
        from diffnav.robot import check_clearance

        check_clearance(scene, pose, _MAX_SEPARATION)

    def simulate(self, setup, params, worlds, starts, key):
        p0 = jnp.asarray(starts, jnp.float32)
        w = worlds.info
        p1 = jnp.stack([p0[:, 0] + w.distance * jnp.cos(p0[:, 2]), p0[:, 1] + w.distance * jnp.sin(p0[:, 2]),
                        p0[:, 2] + w.rotation], 1)
        e = _batch(setup, params, worlds.scenes, p0, p1)
        return Bundle(distance=e.distance, rotation=e.rotation, confidence=e.confidence, world=w, params=params)

    def loss(self, signals):
        w = signals.world
        return jnp.mean(((signals.distance - w.distance) / w.distance) ** 2 + (signals.rotation - w.rotation) ** 2)

    def figure(self, result):
        """Fig. 9: each step's measured against true distance and rotation."""
        import numpy as np

        from . import _figures

        s, w = result.signals, result.signals.world
        return _figures.measured_vs_true(
            {"distance (m)": (w.distance, s.distance), "rotation (deg)": (np.degrees(w.rotation),
                                                                          np.degrees(s.rotation))},
            title="Egomotion by interpolation (Fig. 9)")

    def metrics(self, signals):
        w = signals.world
        return {"max_distance_error": jnp.max(jnp.abs(signals.distance - w.distance) / w.distance),
                "max_rotation_error_deg": jnp.degrees(jnp.max(jnp.abs(signals.rotation - w.rotation)))}
