"""Corridor centring (Section 3, Fig. 4 left): balance the lateral image speeds.

Robots start off the midline of corridors whose two walls carry different textures and
converge to the midline; reference: within 2 % of the width, touching no wall.
"""

from __future__ import annotations

import numpy as np

import rendering as R
from diffnav import sim

from . import _common

NAME = "centring"
REFERENCE = {"max_final_offset_over_width": 0.02, "collisions": 0}
TEXTURE_PAIRS = {
    "gratings_5cm_vs_10cm": (R.textures.square_grating(0.05), R.textures.square_grating(0.1)),
    "grating_vs_noise": (R.textures.square_grating(0.05), R.textures.noise(0.03, seed=1)),
    "noise_vs_noise": (R.textures.noise(0.04, seed=2), R.textures.noise(0.02, seed=3)),
}
CAPACITY = R.Capacity(walls=2, boxes=0, cylinders=0, planes=1, spheres=0, quads=0, textures=3)


def world(pair: str = "grating_vs_noise", *, width: float = 0.6, length: float = 8.0) -> R.Scene:
    if pair not in TEXTURE_PAIRS:
        raise ValueError(f"pair must be one of {sorted(TEXTURE_PAIRS)}, got {pair!r}")
    left, right = TEXTURE_PAIRS[pair]
    return R.worlds.corridor(length, width, left=left, right=right, capacity=CAPACITY)


def default_params() -> sim.Params:
    return sim.Params()


def run(*, pairs=tuple(TEXTURE_PAIRS), offsets=(-0.15, 0.15), width: float = 0.6, horizon: int = 250,
        settle: int = 50, params: sim.Params | None = None, seed: int = 0) -> dict:
    """Metrics per texture pair: final offset / width (mean of the last ``settle`` steps)."""
    env = sim.Env(sim.Config(horizon=horizon))
    params = params or default_params()
    out = {}
    for pair in pairs:
        poses = np.array([[0.3, y, 0.0] for y in offsets])
        _, sig = _common.run(env, params, world(pair, width=width), poses, seed=seed)
        y = np.asarray(sig.pose[:, -settle:, 1])
        out[pair] = dict(final_offset_over_width=np.abs(y.mean(1)) / width,
                         collisions=int(np.asarray(sig.collided[:, -1]).sum()))
    worst = max(float(v["final_offset_over_width"].max()) for v in out.values())
    return dict(per_pair=out, max_final_offset_over_width=worst,
                collisions=sum(v["collisions"] for v in out.values()), reference=REFERENCE)
