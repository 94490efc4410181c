"""Egomotion and path integration (Section 5, Fig. 9): a path from interpolation alone.

A robot with two level panoramic rings 3 cm apart on its fore-aft axis (250 units, 15 cm
above the floor, soft edges; the separation equal to a step, where interpolation is exact) moves through a randomised textured room with objects along a scripted
path (straight, an arc, a tight turn or an S-curve: ``WeavingTurn``); every step's
distance and rotation come from the rings by interpolation alone (``Egomotion``) and are
integrated into a path. Reference (Section 5, Fig. 9; the issue's targets): median final
position error under 2 % of the path's length, median heading error under 2 deg, and at
least 95 % of paths within the published 5 % and 5 deg.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

import rendering as R
from rendering.checks import to_device
from diffnav import robot as rb
from diffnav.robot import Bundle

from .base import Ref, Task, Worlds, per_robot, rng_from

SHAPES = ("straight", "arc", "tight turn", "s-curve")


@jax.jit
def _clearances(scene, points):
    return jax.vmap(rb.clearance, (None, 0))(scene, points)


class PathIntegration(Task):
    name = "path_integration"
    description = "Egomotion and path integration (Fig. 9): paths in random rooms from two rings alone"
    reference = {"median_position_error": Ref.at_most(0.02, "Section 5: final position, fraction of the path"),
                 "median_heading_error_deg": Ref.at_most(2.0, "Section 5: final heading"),
                 "fraction_within_5pct_5deg": Ref.at_least(0.95, "Fig. 9: within 5 % and 5 deg")}
    n_default, n_quick = 50, 6
    horizon, horizon_quick = 40, 40  # quick: the same paths in 6 rooms (30 steps: median 2.1 %)
    tunable = ("rings.blur", "egomotion.rotation_step")

    def __init__(self, *, room_size: float = 5.0, n_objects: int = 6, speed: float = 0.12, dt: float = 0.25,
                 separation: float = 0.03, margin: float = 0.15):
        from rendering.checks import check_positive

        self.room_size = check_positive("room_size", room_size)
        self.n_objects, self.speed, self.dt = int(n_objects), check_positive("speed", speed), check_positive("dt", dt)
        self.separation = check_positive("separation", separation)
        self.margin = check_positive("margin", margin)

    def worlds(self, key, n):
        """A random room per robot (seeded), and a path: shape ``SHAPES[i % 4]`` with a
        random sign, rate and period."""
        rng = rng_from(key)
        seeds = rng.integers(0, 100_000, n)
        shape = np.arange(n) % len(SHAPES)
        sign = rng.choice([-1.0, 1.0], n)
        bias = np.select([shape == 1, shape == 2], [sign * rng.uniform(0.15, 0.3, n), sign * rng.uniform(0.4, 0.6, n)],
                         0.0)
        amp = np.where(shape == 3, rng.uniform(0.3, 0.5, n), 0.0)
        period = rng.uniform(3.0, 6.0, n)
        rooms = [R.worlds.textured_room((self.room_size, self.room_size), n_objects=self.n_objects, seed=int(s))
                 for s in seeds]
        return Worlds(R.stack(rooms), Bundle(shape=to_device(shape, np.int32), bias=to_device(bias, np.float32),
                                             amplitude=to_device(amp, np.float32),
                                             period=to_device(period, np.float32)))

    def robot(self):
        robot = rb.Robot((rb.RingPairSensor(separation=self.separation, acceptance=2.0, samples=4, soft_edges=True),
                          rb.Egomotion(separation=self.separation), rb.CruiseSpeed(), rb.WeavingTurn()),
                         dt=self.dt, horizon=self.horizon)
        p = robot.default_params()
        # blur and rotation step as tuned on the egomotion task (``diffnav bench tune``: blur
        # 2.0, step 0.044 rad, separation 0.030 m); the rings render with soft edges (an
        # object's silhouette or a box's corner crossing a unit no longer jumps its
        # intensity). Measured (seed 0, 50 robots): median position error 1.05 % of the
        # path, heading 0.10 deg, 50 of 50 within 5 % / 5 deg, worst 3.5 % and 2.8 deg
        # (hard edges: 1.94 %, 0.13 deg, 47 of 50; rings 4 cm apart, blur 1, step 2 deg:
        # 3.0 %, 1.7 deg, 67 % of 24)
        return robot, p.replace(cruise=p.cruise.replace(speed=self.speed), rings=p.rings.replace(blur=2.0),
                                egomotion=p.egomotion.replace(rotation_step=0.044))

    def per_robot_params(self, params, worlds):
        n = worlds.info.bias.shape[0]
        p = per_robot(params, n)
        w = worlds.info
        return p.replace(weave=p.weave.replace(bias=w.bias, amplitude=w.amplitude, period=w.period))

    def starts(self, key, n, worlds):
        """Within 0.2 m of the room's centre (objects stand 0.5 m or more from it), a
        heading whose planned path (the scripted speed and turns) keeps ``margin`` m
        (0.15) from every object: a path experiment should not end in a collision, but it
        may pass close to objects."""
        rng = rng_from(key)
        info = jax.device_get(worlds.info)
        T = self.horizon + 1
        out = np.zeros((n, 3))
        host = jax.device_get(worlds.scenes)  # sliced on the host: jnp slices compile per leaf (1.4 s)
        for i in range(n):
            scene = jax.tree_util.tree_map(lambda a, i=i: a[i], host)
            r, a = 0.2 * np.sqrt(rng.uniform(0, 1, 32)), rng.uniform(-math.pi, math.pi, 32)
            cand = np.stack([r * np.cos(a), r * np.sin(a), rng.uniform(-math.pi, math.pi, 32)], 1)
            paths = np.stack([self._planned(c, float(info.bias[i]), float(info.amplitude[i]),
                                            float(info.period[i]), T) for c in cand])
            gap = np.asarray(_clearances(scene, jnp.asarray(paths.reshape(-1, 2), jnp.float32))).reshape(32, T)
            ok = np.flatnonzero(gap.min(1) >= self.margin)
            out[i] = cand[ok[0]] if ok.size else cand[np.argmax(gap.min(1))]
        return out

    def _planned(self, start, bias, amplitude, period, T):
        """(T, 2) positions of the scripted path from ``start`` (commanded rates, no lag)."""
        t = self.dt * np.arange(T)
        yaw = start[2] + np.concatenate([[0.0], np.cumsum(self.dt * (bias + amplitude * np.sin(2 * np.pi * t[:-1]
                                                                                             / period)))])
        step = self.speed * self.dt
        xy = start[:2] + np.concatenate([[[0.0, 0.0]], np.cumsum(step * np.stack([np.cos(yaw[:-1]), np.sin(yaw[:-1])],
                                                                                   1), 0)])
        return xy

    def _errors(self, signals):
        # the sensors see the world before the body moves: the last estimate is of the pose
        # after the step before the last
        true, est = signals.pose[:, -2], signals.ego_pose[:, -1]
        path = jnp.maximum(signals.travelled[:, -2], 1e-6)
        pos = jnp.sqrt(jnp.sum((true[:, :2] - est[:, :2]) ** 2, -1) + 1e-12) / path
        d = est[:, 2] - true[:, 2]
        head = jnp.abs(jnp.arctan2(jnp.sin(d), jnp.cos(d)))
        return pos, head

    def loss(self, signals):
        """Mean squared final position error (fraction of the path) plus squared heading error (rad)."""
        pos, head = self._errors(signals)
        return jnp.mean(pos**2 + head**2)

    def figure(self, result):
        """Fig. 9c: estimated (dashed) and true paths over each room."""
        from . import _figures

        sig = result.signals
        true, est = np.asarray(sig.pose), np.asarray(sig.ego_pose)
        n = min(6, true.shape[0])
        cols = min(n, 3)
        rows = math.ceil(n / cols)
        fig, axes = _figures.plt().subplots(rows, cols, figsize=(4 * cols, 4 * rows), squeeze=False)
        pos, head = (np.asarray(x) for x in self._errors(sig))
        for i, ax in enumerate(axes.flat):
            if i >= n:
                ax.axis("off")
                continue
            _figures.draw_scene(ax, jax.tree_util.tree_map(lambda a, i=i: np.asarray(a)[i], result.worlds.scenes))
            start = np.asarray(result.starts)[i]
            t = np.concatenate([start[None], true[i, :-1]])
            ax.plot(t[:, 0], t[:, 1], "-", color="tab:blue", label="true")
            ax.plot(est[i, :, 0], est[i, :, 1], "--", color="tab:orange", label="from image interpolation")
            ax.plot(start[0], start[1], "o", color="tab:green")
            lo, hi = t[:, :2].min(0) - 0.4, t[:, :2].max(0) + 0.4
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
            ax.set_aspect("equal", adjustable="box")
            shape = SHAPES[int(np.asarray(sig.world.shape)[i])]
            ax.set_title(f"{shape}: {100 * pos[i]:.1f} % of the path, {np.degrees(head[i]):.1f} deg", fontsize=8)
            ax.legend(fontsize=6)
        fig.suptitle("Path integration by image interpolation (Fig. 9c)", fontsize=10)
        fig.tight_layout()
        return fig

    def metrics(self, signals):
        pos, head = self._errors(signals)
        hd = jnp.degrees(head)
        within = (pos <= 0.05) & (hd <= 5.0)
        return {"median_position_error": jnp.median(pos), "median_heading_error_deg": jnp.median(hd),
                "max_position_error": jnp.max(pos), "max_heading_error_deg": jnp.max(hd),
                "fraction_within_5pct_5deg": jnp.mean(within.astype(jnp.float32)),
                "collisions": jnp.sum(signals.collided[:, -1])}
