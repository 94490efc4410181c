"""Corridor centring (Section 3, Fig. 4 left): balance the lateral image speeds.

Robots start off the midline of corridors whose two walls carry different textures and
converge to the midline; reference: within 2 % of the width, touching no wall.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

import rendering as R
from diffnav import robot as rb
from diffnav.robot import Bundle

from . import _corridor
from .base import Ref, Task, Worlds, rng_from

TEXTURE_PAIRS = {
    "gratings_5cm_vs_10cm": (R.textures.square_grating(0.05), R.textures.square_grating(0.1)),
    "grating_vs_noise": (R.textures.square_grating(0.05), R.textures.noise(0.03, seed=1)),
    "noise_vs_noise": (R.textures.noise(0.04, seed=2), R.textures.noise(0.02, seed=3)),
}
#: real photographs on the walls (``rendering.textures.photograph``; needs scikit-image)
PHOTO_PAIRS = {"brick_vs_grass": ("brick", "grass"), "grass_vs_gravel": ("grass", "gravel"),
               "gravel_vs_brick": ("gravel", "brick")}
CAPACITY = R.Capacity(walls=2, boxes=0, cylinders=0, planes=1, spheres=0, quads=0, textures=3)
PHOTO_CAPACITY = R.Capacity(walls=2, boxes=0, cylinders=0, planes=1, spheres=0, quads=0, textures=3, images=2)


def world(pair: str = "grating_vs_noise", *, width: float = 0.6, length: float = 8.0, pairs=None,
          photo_size: float = 0.5, capacity: R.Capacity | None = None) -> R.Scene:
    """A corridor with the texture pair ``pair`` of ``pairs`` (default ``TEXTURE_PAIRS``), or
    with the photographs of ``PHOTO_PAIRS`` (one copy per ``photo_size`` m)."""
    pairs = TEXTURE_PAIRS if pairs is None else pairs
    if pair in PHOTO_PAIRS and pair not in pairs:
        left, right = (R.textures.photograph(n, size=photo_size) for n in PHOTO_PAIRS[pair])
        return R.worlds.corridor(length, width, left=left, right=right, capacity=capacity or PHOTO_CAPACITY)
    if pair not in pairs:
        raise ValueError(f"pair must be one of {sorted(pairs) + sorted(PHOTO_PAIRS)}, got {pair!r}")
    left, right = pairs[pair]
    return R.worlds.corridor(length, width, left=left, right=right, capacity=capacity or CAPACITY)


class Centring(Task):
    name = "centring"
    description = "Corridor centring (Fig. 4): robots started off the midline settle on it"
    reference = {"max_final_offset_over_width": Ref.at_most(0.02, "Section 3: within 2 % of the width"),
                 "collisions": Ref.at_most(0, "no wall touched")}
    n_default, n_quick = 6, 2
    tunable = ("centring.gain", "centring.damping")
    horizon = 250
    settle = 50  # steps averaged for the final position

    def __init__(self, *, pairs=tuple(TEXTURE_PAIRS), widths=(0.6,), offset: float = 0.25, randomise: bool = False,
                 width_range=(0.4, 0.9), offset_range=(0.05, 0.3), photographs: bool = False, photo_size: float = 0.5):
        """``photographs``: real photographs on the walls (``PHOTO_PAIRS``, tiles of
        ``photo_size`` m) instead of ``pairs``."""
        if photographs:
            pairs = tuple(PHOTO_PAIRS)
        unknown = [p for p in pairs if p not in TEXTURE_PAIRS and p not in PHOTO_PAIRS]
        if unknown:
            raise ValueError(f"pairs must be among {sorted(TEXTURE_PAIRS) + sorted(PHOTO_PAIRS)}, got {unknown}")
        self.pairs, self.widths, self.offset = tuple(pairs), tuple(widths), offset
        self.randomise, self.width_range, self.offset_range = randomise, tuple(width_range), tuple(offset_range)
        self.photo_size = float(photo_size)
        self.capacity = PHOTO_CAPACITY if any(p in PHOTO_PAIRS for p in self.pairs) else CAPACITY

    def worlds(self, key, n):
        """World i: texture pair ``pairs[(i // 2) % len(pairs)]``, width ``widths[i % len]``
        (two robots, one each side of the midline, per pair). With ``randomise``, drawn
        from ``key``: a random pair and a width uniform in ``width_range`` for each."""
        if self.randomise:
            rng = rng_from(key)
            pair = [self.pairs[k] for k in rng.integers(0, len(self.pairs), n)]
            width = [float(w) for w in rng.uniform(*self.width_range, n)]
        else:
            pair = [self.pairs[(i // 2) % len(self.pairs)] for i in range(n)]
            width = [self.widths[i % len(self.widths)] for i in range(n)]
        return Worlds(R.stack([world(p, width=w, photo_size=self.photo_size, capacity=self.capacity)
                               for p, w in zip(pair, width)]),
                      Bundle(width=jnp.asarray(width, jnp.float32)))

    def robot(self):
        robot = _corridor.linearised(rb.corridor_robot())
        return robot, robot.default_params()

    def starts(self, key, n, worlds):
        """Alternately ``offset`` widths left and right of the midline (with ``randomise``:
        a random side and an offset uniform in ``offset_range``, and a heading within
        +-0.1 rad)."""
        side = np.where(np.arange(n) % 2 == 0, -1.0, 1.0)
        if self.randomise:
            rng = rng_from(key)
            y = rng.choice([-1.0, 1.0], n) * rng.uniform(*self.offset_range, n) * np.asarray(worlds.info.width)
            return np.stack([np.full(n, _corridor.START_X), y, rng.uniform(-0.1, 0.1, n)], 1)
        y = side * self.offset * np.asarray(worlds.info.width)
        return np.stack([np.full(n, _corridor.START_X), y, np.zeros(n)], 1)

    check_start = staticmethod(_corridor.check_in_corridor)

    def loss(self, signals):
        """Mean squared lateral offset over the run, in units of the width squared."""
        y = signals.pose[..., 1] / signals.world.width[:, None]
        return jnp.mean(y**2)

    def figure(self, result):
        """Fig. 4 (left): each robot's lateral position (in widths) settling on the midline."""
        from . import _figures

        return _figures.lateral(result, title="Centring (Fig. 4): lateral position / width over time",
                                width=result.signals.world.width)

    def metrics(self, signals):
        y = _corridor.settled_mean(signals.pose[..., 1], self.settle)
        off = jnp.abs(y) / signals.world.width
        return {"max_final_offset_over_width": jnp.max(off), "mean_final_offset_over_width": jnp.mean(off),
                "collisions": jnp.sum(signals.collided[:, -1])}


