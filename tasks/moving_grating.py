"""The moving-grating experiment (Fig. 4): one wall's grating moves at speed g.

With image speeds ``(v - g)/d_moving`` and ``v/d_still`` balanced, the robot settles at
``d_moving / d_still = (v - g) / v``: towards a grating moving with it, away from one
moving against it; the grating period does not matter. Reference: within 5 %.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

import rendering as R
from rendering.checks import to_device
from diffnav import robot as rb
from diffnav.robot import Bundle

from . import _corridor
from .base import Ref, Task, Worlds, check_flag, check_range_pair, check_spreads, rng_from

RATIOS = (-0.5, -0.25, 0.25, 0.5)  # g / v
MIN_SPEED = 1e-3  # m/s: the settled speed a stopped robot's prediction is taken at
MIN_RATIO = 0.1  # the least prediction an error is relative to (the references': 0.5-1.5)
CAPACITY = R.Capacity(walls=2, boxes=0, cylinders=0, planes=1, spheres=0, quads=0, textures=3)


def world(g: float, *, period: float = 0.05, width: float = 0.6, length: float = 8.0) -> R.Scene:
    """Left wall: square grating of ``period`` moving at ``g`` m/s along +x; right: still."""
    return R.worlds.corridor(length, width, left=R.textures.square_grating(period, velocity=g),
                             right=R.textures.square_grating(period), capacity=CAPACITY)


class MovingGrating(_corridor.MidlineStarts, Task):
    name = "moving_grating"
    description = "Moving gratings (Fig. 4): the robot settles where d_moving / d_still = (v - g) / v"
    reference = {"max_relative_error": Ref.at_most(0.05, "Fig. 4: within 5 % of (v - g) / v"),
                 "collisions": Ref.at_most(0, "no wall touched")}
    n_default, n_quick = 8, 4
    tunable = ("centring.gain", "centring.damping")
    horizon = 300
    settle = 100

    def __init__(self, *, ratios=RATIOS, periods=(0.1, 0.05), width: float = 0.6, speed: float = 0.12,
                 randomise: bool = False, ratio_range=(-0.5, 0.5), period_range=(0.04, 0.12),
                 width_range=(0.45, 0.8), offset_spread: float = 0.05, heading_spread: float = 0.1):
        """``randomise``: worlds and starts drawn from the key (each robot's grating speed
        ``g / speed`` uniform in ``ratio_range``, the period log-uniform in
        ``period_range`` m, the width uniform in ``width_range`` m, the start within
        ``+-offset_spread`` m of the midline heading within ``+-heading_spread`` rad), so
        that each tuning iteration, and the validation, sees other gratings; without it
        ``ratios`` x ``periods`` in a ``width`` m corridor from the midline (the reference's
        experiment)."""
        self.ratios, self.periods, self.width, self.speed = tuple(ratios), tuple(periods), width, speed
        self.randomise = check_flag("randomise", randomise)
        # the robot settles at d_moving / d_still = 1 - g / v: a ratio near 1 puts it on the
        # moving wall; 0.3 m wide corridors at least, textures of a centimetre or more
        self.ratio_range = check_range_pair("ratio_range", ratio_range, -0.6, 0.6)
        self.period_range = check_range_pair("period_range", period_range, 0.01, 1.0, unit=" m")
        self.width_range = check_range_pair("width_range", width_range, 0.3, 2.0, unit=" m")
        self.offset_spread, self.heading_spread = check_spreads(
            ("offset_spread", offset_spread, 0.1), ("heading_spread", heading_spread, 0.3))

    def worlds(self, key, n):
        """World i: grating speed ``ratios[i % 4] * speed``, period ``periods[i // 4]``
        (with ``randomise``: drawn from ``key``, see ``__init__``)."""
        if self.randomise:
            rng = rng_from(key)
            r = [float(v) for v in rng.uniform(*self.ratio_range, n)]
            per = [float(v) for v in np.exp(rng.uniform(*np.log(self.period_range), n))]
            width = [float(v) for v in rng.uniform(*self.width_range, n)]
        else:
            r = [self.ratios[i % len(self.ratios)] for i in range(n)]
            per = [self.periods[(i // len(self.ratios)) % len(self.periods)] for i in range(n)]
            width = [self.width] * n
        scenes = R.stack([world(ri * self.speed, period=p, width=w) for ri, p, w in zip(r, per, width)])
        return Worlds(scenes, Bundle(g=to_device(np.asarray(r, np.float32) * np.float32(self.speed)),
                                     period=to_device(per, np.float32), width=to_device(width, np.float32)))

    def robot(self):
        robot = _corridor.linearised(rb.corridor_robot(), warm_start=True)
        p = robot.default_params()  # faint gratings' windows: a prior of no change (see _corridor.linearised)
        return robot, p.replace(cruise=p.cruise.replace(speed=self.speed), lateral=p.lateral.replace(energy_floor=3e-4))

    check_start = staticmethod(_corridor.check_in_corridor)

    def _ratios(self, signals):
        """(measured, predicted) d_moving / d_still per robot. The prediction ``1 - g / v``
        is taken at a settled speed of at least ``MIN_SPEED`` and is at least
        ``MIN_RATIO`` (a robot much slower than a grating moving with it, or stopped at a
        wall: the law puts it on the moving wall), so that it, the errors relative to it
        and the loss stay finite (measured: 46 of 50 batches of random parameters, some
        fast enough to hit a wall, had a NaN loss from ``g / 0``)."""
        y = _corridor.settled_mean(signals.pose[..., 1], self.settle)
        v = _corridor.settled_mean(signals.speed, self.settle)
        half = signals.world.width / 2
        return (half - y) / (half + y), jnp.maximum(1 - signals.world.g / jnp.maximum(v, MIN_SPEED), MIN_RATIO)

    def _errors(self, signals):
        measured, predicted = self._ratios(signals)
        return (measured - predicted) / predicted

    def loss(self, signals):
        return jnp.mean(self._errors(signals) ** 2)

    def figure(self, result):
        """Fig. 4: the settled ratio d_moving / d_still against (v - g) / v, and the lateral
        positions over time."""
        from . import _figures

        fig, (a, b) = _figures.plt().subplots(1, 2, figsize=(11, 4))
        measured, predicted = (np.asarray(x) for x in self._ratios(result.signals))
        lim = [0, 1.1 * max(measured.max(), predicted.max())]
        a.plot(lim, lim, "--", color="0.5", lw=0.8, label="d_moving / d_still = (v - g) / v")
        a.plot(predicted, measured, "o")
        a.set_xlabel("(v - g) / v")
        a.set_ylabel("settled d_moving / d_still")
        a.legend(fontsize=8)
        _figures.lateral(result, title="lateral position over time", ax=b)
        fig.suptitle("Moving gratings (Fig. 4)", fontsize=10)
        fig.tight_layout()
        return fig

    def metrics(self, signals):
        err = jnp.abs(self._errors(signals))
        return {"max_relative_error": jnp.max(err), "mean_relative_error": jnp.mean(err),
                "collisions": jnp.sum(signals.collided[:, -1])}


