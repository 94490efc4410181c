"""A wall across the corridor (Section 3): virtual peering measures its range ahead and
the robot stops at a set distance. Reference: within 10 % of the set distance.

Each robot's stop distance is its world's (``per_robot_params``), so tuning
``stop.stop_distance`` changes nothing. Gradients: not reliable here. With the frontal
range's low-pass (``FrontalRange``, ``frontal.blur``) the robot no longer slows on
aliased readings 1.7-2 m from the wall, but the stop's loss is still rough in its
parameters (2 robots, 1 % steps, gradient averaged over the interval): the softness
within 0.5 % at 0.3 m, 83 % off at the default 0.15, 12-105x at 0.05-0.1 and 125 % at
0.5; the blur 50-100 % off at 0.8-3 px (the loss 1.4e-4 to 1.6e-4, its slopes 1e-4 to
7e-4): search these (grid or random) rather than descend them."""

from __future__ import annotations

import jax.numpy as jnp

import rendering as R
from diffnav import robot as rb
from diffnav.robot import Bundle

from . import _corridor
from .base import Ref, Task, Worlds, per_robot


def world(length=3.0, width=0.6) -> R.Scene:
    return R.worlds.corridor(length, width, closed=True, left=R.textures.noise(0.04, seed=2),
                             right=R.textures.noise(0.04, seed=3), capacity=_corridor.lean(walls=3, textures=4))


class Frontal(Task):
    name = "frontal"
    description = "A wall ahead (Section 3): range by virtual peering, the robot stops at a set distance"
    reference = {"max_relative_error": Ref.at_most(0.10, "stop within 10 % of the set distance"),
                 "collisions": Ref.at_most(0, "the wall is not touched")}
    n_default, n_quick = 2, 2
    horizon = 260
    tunable = ("stop.softness", "frontal.blur")  # the stop distance is each world's

    def __init__(self, *, stop_distances=(0.3, 0.5), length: float = 3.0):
        self.stop_distances, self.length = tuple(stop_distances), length

    def worlds(self, key, n):
        sd = [self.stop_distances[i % len(self.stop_distances)] for i in range(n)]
        return Worlds(R.stack([world(self.length)] * n),
                      Bundle(stop_distance=jnp.asarray(sd, jnp.float32), wall_x=jnp.full((n,), self.length)))

    def robot(self):
        robot = rb.corridor_robot(frontal_stop=True)
        return robot, robot.default_params()

    check_start = staticmethod(_corridor.check_in_corridor)

    def per_robot_params(self, params, worlds):
        """Each robot's stop distance is its world's."""
        n = worlds.info.stop_distance.shape[0]
        per = per_robot(params, n)
        return per.replace(stop=per.stop.replace(stop_distance=worlds.info.stop_distance))

    def _errors(self, signals):
        final = signals.world.wall_x - signals.pose[:, -1, 0]
        return (final - signals.world.stop_distance) / signals.world.stop_distance

    def loss(self, signals):
        return jnp.mean(self._errors(signals) ** 2)

    def figure(self, result):
        """Speed over time: slowing to a stop before the wall ahead."""
        import numpy as np

        from . import _figures

        sig = result.signals
        fig, ax = _figures.plt().subplots(figsize=(6, 3.8))
        t = 0.1 * np.arange(1, np.asarray(sig.speed).shape[1] + 1)
        for i, v in enumerate(np.asarray(sig.speed)):
            ax.plot(t, v, lw=1.2, label=f"robot {i}")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("speed (m/s)")
        ax.set_title("A wall ahead: range by virtual peering, stopping at a set distance", fontsize=10)
        ax.legend(fontsize=7)
        fig.tight_layout()
        return fig

    def metrics(self, signals):
        return {"max_relative_error": jnp.max(jnp.abs(self._errors(signals))),
                "max_final_speed": jnp.max(signals.speed[:, -1]),
                "collisions": jnp.sum(signals.collided[:, -1])}
