"""Centring with speed control (Section 3): on the midline, at a speed set by the width.

A robot that balances its lateral image speeds and holds their sum at a set point ``S``
flies on the midline of a corridor of width ``W`` at ``v = S W / 4``: slower where it is
narrow, as bees do. The task asks for the midline and a speed of ``speed_per_width * W``
(default 0.125 /s, met by the task's default ``S = 0.5 rad/s``) in randomised corridors (widths,
texture pairs, start offsets and headings). It is the tuning benchmark's task: centring
gain, ring blur and speed set point all shape its loss. Reference: settled offset within
3 % of the width, settled speed within 10 % of the target, no wall touched.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

import rendering as R
from diffnav import robot as rb
from diffnav.robot import Bundle

from . import _corridor
from .base import Ref, Task, Worlds, rng_from
from .centring import world

# textures for a 0.6 m corridor, scaled with each corridor's width (``scale_textures``):
# coarse enough to be seen across a wide corridor through the ring's 2-unit acceptance and
# blur (the centring task's 2 cm noise reads as no texture from 0.6 m: no image speed on
# that side, an imbalance of 1, a turn into the wall), fine enough for a narrow one (at
# fixed periods of 8-15 cm a robot in a 0.24 m corridor, 12 cm from each wall, sees less
# than a period in its lateral windows, weaves by +-0.25 rad and touches a wall; measured)
REFERENCE_WIDTH = 0.6
TEXTURE_PAIRS = {
    "gratings_10cm_vs_15cm": (R.textures.square_grating(0.10), R.textures.square_grating(0.15)),
    "grating_vs_noise": (R.textures.square_grating(0.12), R.textures.noise(0.08, seed=1)),
    "noise_vs_noise": (R.textures.noise(0.08, seed=2), R.textures.noise(0.12, seed=3)),
}


class Cruise(Task):
    name = "cruise"
    description = "Centring with speed control: on the midline at a speed in proportion to the width"
    reference = {"max_final_offset_over_width": Ref.at_most(0.03, "Section 3: on the midline"),
                 "max_speed_error": Ref.at_most(0.10, "Section 3: v = S W / 4"),
                 "collisions": Ref.at_most(0, "no wall touched")}
    n_default, n_quick = 8, 4
    tunable = ("centring.gain", "ring.blur", "speed.setpoint")
    horizon, horizon_quick = 200, 100
    start_margin = 4.0  # widths between the corridor's open end and the starts (``starts``)
    settle = 30  # steps averaged for the final position and speed
    skip = 20  # steps before the speed term of the loss counts

    def __init__(self, *, pairs=tuple(TEXTURE_PAIRS), width_range=(0.2, 1.2), offset_range=(0.05, 0.2),
                 speed_per_width: float = 0.25, length: float = 8.0, scale_textures: bool = True):
        from rendering.checks import check_positive

        self.speed_per_width = check_positive("speed_per_width", speed_per_width)
        self.pairs, self.width_range, self.offset_range = tuple(pairs), tuple(width_range), tuple(offset_range)
        self.length = check_positive("length", length)
        self.scale_textures = bool(scale_textures)

    def worlds_for(self, key, n, setup):
        """``worlds`` with corridors long enough for ``setup``'s horizon: ``length``, or
        more where the robot, started ``start_margin`` widest widths in, could run past its
        end at the body's speed limit (1000 steps at 0.3 m/s: 30 m; in a shorter corridor
        robots leave it, the loss jumps and its gradient bursts: measured 4.6e6 in the 8 m
        default)."""
        limit = float(np.max(np.asarray(setup.default_params().body.max_speed)))
        start = 1.0 + self.start_margin * self.width_range[1]
        return self.worlds(key, n, length=max(self.length, start + 1.0 + limit * setup.horizon * setup.dt))

    def worlds(self, key, n, *, length: float | None = None):
        """A random texture pair and a width uniform in ``width_range`` per world; with
        ``scale_textures`` (default) the pair's periods are in proportion to the width
        (as given for a 0.6 m corridor), so that the walls look alike from the midline of
        every corridor. ``length``: the corridors' length (default: the task's)."""
        length = self.length if length is None else length
        rng = rng_from(key)
        pair = [self.pairs[k] for k in rng.integers(0, len(self.pairs), n)]
        width = rng.uniform(*self.width_range, n)
        scenes = []
        for p, w in zip(pair, width):
            f = float(w) / REFERENCE_WIDTH if self.scale_textures else 1.0
            pairs = {p: tuple(dataclasses.replace(t, period=t.period * f) for t in TEXTURE_PAIRS[p])}
            scenes.append(world(p, width=float(w), length=length, pairs=pairs))
        return Worlds(R.stack(scenes),
                      Bundle(width=jnp.asarray(width, jnp.float32)))

    def robot(self):
        robot = _corridor.linearised(rb.corridor_robot(speed_control=True))
        p = robot.default_params()
        # S = 4 * speed_per_width: about one ring unit of image motion a step on the
        # midline, I2A's reference step (a faster robot outruns its own motion estimate)
        # damping 1.5 s (the corridor robot's 3 s amplified the estimates' step-to-step noise:
        # at centring gain 5 the turn command sat at its limit in 13.7 % of steps, 3.0 % at
        # 1.5 s; 64 robots, quick horizon), so the gain's range up to 5 stays a regime the
        # pathwise gradient follows (gain 5: 16-20 % off a central difference at 3 s, 0.1 %
        # at 1.5 s; 32 robots)
        return robot, p.replace(speed=p.speed.replace(setpoint=4 * self.speed_per_width),
                                centring=p.centring.replace(damping=1.5))

    def starts(self, key, n, worlds):
        """A random side, an offset uniform in ``offset_range`` widths, a heading within
        +-0.05 rad, 1 m plus ``start_margin`` widths inside the corridor. Nearer its open
        end a robot that turns sees past the end of the wall behind it: no texture there,
        and the image speed jumps as a ray crosses the wall's end (measured: 1 m in, a
        robot in a 1.11 m corridor turned to 0.94 rad at centring gain 5, its rear lateral
        window reached past the end, and its loss jumped by 3 % between gains 1e-4 apart)."""
        rng = rng_from(key)
        y = rng.choice([-1.0, 1.0], n) * rng.uniform(*self.offset_range, n) * np.asarray(worlds.info.width)
        return np.stack([1.0 + self.start_margin * np.asarray(worlds.info.width), y, rng.uniform(-0.05, 0.05, n)], 1)

    check_start = staticmethod(_corridor.check_in_corridor)

    def _speed_error(self, signals):
        target = self.speed_per_width * signals.world.width[:, None]
        return (signals.speed - target) / target

    def loss(self, signals):
        """Mean squared lateral offset (in widths) plus mean squared relative speed error
        after the first ``skip`` steps."""
        y = signals.pose[..., 1] / signals.world.width[:, None]
        e = self._speed_error(signals)[:, min(self.skip, signals.speed.shape[1] // 4):]
        return jnp.mean(y**2) + jnp.mean(e**2)

    def figure(self, result):
        """Lateral position (in widths) and speed (over the target) over time."""
        import numpy as np

        from . import _figures

        fig, (a, b) = _figures.plt().subplots(1, 2, figsize=(11, 3.8))
        _figures.lateral(result, title="lateral position / width", width=result.signals.world.width, ax=a)
        sig = result.signals
        target = self.speed_per_width * np.asarray(sig.world.width)[:, None]
        t = 0.1 * np.arange(1, np.asarray(sig.speed).shape[1] + 1)
        for i, v in enumerate(np.asarray(sig.speed) / target):
            b.plot(t, v, lw=1.2)
        b.axhline(1, color="0.4", lw=0.8, ls="--")
        b.set_xlabel("time (s)")
        b.set_ylabel("speed / (speed_per_width x width)")
        b.set_title("speed against its target", fontsize=10)
        fig.suptitle("Centring with speed control", fontsize=10)
        fig.tight_layout()
        return fig

    def metrics(self, signals):
        off = jnp.abs(_corridor.settled_mean(signals.pose[..., 1], self.settle)) / signals.world.width
        err = jnp.abs(_corridor.settled_mean(self._speed_error(signals), self.settle))
        return {"max_final_offset_over_width": jnp.max(off), "mean_final_offset_over_width": jnp.mean(off),
                "max_speed_error": jnp.max(err), "collisions": jnp.sum(signals.collided[:, -1])}

