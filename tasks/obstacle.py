"""An obstacle beside one wall (Section 3): the robot passes through the middle of the gap.

Reference: the robot's lateral position beside the obstacle is within 10 % of the gap's
width from the gap's middle, with no collision.
"""

from __future__ import annotations

import numpy as np

import rendering as R
from diffnav import sim

from . import _common

NAME = "obstacle"
REFERENCE = {"max_offset_over_gap": 0.10, "collisions": 0}


def world(width=0.6, depth=0.2, length_obstacle=1.0, side="left", x=2.5) -> R.Scene:
    return R.worlds.corridor_with_obstacle(6.0, width, obstacle_x=x, obstacle_side=side, obstacle_depth=depth,
                                           obstacle_length=length_obstacle, left=R.textures.noise(0.04, seed=2),
                                           right=R.textures.noise(0.04, seed=3), obstacle=R.textures.noise(0.03, seed=9))


def run(*, sides=("left", "right"), width=0.6, depth=0.2, length_obstacle=1.0, x=2.5, horizon=330,
        params: sim.Params | None = None, seed: int = 0) -> dict:
    params = params or sim.Params()
    env = sim.Env(sim.Config(horizon=horizon))
    rows = []
    for side in sides:
        _, sig = _common.run(env, params, world(width, depth, length_obstacle, side, x), np.array([[0.3, 0.0, 0.0]]),
                             seed=seed)
        px, py = np.asarray(sig.pose[0, :, 0]), np.asarray(sig.pose[0, :, 1])
        beside = np.abs(px - x) < length_obstacle / 4  # the middle half of the obstacle
        sgn = 1.0 if side == "left" else -1.0
        gap = width - depth
        middle = -sgn * depth / 2
        y = float(py[beside].mean()) if beside.any() else float("nan")
        rows.append(dict(side=side, y_beside=y, gap_middle=middle, offset_over_gap=abs(y - middle) / gap,
                         collided=bool(np.asarray(sig.collided[0, -1]))))
    return dict(rows=rows, max_offset_over_gap=max(r["offset_over_gap"] for r in rows),
                collisions=sum(r["collided"] for r in rows), reference=REFERENCE)
