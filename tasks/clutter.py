"""Navigation through clutter to a goal (Section 4, Fig. 6).

A robot with a level panoramic ring crosses a random field of textured cylinders (from
sparse to dense: ``densities``) from (0, 0) to a goal 4 m ahead (``y`` random within
``+-goal_spread``), using only image motion: straight segments, zig-zagging to widen its
view, a map of obstacle points with confidences from each segment's image motion, and a
smooth choice among safe directions (``diffnav.robot.clutter``). Collisions stop the robot
and are counted, never hidden. Reference (the issue's targets for Section 4): at least
95 % reach the goal without collision, paths at most 1.3 times the straight line.

Gradients: right in sign but not in size. The map carries no pathwise derivative through
what the ring saw (``ObstacleMap(detach=True)``: through 1/range it grows without bound
along the loop), and the loss's differences are dominated by the direction choice's
switches between ways round an obstacle, which no pathwise gradient sees (margins
0.07-0.13 m: 0.05 against 0.87 to 0.11 against 5.1); ``segment.length`` acts only
through such switches (zero gradient). Tuning still helps on held-out fields
(``tests/test_clutter.py``); a search sees the switches (``diffnav.search.search``,
``diffnav tune clutter --random N``).

Measured 2026-12-21 (8-11 robots, the margin on a grid of 0.2-0.4 % steps): each robot's
loss jumps by 1-40 % between neighbouring margins, and between runs 1e-6 of the margin
apart (a few float32 steps) the first map points differ by 0.7 mm: the ring's hard
silhouettes make the map jump. With soft-edged rings (``RingSensor(soft_edges=True)``)
the map is continuous in the path, but the loop still carries float32 scatter forward:
headings differing in their last bit (1.5e-7 rad) at the third segment grew to poses
6.5e-5 m and headings 1e-4 rad apart by the sixth, map points then up to 5e-4 m apart
(low-confidence ones), and routes round obstacles switch between margins 0.4 %
apart (robots' losses 0.24 against 0.37): the closed loop amplifies any difference until
the route changes, so no pathwise gradient of the 60 s run follows its differences.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

import rendering as R
from diffnav import robot as rb
from diffnav.robot import Bundle, clutter

from .base import Ref, Task, Worlds, per_robot, rng_from


def clutter_robot(*, n_units: int = 360, n_sectors: int = 36, capacity: int = 576, horizon: int = 600,
                  dt: float = 0.1, method: str = "i2a") -> rb.Robot:
    """The clutter robot: ring, segments, obstacle map (image motion by ``method``: "i2a"
    or "gradient"), goal seeker, kinematic body."""
    return rb.Robot((rb.RingSensor(n_units=n_units, acceptance=2.0), clutter.Segments(),
                     clutter.ObstacleMap(n_sectors=n_sectors, capacity=capacity, method=method), clutter.GoalSeeker()),
                    rb.Kinematic(radius=0.05), dt=dt, horizon=horizon)


def _one(robot, params, scene, key, pose):
    final, sig = rb.rollout(robot, params, scene, key, pose)
    m = final.parts["map"]
    return sig, m.points, m.confidence


@jax.jit
def _batched(robot, params, scenes, keys, poses):
    from diffnav.batching import sharded_map

    # over every device there is (one: vmap), as the other tasks' rollouts (tasks.base.rollouts)
    return sharded_map(lambda x, r: _one(r, *x), chunk=None)((params, scenes, keys, poses), robot)


@functools.partial(jax.jit, static_argnames=("height",))
def _surface_distance(scenes, points, height=0.3):
    """|clearance| of each map point (n, m, 2) from the scene's objects (m)."""
    return jax.vmap(lambda s, p: jnp.abs(jax.vmap(rb.clearance, (None, 0, None))(s, p, height)))(scenes, points)


class Clutter(Task):
    name = "clutter"
    description = "Navigation through clutter to a goal (Fig. 6): segments, a map from image motion, safe directions"
    reference = {"success_rate": Ref.at_least(0.95, "Section 4: reaches the goal with no collision"),
                 "mean_path_ratio": Ref.at_most(1.3, "Section 4: path length / straight line, successful runs")}
    n_default, n_quick = 100, 8
    horizon = 600  # 60 s: at 0.15 m/s, 2.2 times the straight line
    tunable = ("seek.temperature", "seek.margin", "seek.danger", "seek.zigzag", "segment.length")
    gradient_note = ("the gradient is right in sign, not in size (the direction choice's switches between ways "
                     "round an obstacle): descending helps, best over 30+ iterations; --random N searches instead")

    def __init__(self, *, distance: float = 4.0, densities=(4, 16), goal_spread: float = 0.8, gap: float = 0.4,
                 radius=(0.05, 0.12), arrive: float = 0.15, method: str = "i2a"):
        from rendering.checks import check_positive

        self.distance = check_positive("distance", distance)
        lo, hi = (int(d) for d in densities)
        if not 0 <= lo <= hi:
            raise ValueError(f"densities must be (fewest, most) obstacles with 0 <= fewest <= most, got {densities}")
        self.densities = (lo, hi)
        self.goal_spread = float(goal_spread)
        self.gap = check_positive("gap", gap)
        self.radius = (check_positive("radius[0]", radius[0]), check_positive("radius[1]", radius[1]))
        self.arrive = check_positive("arrive", arrive)
        self.method = method

    def worlds(self, key, n):
        """A field of ``densities[0]`` to ``densities[1]`` cylinders per robot (seeded),
        between 0.5 m from the start and 0.5 m before the goal, at least ``gap`` m apart."""
        rng = rng_from(key)
        count = rng.integers(self.densities[0], self.densities[1] + 1, n)
        gy = rng.uniform(-self.goal_spread, self.goal_spread, n)
        seeds = rng.integers(0, 100_000, n)
        cap = R.Capacity.only(cylinders=max(self.densities[1], 1), planes=1, textures=self.densities[1] + 1)
        D = self.distance
        scenes = [R.worlds.obstacle_field(int(c), seed=int(s), extent=(0.5, D - 0.5, -1.5, 1.5), radius=self.radius,
                                          clear=((0.0, 0.0, 0.35), (D, float(y), 0.35)), gap=self.gap, capacity=cap)
                  for c, s, y in zip(count, seeds, gy)]
        f = lambda a: jnp.asarray(a, jnp.float32)
        return Worlds(R.stack(scenes), Bundle(goal_x=f(np.full(n, D)), goal_y=f(gy), obstacles=f(count)))

    def robot(self):
        robot = clutter_robot(horizon=self.horizon, method=self.method)
        return robot, robot.default_params()

    def per_robot_params(self, params, worlds):
        p = per_robot(params, worlds.info.goal_x.shape[0])
        return p.replace(seek=p.seek.replace(goal_x=worlds.info.goal_x, goal_y=worlds.info.goal_y))

    def starts(self, key, n, worlds):
        return np.zeros((n, 3), np.float32)  # at the origin, facing the field

    def simulate(self, setup, params, worlds, starts, key):
        keys = jax.random.split(key, jnp.shape(starts)[0])
        per = self.per_robot_params(params, worlds)
        sig, pts, conf = _batched(setup, per, worlds.scenes, keys, jnp.asarray(starts, jnp.float32))
        return Bundle({**sig, "map_points": pts, "map_confidence": conf, "world": worlds.info, "params": params})

    def _outcome(self, signals):
        w = signals.world
        pose = signals.pose
        d = jnp.sqrt((pose[..., 0] - w.goal_x[:, None]) ** 2 + (pose[..., 1] - w.goal_y[:, None]) ** 2 + 1e-12)
        straight = jnp.sqrt(w.goal_x**2 + w.goal_y**2)
        collided = signals.collided[:, -1]
        reached = (d[:, -1] <= self.arrive) & ~collided
        ratio = signals.travelled[:, -1] / straight
        return d, straight, reached, collided, ratio

    def loss(self, signals):
        """Mean distance to the goal over the run (in straight-line distances: fast and
        short paths score low) plus a penalty on coming within 3 cm of an object."""
        d, straight, _, _, _ = self._outcome(signals)
        near = jax.nn.relu(0.03 - signals.clearance) / 0.03
        return jnp.mean(d / straight[:, None]) + 10.0 * jnp.mean(near**2)

    def metrics(self, signals):
        d, _, reached, collided, ratio = self._outcome(signals)
        r = reached.astype(jnp.float32)
        n_ok = jnp.maximum(jnp.sum(r), 1.0)
        conf = signals.map_confidence
        good = conf > 0.5
        return {"success_rate": jnp.mean(r), "collision_rate": jnp.mean(collided.astype(jnp.float32)),
                "mean_path_ratio": jnp.where(jnp.sum(r) > 0, jnp.sum(ratio * r) / n_ok, jnp.inf),
                "max_path_ratio": jnp.max(jnp.where(reached, ratio, 0.0)),
                "mean_final_distance": jnp.mean(d[:, -1]),
                "map_points_confident": jnp.mean(jnp.sum(good, -1).astype(jnp.float32))}

    def map_error(self, result) -> np.ndarray:
        """Distances (m) of each confident map point (confidence > 0.5) of every robot to
        the nearest object's surface."""
        sig = result.signals
        dist = np.asarray(_surface_distance(result.worlds.scenes, sig.map_points))
        return dist[np.asarray(sig.map_confidence) > 0.5]

    def figure(self, result):
        """Fig. 6: paths from above over the fields, with the map's points (shade: confidence)."""
        from . import _figures

        sig = result.signals
        pose = np.asarray(sig.pose)
        n = min(6, pose.shape[0])
        cols = min(n, 3)
        rows = math.ceil(n / cols)
        fig, axes = _figures.plt().subplots(rows, cols, figsize=(4.2 * cols, 3.6 * rows), squeeze=False)
        _, _, reached, collided, ratio = (np.asarray(x) for x in self._outcome(sig))
        w = sig.world
        for i, ax in enumerate(axes.flat):
            if i >= n:
                ax.axis("off")
                continue
            _figures.draw_scene(ax, jax.tree_util.tree_map(lambda a, i=i: np.asarray(a)[i], result.worlds.scenes))
            pts, c = np.asarray(sig.map_points)[i], np.asarray(sig.map_confidence)[i]
            keep = c > 0.05
            ax.scatter(pts[keep, 0], pts[keep, 1], s=6, c=c[keep], cmap="Reds", vmin=0, vmax=1, label="map")
            ax.plot(np.r_[0.0, pose[i, :, 0]], np.r_[0.0, pose[i, :, 1]], "-", color="tab:blue", lw=1.2, label="path")
            gx, gy = float(np.asarray(w.goal_x)[i]), float(np.asarray(w.goal_y)[i])
            ax.plot([0.0], [0.0], "o", color="tab:green")
            ax.plot([gx], [gy], "*", color="gold", ms=12, mec="k")
            if collided[i]:
                ax.plot(pose[i, -1, 0], pose[i, -1, 1], "x", color="red", ms=10)
            ax.set_xlim(-0.3, gx + 0.3)
            ax.set_ylim(-1.8, 1.8)
            ax.set_aspect("equal", adjustable="box")
            state = "reached" if reached[i] else ("collided" if collided[i] else "not reached")
            ax.set_title(f"{int(np.asarray(w.obstacles)[i])} obstacles: {state}, path {ratio[i]:.2f} x straight",
                         fontsize=8)
        axes.flat[0].legend(fontsize=6, loc="lower left")
        fig.suptitle("Navigation through clutter by image motion (Fig. 6)", fontsize=10)
        fig.tight_layout()
        return fig
