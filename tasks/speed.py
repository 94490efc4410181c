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
from .base import Ref, Task, Worlds


def world(width_start=0.8, width_end=0.3, length=6.0) -> R.Scene:
    return R.worlds.tapered_corridor(length, width_start, width_end, left=R.textures.noise(0.04, seed=2),
                                     right=R.textures.noise(0.04, seed=5), capacity=_corridor.lean())


class Speed(Task):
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

    def __init__(self, *, tapers=((0.8, 0.3),), length: float = 6.0):
        self.tapers, self.length = tuple(tapers), length

    def worlds(self, key, n):
        t = [self.tapers[i % len(self.tapers)] for i in range(n)]
        return Worlds(R.stack([world(a, b, self.length) for a, b in t]),
                      Bundle(width_start=jnp.asarray([a for a, _ in t], jnp.float32),
                             width_end=jnp.asarray([b for _, b in t], jnp.float32)))

    def robot(self):
        robot = rb.corridor_robot(speed_control=True)
        p = robot.default_params()
        # damping 1.5 s, as the cruise task's: the corridor robot's 3 s amplified the image
        # speeds' step-to-step noise at high centring gains (measured: the loss's gradient
        # 4 and 5 off by 38x and 19x central differences, within 1.8 % at 1.5 s)
        return robot, p.replace(speed=p.speed.replace(initial=0.1), centring=p.centring.replace(damping=1.5))

    def starts(self, key, n, worlds):
        return jnp.tile(jnp.array([[self.start_x, 0.0, 0.0]]), (n, 1))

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
