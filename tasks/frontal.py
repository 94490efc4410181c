"""A wall across the corridor (Section 3): virtual peering measures its range ahead and
the robot stops at a set distance. Reference: within 10 % of the set distance.

Each robot's stop distance is its world's (``per_robot_params``), so tuning
``stop.stop_distance`` changes nothing. The centring's imbalance fades to 0 below 0.1
rad/s of image speed (``centring.motion_floor``; at cruise the sum is about 0.8 rad/s):
once a robot stands at the wall both lateral image speeds are noise and their plain
ratio kept it turning (its yaw drifted to 0.2 rad), so the pathwise derivative of the
heading grew without bound (d yaw / d softness -30 to -337 over the standing steps).
Gradients, measured with the floor and the frontal range's agreement check
(``FrontalRange``: where the central patches disagree, beyond about 1.1 m, it reads
nothing near) (2 robots, 1 % steps, the gradient averaged over the interval at 4 points,
XLA's level 0 as in the tests; ``-m slow`` test), with the agreement at its default 0.15:
the softness 0.05-1 m within 1.4 % (before: 12-105x off at 0.05-0.1, 83 % at the default
0.15), the blur 0.8-3 px within 2.7 % (before: 50-100 % off). With an agreement of 0.2 a
1 m ramp, slowing from 1.3 m where the range is unresolved and partly confident, was 47 %
off (softness 0.05-0.5 within 1.6 %, blur within 3.7 %); with 0.1 the blur was 17 % off
at 0.8 px. Without the agreement check a 0.5 m ramp's speed law
responded to false ranges read 1.9-2 m from the wall (0.87-1.2 m, with 53-100 m
between): the loss jumped by 4 % between 0.500 and 0.501, and the gradient was 330 %
off. Randomised worlds without the floor did not help (eight robots, noise textures,
stop distances 0.25-0.6 m: 54-76 % off at 0.1-0.3)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

import rendering as R
from rendering.checks import to_device
from diffnav import robot as rb
from diffnav.robot import Bundle

from . import _corridor
from .base import Ref, Task, Worlds, check_flag, check_range_pair, check_spreads, per_robot, rng_from


def world(length=3.0, width=0.6, *, seeds=(2, 3)) -> R.Scene:
    """The closed corridor; ``seeds``: of the left and the right wall's noise textures."""
    return R.worlds.corridor(length, width, closed=True, left=R.textures.noise(0.04, seed=seeds[0]),
                             right=R.textures.noise(0.04, seed=seeds[1]), capacity=_corridor.lean(walls=3, textures=4))


class Frontal(_corridor.MidlineStarts, Task):
    name = "frontal"
    description = "A wall ahead (Section 3): range by virtual peering, the robot stops at a set distance"
    reference = {"max_relative_error": Ref.at_most(0.10, "stop within 10 % of the set distance"),
                 "collisions": Ref.at_most(0, "the wall is not touched")}
    n_default, n_quick = 2, 2
    horizon = 260
    tunable = ("stop.softness", "frontal.blur")  # the stop distance is each world's
    # where the gradients hold on random stops (tests/test_gradients.py, 2026-12-24/25):
    # below 1 px of blur the end wall's squares alias (0.9 px: 19 % off, false ranges of
    # 1.2-1.6 m); a 1 m softness starts slowing 1.3-1.6 m away, where the range is
    # unresolved (24 % off)
    bounds = {"frontal.blur": (1.0, 3.0), "stop.softness": (0.05, 0.5)}

    def __init__(self, *, stop_distances=(0.3, 0.5), length: float = 3.0, randomise: bool = False,
                 stop_range=(0.3, 0.6), offset_spread: float = 0.05, heading_spread: float = 0.05):
        """``randomise``: worlds and starts drawn from the key (each robot's stop distance
        uniform in ``stop_range`` m, the side walls' noise textures, the start within
        ``+-offset_spread`` m of the midline heading within ``+-heading_spread`` rad), so
        that each tuning iteration, and the validation, sees other stops; without it
        ``stop_distances`` in turn from one start (the reference's experiment). The range
        is resolved to about 1.1 m (the end wall's squares): stops beyond 0.8 m are refused."""
        self.stop_distances, self.length = tuple(stop_distances), length
        self.randomise = check_flag("randomise", randomise)
        self.stop_range = check_range_pair("stop_range", stop_range, 0.15, 0.8, unit=" m")
        self.offset_spread, self.heading_spread = check_spreads(
            ("offset_spread", offset_spread, 0.1), ("heading_spread", heading_spread, 0.2))

    def worlds(self, key, n):
        """World i: stop distance ``stop_distances[i % len]`` (with ``randomise``: drawn
        from ``key``, see ``__init__``)."""
        if self.randomise:
            rng = rng_from(key)
            sd = [float(v) for v in rng.uniform(*self.stop_range, n)]
            seeds = [tuple(int(v) for v in k) for k in rng.integers(0, 10_000, (n, 2))]
        else:
            sd = [self.stop_distances[i % len(self.stop_distances)] for i in range(n)]
            seeds = [(2, 3)] * n
        return Worlds(R.stack([world(self.length, seeds=k) for k in seeds]),
                      Bundle(stop_distance=to_device(sd, np.float32),
                             wall_x=to_device(np.full(n, self.length, np.float32))))

    def robot(self):
        robot = rb.corridor_robot(frontal_stop=True)
        p = robot.default_params()
        # the imbalance fades to 0 below 0.1 rad/s of image speed: a standing robot's is noise
        return robot, p.replace(centring=p.centring.replace(motion_floor=0.1))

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
