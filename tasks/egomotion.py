"""Egomotion from two panoramic rings by interpolation (Section 5, Fig. 9). Open loop.

Two level rings ``separation`` m apart on the fore-aft axis record references; after a
step that translates and turns, the rear ring's view gives the step's distance and
rotation by interpolation alone (no knowledge of the scene). Textured rooms with objects;
steps of 3/4 and one separation. Reference: distance within 3.5 % and rotation within
0.5 deg of each step.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

import rendering as R
from diffnav.robot import Bundle
from diffnav.robot.estimators import EgomotionParams
from diffnav.vision import blur_ring
from diffnav.vision import egomotion as ego

from .base import OpenLoopTask, Ref, Worlds

STEPS = ((0.04, 1.0), (0.03, -5.0), (0.04, 10.0))  # (distance m, turn deg)


@dataclasses.dataclass(frozen=True)
class RingPairRig:
    """Two rings ``separation`` m apart (250 units, acceptance 2 units, 4 rays a unit: nearly
    free of aliasing), a 1-unit blur, and ``iterations`` of the interpolation."""

    separation: float = 0.04
    n_units: int = 250
    iterations: int = 4

    def rig(self):
        return R.ring_pair(self.separation, R.Ring(n_units=self.n_units, samples=4,
                                                   acceptance=2 * (2 * math.pi / self.n_units)))


jax.tree_util.register_static(RingPairRig)


def _step(setup, params, scene, p0, p1):
    rig = setup.rig()
    refs = blur_ring(R.render(scene, rig, p0).intensity, 1.0, radius=6)
    cur = blur_ring(R.render(scene, rig, p1).intensity[0], 1.0, radius=6)
    return ego.egomotion(refs[0], refs[1], cur, separation=setup.separation,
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

    def __init__(self, *, steps=STEPS, room_seeds=(1,)):
        self.steps, self.room_seeds = tuple(steps), tuple(room_seeds)

    def worlds(self, key, n):
        st = [self.steps[i % len(self.steps)] for i in range(n)]
        rooms = [R.worlds.textured_room(n_objects=4, seed=self.room_seeds[i % len(self.room_seeds)]) for i in range(n)]
        return Worlds(R.stack(rooms), Bundle(distance=jnp.asarray([d for d, _ in st], jnp.float32),
                                             rotation=jnp.radians(jnp.asarray([t for _, t in st], jnp.float32))))

    def robot(self):
        return RingPairRig(), Bundle(egomotion=EgomotionParams())

    def starts(self, key, n, worlds):
        return jnp.tile(jnp.array([[0.1, -0.2, 0.3]]), (n, 1))

    def check_start(self, scene, pose, setup):
        from diffnav.robot import check_clearance

        check_clearance(scene, pose, setup.separation)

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

    def metrics(self, signals):
        w = signals.world
        return {"max_distance_error": jnp.max(jnp.abs(signals.distance - w.distance) / w.distance),
                "max_rotation_error_deg": jnp.degrees(jnp.max(jnp.abs(signals.rotation - w.rotation)))}
