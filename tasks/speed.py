"""Speed control in a tapered corridor (Section 3; Srinivasan et al. 1996).

Holding ``omega_L + omega_R`` at a set point ``S`` makes speed proportional to the local
width on the midline: ``v = S W / 4``, slowing where the corridor narrows. Reference:
proportional fit with R^2 >= 0.95 and slope within 5 % of ``S / 4``.
"""

from __future__ import annotations

import numpy as np

import rendering as R
from diffnav import sim

from . import _common

NAME = "speed"
REFERENCE = {"min_r2": 0.95, "max_slope_error": 0.05}


def world(width_start=0.8, width_end=0.3, length=6.0) -> R.Scene:
    return R.worlds.tapered_corridor(length, width_start, width_end, left=R.textures.noise(0.04, seed=2),
                                     right=R.textures.noise(0.04, seed=5))


def run(*, setpoint: float = 1.0, width_start=0.8, width_end=0.3, length=6.0, horizon: int = 400,
        skip: int = 60, params: sim.Params | None = None, seed: int = 0) -> dict:
    params = params or sim.Params(speed_setpoint=setpoint, cruise_speed=0.1)
    env = sim.Env(sim.Config(horizon=horizon, speed_control=True))
    _, sig = _common.run(env, params, world(width_start, width_end, length), np.array([[0.2, 0.0, 0.0]]), seed=seed)
    x = np.asarray(sig.pose[0, :, 0])
    v = np.asarray(sig.speed[0])
    keep = (np.arange(len(x)) >= skip) & (x < length - 0.3)
    W = width_start + (width_end - width_start) * x[keep] / length
    vk = v[keep]
    slope = float((W @ vk) / (W @ W))
    r2 = float(1 - np.sum((vk - slope * W) ** 2) / np.sum((vk - vk.mean()) ** 2))
    target = float(params.speed_setpoint) / 4
    return dict(slope=slope, target_slope=target, slope_error=abs(slope - target) / target, r2=r2,
                n_samples=int(keep.sum()), collided=bool(np.asarray(sig.collided[0, -1])), reference=REFERENCE)
