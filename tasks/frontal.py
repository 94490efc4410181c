"""A wall across the corridor (Section 3): virtual peering measures its range ahead and
the robot stops at a set distance. Reference: within 10 % of the set distance."""

from __future__ import annotations

import numpy as np

import rendering as R
from diffnav import sim

from . import _common

NAME = "frontal"
REFERENCE = {"max_relative_error": 0.10}


def world(length=3.0, width=0.6) -> R.Scene:
    return R.worlds.corridor(length, width, closed=True, left=R.textures.noise(0.04, seed=2),
                             right=R.textures.noise(0.04, seed=3))


def run(*, stop_distances=(0.3, 0.5), length=3.0, horizon=260, params: sim.Params | None = None, seed=0) -> dict:
    env = sim.Env(sim.Config(horizon=horizon, frontal_control=True))
    rows = []
    for sd in stop_distances:
        p = params or sim.Params(stop_distance=sd)
        p = sim.Params(**{**p.__dict__, "stop_distance": sd})
        _, sig = _common.run(env, p, world(length), np.array([[0.3, 0.0, 0.0]]), seed=seed)
        final = length - float(np.asarray(sig.pose[0, -1, 0]))
        rows.append(dict(stop_distance=sd, final_distance=final, relative_error=abs(final - sd) / sd,
                         final_speed=float(np.asarray(sig.speed[0, -1])), collided=bool(np.asarray(sig.collided[0, -1]))))
    return dict(rows=rows, max_relative_error=max(r["relative_error"] for r in rows), reference=REFERENCE)
