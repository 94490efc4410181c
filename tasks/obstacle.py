"""An obstacle beside one wall (Section 3): the robot passes through the middle of the gap.

Obstacles protrude 0.2 m and 0.3 m (to the midline) into a 0.6 m corridor, on either side.
The corridor robot maps obstacles from its ring's image motion and steers round one
ahead (``corridor_robot(avoid=True)``; without it, an obstacle reaching the midline is hit
head-on at its corner). Reference: the robot's lateral position beside the obstacle is
within 10 % of the gap's width from the gap's middle, with no collision.

The centring's rate term is low-passed here (``centring.rate_filter`` 0.5 s): at the
obstacle's ends the image speeds step from one control period to the next as the depth
edge passes through a lateral window, and the unfiltered rate term turned those steps
into turn commands at the body's limit (the pathwise gradient by the centring gain at 2
and 3, eight robots: -4.5 and -121 unfiltered, 7e-4 and -0.15 filtered; the loss 0.051
both ways, and the task's reference met both ways: the offset in the gap 1.9 % of its
width, no collision).

Gradients: still not reliable here, measured. The loss is rough at sub-per-cent steps of
the centring gain: over gains 1.9-2.1 in steps of 0.005 (no avoidance, the 0.2 m
obstacle, filtered) each robot's loss jitters by 1-3 % from one step to the next, one
step by 33 %, around a trend of under 1 % over the whole interval: the closed loop past
the depth edge is chaotic. With the avoidance, the map's points are placed at segment
ends (a discrete event in time) and the map is detached from the pathwise derivative (see
``clutter.ObstacleMap``): the pathwise gradient, averaged over four points of each
interval (eight robots), is 92-1450 % off the 1 % difference at gains 0.5-4 and 108-221 %
at damping 1-6, of the opposite sign at 7 of the 8 points. Averaging over more noise does not help: 64
robots at 5 % steps (the gradient averaged over 4 points of each interval) gave
differences of 4.2e-3, -2.3e-3 and -3.9e-3 at gains 1, 2 and 3 against gradients of
-9e-4, -0.010 and -0.093 (at the points alone -8.8e-4, -6.6e-4 and +0.066): the loss is
nearly flat in the gain (0.0529 at 1, 0.0516 at 3): beside the obstacle the robot is within
1.9 % of the gap's middle (3.6e-4 squared), so nearly all of it is the approach and the
departure in the Gaussian's tails, where the robot keeps to the corridor's middle.
Tune the centring gains on the ``centring`` or ``cruise`` tasks, or search this one
(``diffnav.search.search``; ``diffnav tune obstacle --grid centring.gain=...`` or
``--random N``).
"""

from __future__ import annotations

import jax.numpy as jnp

import rendering as R
from diffnav import robot as rb
from diffnav.robot import Bundle

from . import _corridor
from .base import Ref, Task, Worlds


def world(width=0.6, depth=0.2, length_obstacle=1.0, side="left", x=2.5) -> R.Scene:
    return R.worlds.corridor_with_obstacle(6.0, width, obstacle_x=x, obstacle_side=side, obstacle_depth=depth,
                                           obstacle_length=length_obstacle, left=R.textures.noise(0.04, seed=2),
                                           right=R.textures.noise(0.04, seed=3), obstacle=R.textures.noise(0.03, seed=9),
                                           capacity=_corridor.lean(boxes=1, textures=4))


class Obstacle(Task):
    name = "obstacle"
    description = "An obstacle beside one wall (Section 3): the robot passes through the middle of the gap"
    reference = {"max_offset_over_gap": Ref.at_most(0.10, "Section 3: through the gap's middle"),
                 "collisions": Ref.at_most(0, "no wall or obstacle touched")}
    n_default, n_quick = 4, 4
    tunable = ("centring.gain", "centring.damping")
    horizon = 330

    def __init__(self, *, width=0.6, depths=(0.2, 0.3), length_obstacle=1.0, x=2.5, avoid: bool = True):
        self.width, self.depths, self.length_obstacle, self.x = width, tuple(depths), length_obstacle, x
        if not self.depths or not all(0 < d < width for d in self.depths):
            raise ValueError(f"depths must be obstacle depths in (0, width={width}) m, got {depths}")
        self.avoid = bool(avoid)

    def worlds(self, key, n):
        """World i: the obstacle on the left wall for even i, on the right for odd i,
        protruding ``depths[(i // 2) % len(depths)]``."""
        sides = ["left" if i % 2 == 0 else "right" for i in range(n)]
        depth = [self.depths[(i // 2) % len(self.depths)] for i in range(n)]
        scenes = R.stack([world(self.width, d, self.length_obstacle, s, self.x) for s, d in zip(sides, depth)])
        sign = jnp.asarray([1.0 if s == "left" else -1.0 for s in sides], jnp.float32)
        d = jnp.asarray(depth, jnp.float32)
        return Worlds(scenes, Bundle(side=sign, gap_middle=-sign * d / 2, gap=self.width - d, depth=d))

    def robot(self):
        robot = rb.corridor_robot(avoid=self.avoid)
        p = robot.default_params()
        # the rate term low-passed (0.5 s): the obstacle's ends step the image speeds
        return robot, p.replace(centring=p.centring.replace(rate_filter=0.5))

    check_start = staticmethod(_corridor.check_in_corridor)

    def _offsets(self, signals):
        px, py = signals.pose[..., 0], signals.pose[..., 1]
        beside = (jnp.abs(px - self.x) < self.length_obstacle / 4).astype(jnp.float32)  # the obstacle's middle half
        y = jnp.sum(beside * py, 1) / jnp.maximum(jnp.sum(beside, 1), 1.0)
        seen = jnp.sum(beside, 1) > 0
        return jnp.where(seen, jnp.abs(y - signals.world.gap_middle) / signals.world.gap, jnp.inf)

    def loss(self, signals):
        """Mean squared lateral offset from the gap's middle (in gap widths), each step
        weighted by its nearness to the obstacle's centre (a Gaussian of the obstacle's
        length: smooth, and never zero, so that short rollouts have a gradient too)."""
        px, py = signals.pose[..., 0], signals.pose[..., 1]
        w = jnp.exp(-(((px - self.x) / self.length_obstacle) ** 2))
        off = (py - signals.world.gap_middle[:, None]) / signals.world.gap[:, None]
        return jnp.mean(jnp.sum(w * off**2, 1) / jnp.sum(w, 1))

    def figure(self, result):
        """Lateral positions over time, passing the obstacle through the gap's middle."""
        from . import _figures

        return _figures.lateral(result, title="Obstacle beside a wall: lateral position over time")

    def metrics(self, signals):
        return {"max_offset_over_gap": jnp.max(self._offsets(signals)),
                "collisions": jnp.sum(signals.collided[:, -1])}
