"""Speed control in a tapered corridor (Section 3; Srinivasan et al. 1996).

Holding ``omega_L + omega_R`` at a set point ``S`` makes speed proportional to the local
width on the midline: ``v = S W / 4``, slowing where the corridor narrows. Reference:
proportional fit with R^2 >= 0.95 and slope within 5 % of ``S / 4``.
"""

from __future__ import annotations

import jax.numpy as jnp

import rendering as R
from diffnav import robot as rb
from diffnav.robot import Bundle

from . import _corridor
from .base import Ref, Task, Worlds, check_flag, check_spreads, rng_from


def world(width_start=0.8, width_end=0.3, length=6.0, *, seeds=(2, 5)) -> R.Scene:
    """The tapered corridor; ``seeds``: of the left and the right wall's noise textures."""
    return R.worlds.tapered_corridor(length, width_start, width_end, left=R.textures.noise(0.04, seed=seeds[0]),
                                     right=R.textures.noise(0.04, seed=seeds[1]), capacity=_corridor.lean())


class Speed(_corridor.MidlineStarts, Task):
    name = "speed"
    description = "Speed control in a tapered corridor: speed in proportion to the width, v = S W / 4"
    reference = {"r2": Ref.at_least(0.95, "proportional fit of speed to width"),
                 "slope_error": Ref.at_most(0.05, "slope within 5 % of S / 4"),
                 "collisions": Ref.at_most(0, "no wall touched")}
    n_default, n_quick = 1, 1
    tunable = ("speed.gain", "centring.gain")
    horizon = 400
    skip = 60  # steps before the speed has settled
    # 1 m into the corridor: nearer its open end a robot turning at high centring gain saw
    # past the end of the wall behind it (its image speed jumped as a ray crossed the end;
    # measured from 0.2 m: the gradient 145 % off a central difference at gain 3)
    start_x = 1.0

    def __init__(self, *, tapers=((0.8, 0.3),), length: float = 6.0, randomise: bool = False,
                 width_spread: float = 0.1, offset_spread: float = 0.05, heading_spread: float = 0.1):
        """``tapers``: (start, end) widths in m, one per robot in turn. ``randomise``:
        worlds and starts drawn from the key (a taper of ``tapers`` with each end's width
        within ``+-width_spread`` m, the walls' noise textures, the start within
        ``+-offset_spread`` m of the midline heading within ``+-heading_spread`` rad), so
        that each tuning iteration, and the validation, sees other corridors; without it
        the corridors and the start are fixed (the reference's experiment)."""
        self.tapers, self.length = tuple(tuple(t) for t in tapers), length
        if not self.tapers or not all(len(t) == 2 and min(t) > 0 for t in self.tapers):
            raise ValueError(f"tapers must be (start, end) widths > 0 in m, got {tapers!r}")
        self.randomise = check_flag("randomise", randomise)
        narrow = min(min(t) for t in self.tapers)
        # the narrowest corridor at least 0.2 m wide; the start inside it with 0.1 m to spare
        self.width_spread, self.offset_spread, self.heading_spread = check_spreads(
            ("width_spread", width_spread, max(round(narrow - 0.2, 6), 0.0)), ("offset_spread", offset_spread, 0.1),
            ("heading_spread", heading_spread, 0.3))

    def worlds(self, key, n):
        """World i: taper ``tapers[i % len]`` (with ``randomise``: drawn from ``key``, see
        ``__init__``)."""
        if self.randomise:
            rng = rng_from(key)
            base = [self.tapers[k] for k in rng.integers(0, len(self.tapers), n)]
            d = rng.uniform(-self.width_spread, self.width_spread, (n, 2))
            t = [(float(a + da), float(b + db)) for (a, b), (da, db) in zip(base, d)]
            seeds = [tuple(int(v) for v in sd) for sd in rng.integers(0, 10_000, (n, 2))]
        else:
            t = [self.tapers[i % len(self.tapers)] for i in range(n)]
            seeds = [(2, 5)] * n
        return Worlds(R.stack([world(a, b, self.length, seeds=sd) for (a, b), sd in zip(t, seeds)]),
                      Bundle(width_start=jnp.asarray([a for a, _ in t], jnp.float32),
                             width_end=jnp.asarray([b for _, b in t], jnp.float32)))

    def robot(self):
        robot = _corridor.linearised(rb.corridor_robot(speed_control=True))
        p = robot.default_params()
        # damping 1.5 s, as the cruise task's: the corridor robot's 3 s amplified the image
        # speeds' step-to-step noise at high centring gains (measured: the loss's gradient
        # 4 and 5 off by 38x and 19x central differences, within 1.8 % at 1.5 s)
        return robot, p.replace(speed=p.speed.replace(initial=0.1), centring=p.centring.replace(damping=1.5))

    check_start = staticmethod(_corridor.check_in_corridor)

    def _fit(self, signals):
        x, v = signals.pose[..., 0], signals.speed
        w = signals.world
        T = x.shape[1]
        skip = min(self.skip, T // 4)  # a short rollout (a gradient check) keeps its last 3/4
        keep = ((jnp.arange(T) >= skip)[None, :] & (x < self.length - 0.3)).astype(jnp.float32)
        W = w.width_start[:, None] + (w.width_end - w.width_start)[:, None] * x / self.length
        slope = jnp.sum(keep * W * v) / jnp.maximum(jnp.sum(keep * W * W), 1e-12)
        vm = jnp.sum(keep * v) / jnp.maximum(jnp.sum(keep), 1.0)
        r2 = 1 - jnp.sum(keep * (v - slope * W) ** 2) / jnp.maximum(jnp.sum(keep * (v - vm) ** 2), 1e-12)
        return slope, r2, keep, W

    def loss(self, signals):
        """Mean squared relative speed error against ``S W / 4`` over the settled steps."""
        S = signals.params.speed.setpoint
        _, _, keep, W = self._fit(signals)
        return jnp.sum(keep * ((signals.speed - S * W / 4) / (S * W / 4)) ** 2) / jnp.maximum(jnp.sum(keep), 1.0)

    def figure(self, result):
        """Speed against the local width once settled, beside the law v = S W / 4."""
        import numpy as np

        from . import _figures

        slope, r2, keep, W = (np.asarray(x) for x in self._fit(result.signals))
        v = np.asarray(result.signals.speed)
        S = float(np.asarray(result.params.speed.setpoint))
        fig, ax = _figures.plt().subplots(figsize=(6, 4))
        k = keep > 0
        ax.plot(W[k], v[k], ".", ms=3, label="robot")
        w = np.linspace(W[k].min(), W[k].max(), 10)
        ax.plot(w, S * w / 4, "--", color="0.3", label="v = S W / 4")
        ax.plot(w, float(slope) * w, "-", color="tab:red", lw=1, label=f"fit: v = {float(slope):.3f} W (R2 {float(r2):.3f})")
        ax.set_xlabel("corridor width (m)")
        ax.set_ylabel("speed (m/s)")
        ax.set_title("Speed control in a tapered corridor", fontsize=10)
        ax.legend(fontsize=8)
        fig.tight_layout()
        return fig

    def metrics(self, signals):
        slope, r2, _, _ = self._fit(signals)
        target = jnp.asarray(signals.params.speed.setpoint, jnp.float32) / 4
        return {"slope": slope, "target_slope": target, "slope_error": jnp.abs(slope - target) / target, "r2": r2,
                "collisions": jnp.sum(signals.collided[:, -1])}
