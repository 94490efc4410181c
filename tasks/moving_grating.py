"""The moving-grating experiment (Fig. 4): one wall's grating moves at speed g.

With image speeds ``(v - g)/d_moving`` and ``v/d_still`` balanced, the robot settles at
``d_moving / d_still = (v - g) / v``: towards a grating moving with it, away from one
moving against it; the grating period does not matter. Reference: within 5 %.
"""

from __future__ import annotations

import numpy as np

import rendering as R
from diffnav import sim

from . import _common

NAME = "moving_grating"
RATIOS = (-0.5, -0.25, 0.25, 0.5)  # g / v
REFERENCE = {"max_relative_error": 0.05}
CAPACITY = R.Capacity(walls=2, boxes=0, cylinders=0, planes=1, spheres=0, quads=0, textures=3)


def world(g: float, *, period: float = 0.05, width: float = 0.6, length: float = 8.0) -> R.Scene:
    """Left wall: square grating of ``period`` moving at ``g`` m/s along +x; right: still."""
    return R.worlds.corridor(length, width, left=R.textures.square_grating(period, velocity=g),
                             right=R.textures.square_grating(period), capacity=CAPACITY)


def run(*, ratios=RATIOS, periods=(0.05, 0.1), width: float = 0.6, horizon: int = 300, settle: int = 100,
        params: sim.Params | None = None, seed: int = 0) -> dict:
    params = params or sim.Params()
    v = float(params.cruise_speed)
    env = sim.Env(sim.Config(horizon=horizon))
    rows = []
    for period in periods:
        scenes = R.stack([world(r * v, period=period, width=width) for r in ratios])
        poses = np.array([[0.3, 0.0, 0.0]] * len(ratios))
        _, sig = _common.run(env, params, scenes, poses, seed=seed, scene_batched=True)
        y = np.asarray(sig.pose[:, -settle:, 1]).mean(1)
        for r, yy, col in zip(ratios, y, np.asarray(sig.collided[:, -1])):
            measured = (width / 2 - yy) / (width / 2 + yy)
            predicted = 1 - r
            rows.append(dict(g_over_v=r, period=period, d_ratio=float(measured), predicted=predicted,
                             relative_error=float(abs(measured - predicted) / predicted), collided=bool(col)))
    return dict(rows=rows, max_relative_error=max(r["relative_error"] for r in rows), reference=REFERENCE)
