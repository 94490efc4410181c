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

Gradients: not reliable here, measured; the ``soft_edges=True`` variant has the loss's
sign. The loss is rough at sub-per-cent steps of the centring gain: over gains 1.9-2.1 in
steps of 0.005 (no avoidance, the 0.2 m obstacle, filtered) each robot's loss jitters by
1-3 % from one step to the next, one step by 33 %, around a trend of under 1 % over the
whole interval. Three causes were found (2026-12-21, by comparing runs 1e-3 of gain
apart with their linear prediction, step by step):

- The ring's hard edges: the box's corners crossing rays make the image jump.
- At the concave corners where the box meets the wall, soft edges were not continuous
  either: a ray hitting the wall beside the box did not see the box's corner as an edge
  (only an edge nearer than the ray's hit counted, and there both depths are equal), and
  one unit jumped by 0.12 for a turn of 4e-5 rad (each robot's loss a staircase in the
  gain, steps of 2e-4 of itself every few 1e-3 of gain). Mended in the renderer: an
  object touching or in front of the line of the wall a ray hits counts as in front
  (``tests/test_edges.py``).
- The detached map (``clutter.ObstacleMap(detach=True)``): at a segment's end the new
  points move with the path, smoothly (the danger ahead changed by 0.0200 for a gain
  step of 1e-3, its tangent with the map attached said 0.0201, detached 8e-5).

``Obstacle(soft_edges=True)`` takes the other two (soft-edged ring, the map attached).
Measured (4 robots, 1 % steps, the gradient averaged over 8 points of each interval),
default against the variant: centring gain 0.5 / 1 / 1.5 / 2 / 2.5: 91 / 107 / 84 / 268 /
26000 % off (the opposite sign at 1 and 2) against 2.5 / 48 / 5.7 / 64 / 48 % (every sign
right); damping 1 / 2 / 3 / 6: 108 / 106 / 394 / 472 % (the opposite sign at 1-3)
against 1.9 / 4.9 / 94 / 1210 % (every sign right). (With walls that ended at the box
instead of the renderer's mend: 7.7 / 26 / 6.4 / 54 / 46 % by the gain, 5.7 / 5.4 / 210 /
160 % by the damping, the opposite sign at 3 and 6.) One change alone is not enough:
soft edges alone (before the renderer's mend) 100-370 % off at gains 0.5-4; with the
walls broken at the box and the map attached but hard edges, 57-1330 %. What is left is steep (with the walls broken at the box, the gradient within
one 1 % interval varied by 2x; at 10 % steps 0.2 % off at 0.5, 49-890 % at 1-3), and the
loss hardly depends on the gain (0.0530-0.0548 over 0.5-2.5): beside the obstacle the
robot is within 2 % of the gap's middle, so nearly all of it is the approach and the
departure in the Gaussian's tails. One source traced (damping 6, one robot, its pathwise
gradient 0.63 at one point among neighbours near 0.005): the map sector a few degrees
off the heading has almost no baseline, its least-squares range read a spurious 0.13 m
(3 m, none, at a damping 1e-3 away) with a derivative of 105 m per unit damping, and the
confidence's ``precision`` (``den / (range / 0.5)^4``) made that a confidence of 0.005
changing at -19 per unit: ``avoiding``'s derivative jumped from 0.06 to 21 there. A
second (damping 1, robot 1): a soft edge's tail crossed a rear sector for one step
(relative texture a fifth of ``min_texture``), whose I2A read 3.9 units of motion changing
at 2300 units per unit damping. Both mended in ``clutter.ObstacleMap``: a far prior on
each sector's inverse range (``prior_baseline``) and a prior of no motion worth the texture
gate's threshold (``energy_floor``), the gate itself as ``r^4 / (r^4 + m^4)``. Measured
after (the same 4 worlds): gains 0.5-2.5 59 / 26 / 890 / 4.1 / 87 %, damping 1-6 6.1 / 0.7
/ 2.9 / 575 %; the loss so flat in the gain (fd 1e-5 to 4e-3 per unit) that four fixed
approaches cannot average out what is left. With ``randomise=True`` (12 random approaches,
the same measurement): gains 0.5 / 1.5 / 2.5 5.6 / 7.1 / 47 % (before the priors 18 / 970
/ 8.8 %, the opposite sign at 1.5), damping 1 / 3 52 / 600 % (144 / 84 %, the opposite
sign at 1); at damping 6 the loop is chaotic (per robot, the gradient swings by +-0.1 to
+-1.9 between points 0.25 % apart, around trends of 1e-3) before and after. The
reference after the priors: the offset beside the box 1.6 % of the gap, no collision
(quick run; 3.6 % over 8 randomised approaches).

The variant's cost (measured as ``diffnav bench step --tasks obstacle`` does, with the
variant in the default's place; 8 robots, an empty cache, back to back; with the walls
broken at the box): the tuning step compiles in 41.8 s against 24.2 s and costs 6.1x its
forward rollouts against 2.0x (soft edges' pose Jacobian 3.3 s a step against 1.2 s; the
map's derivative 12 s of compiling). In whole-walled worlds its forward program compiles
in 21-23 s with the renderer's mend as without it (alternating runs). The variant passes the reference as the
default does (offset 1.9 % of the gap, no collision). Tune the centring gains on the
``centring`` or ``cruise`` tasks, or search this one (``diffnav.search.search``;
``diffnav tune obstacle --grid centring.gain=...`` or ``--random N``).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

import rendering as R
from rendering.checks import to_device
from diffnav import robot as rb
from diffnav.robot import Bundle, clutter

from . import _corridor
from .base import Ref, Task, Worlds, check_flag, check_spreads, rng_from


def world(width=0.6, depth=0.2, length_obstacle=1.0, side="left", x=2.5, *, seeds=(2, 3, 9)) -> R.Scene:
    """The corridor with its box; ``seeds``: of the left wall's, the right wall's and the
    box's noise textures."""
    return R.worlds.corridor_with_obstacle(6.0, width, obstacle_x=x, obstacle_side=side, obstacle_depth=depth,
                                           obstacle_length=length_obstacle, left=R.textures.noise(0.04, seed=seeds[0]),
                                           right=R.textures.noise(0.04, seed=seeds[1]),
                                           obstacle=R.textures.noise(0.03, seed=seeds[2]),
                                           capacity=_corridor.lean(walls=2, boxes=1, textures=4))


class Obstacle(_corridor.MidlineStarts, Task):
    name = "obstacle"
    description = "An obstacle beside one wall (Section 3): the robot passes through the middle of the gap"
    reference = {"max_offset_over_gap": Ref.at_most(0.10, "Section 3: through the gap's middle"),
                 "collisions": Ref.at_most(0, "no wall or obstacle touched")}
    n_default, n_quick = 4, 4
    tunable = ("centring.gain", "centring.damping")
    horizon = 330
    gradient_note = ("the loss is nearly flat in the gains and its pathwise gradient scatters 60x its trend "
                     "(README, Tuning): search it instead, e.g. --random 24 --bounds centring.gain=0.5:5, or descend "
                     "the smoothed loss (--gradient smoothed --sigma 0.1 --pairs 2)")

    def __init__(self, *, width=0.6, depths=(0.2, 0.3), length_obstacle=1.0, x=2.5, avoid: bool = True,
                 soft_edges: bool = False, randomise: bool = False, x_spread: float = 0.3,
                 offset_spread: float = 0.05, heading_spread: float = 0.1):
        """``soft_edges``: the variant with continuous images (soft-edged ring, the map's
        derivative kept; see the module docstring): its gradient has the loss's sign
        where the default's mostly has not, at about three times the tuning step's cost.
        ``randomise``: worlds and starts drawn from the key (a random side, depth and wall
        textures, the obstacle's middle within ``x +- x_spread`` m, the start within
        ``+-offset_spread`` m of the midline heading within ``+-heading_spread`` rad), so
        that a batch, and each tuning iteration, sees different approaches; without it the
        four worlds and one start are fixed (the reference's experiment)."""
        self.width, self.depths, self.length_obstacle, self.x = width, tuple(depths), length_obstacle, x
        if not self.depths or not all(0 < d < width for d in self.depths):
            raise ValueError(f"depths must be obstacle depths in (0, width={width}) m, got {depths}")
        self.avoid = bool(avoid)
        self.soft_edges = check_flag("soft_edges", soft_edges)
        self.randomise = check_flag("randomise", randomise)
        # the box's far end within the run's reach (330 steps end near x = 4.2 m with the
        # defaults): 2.5 + 1.0 + 0.5 = 4.0 m
        self.x_spread, self.offset_spread, self.heading_spread = check_spreads(
            ("x_spread", x_spread, 1.0), ("offset_spread", offset_spread, (width - max(self.depths)) / 2 - 0.08),
            ("heading_spread", heading_spread, 0.5))

    def worlds(self, key, n):
        """World i: the obstacle on the left wall for even i, on the right for odd i,
        protruding ``depths[(i // 2) % len(depths)]`` (with ``randomise``: drawn from
        ``key``, see ``__init__``)."""
        if self.randomise:
            rng = rng_from(key)
            sides = [("left", "right")[k] for k in rng.integers(0, 2, n)]
            depth = [self.depths[k] for k in rng.integers(0, len(self.depths), n)]
            xs = [float(v) for v in rng.uniform(self.x - self.x_spread, self.x + self.x_spread, n)]
            seeds = rng.integers(0, 10_000, (n, 3))
        else:
            sides = ["left" if i % 2 == 0 else "right" for i in range(n)]
            depth = [self.depths[(i // 2) % len(self.depths)] for i in range(n)]
            xs, seeds = [self.x] * n, [(2, 3, 9)] * n
        scenes = R.stack([world(self.width, d, self.length_obstacle, s, x, seeds=tuple(int(k) for k in sd))
                          for s, d, x, sd in zip(sides, depth, xs, seeds)])
        sign = np.asarray([1.0 if s == "left" else -1.0 for s in sides], np.float32)
        d = np.asarray(depth, np.float32)
        return Worlds(scenes, Bundle(side=to_device(sign), gap_middle=to_device(-sign * d / np.float32(2)),
                                     gap=to_device(np.float32(self.width) - d), depth=to_device(d),
                                     obstacle_x=to_device(xs, np.float32)))

    def robot(self):
        # soft edges: the map keeps its pathwise derivative (see the module docstring)
        robot = rb.corridor_robot(avoid=self.avoid, soft_edges=self.soft_edges,
                                  obstacle_map=clutter.ObstacleMap(detach=not self.soft_edges))
        p = robot.default_params()
        # the rate term low-passed (0.5 s): the obstacle's ends step the image speeds
        return robot, p.replace(centring=p.centring.replace(rate_filter=0.5))

    check_start = staticmethod(_corridor.check_in_corridor)

    def _offsets(self, signals):
        px, py = signals.pose[..., 0], signals.pose[..., 1]
        ox = signals.world.obstacle_x[:, None]
        beside = (jnp.abs(px - ox) < self.length_obstacle / 4).astype(jnp.float32)  # the obstacle's middle half
        y = jnp.sum(beside * py, 1) / jnp.maximum(jnp.sum(beside, 1), 1.0)
        seen = jnp.sum(beside, 1) > 0
        return jnp.where(seen, jnp.abs(y - signals.world.gap_middle) / signals.world.gap, jnp.inf)

    def loss(self, signals):
        """Mean squared lateral offset from the gap's middle (in gap widths), each step
        weighted by its nearness to the obstacle's centre (a Gaussian of the obstacle's
        length: smooth, and never zero, so that short rollouts have a gradient too)."""
        px, py = signals.pose[..., 0], signals.pose[..., 1]
        w = jnp.exp(-(((px - signals.world.obstacle_x[:, None]) / self.length_obstacle) ** 2))
        off = (py - signals.world.gap_middle[:, None]) / signals.world.gap[:, None]
        return jnp.mean(jnp.sum(w * off**2, 1) / jnp.sum(w, 1))

    def figure(self, result):
        """Lateral positions over time, passing the obstacle through the gap's middle."""
        from . import _figures

        return _figures.lateral(result, title="Obstacle beside a wall: lateral position over time")

    def metrics(self, signals):
        return {"max_offset_over_gap": jnp.max(self._offsets(signals)),
                "collisions": jnp.sum(signals.collided[:, -1])}
