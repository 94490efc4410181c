"""The bee tunnel test (Section 5; Srinivasan et al. 1996, 1997).

The Distance2 odometer is calibrated in a 14 cm tunnel (each robot's set value is its own
reading after ``target`` metres there); in tunnels of other widths the robots stop in
proportion to the width, as bees do. One robot per wall texture, as bees are tested in
groups (single textures scatter by several %). In a 14 cm tunnel lined with axial stripes
the odometer gathers almost nothing and the robot does not stop.
"""

from __future__ import annotations

import jax.numpy as jnp

import rendering as R
from diffnav import robot as rb
from diffnav.robot import Bundle

from . import _corridor
from .base import Ref, Task, Worlds, check_flag, check_spreads, first_crossing, rng_from

CAPACITY = R.Capacity(walls=2, boxes=0, cylinders=0, planes=1, spheres=0, quads=0, textures=3)


class BeeTunnel(_corridor.MidlineStarts, Task):
    """Robots ``i < len(widths) * len(texture_seeds)``: tunnel ``widths[i // seeds]``,
    texture ``texture_seeds[i % seeds]``; the last robot: the striped tunnel."""

    name = "bee_tunnel"
    description = "Bee tunnel (Section 5): calibrated in 14 cm, robots stop in proportion to the width"
    reference = {"ratio_error_7cm": Ref.at_most(0.05, "stop distance / calibration within 5 % of width ratio"),
                 "ratio_error_22cm": Ref.at_most(0.05, "likewise in the 22 cm tunnel"),
                 "stripes_fraction": Ref.at_most(0.05, "axial stripes: the odometer gathers < 5 %"),
                 "stripes_stopped": Ref.at_most(0, "axial stripes: the robot does not stop")}
    horizon = 900
    # the centring gain is flat here (0.5-4 change the loss by under 1e-7 of its 5e-5);
    # gradients: right at 10 % steps, 1 % differences are float32 scatter (tests/test_gradients.py)
    tunable = ("ring.blur", "lateral.ref_step")

    def __init__(self, *, widths=(0.07, 0.14, 0.22), calibration_width: float = 0.14, target: float = 0.6,
                 speed: float = 0.02, texture_seeds=(6, 7, 8, 9), randomise: bool = False,
                 width_spread: float = 0.1, offset_spread: float = 0.005, heading_spread: float = 0.05):
        """``randomise``: tunnels and starts drawn from the key, so that each tuning
        iteration, and the validation, sees other tunnels: ``len(texture_seeds)`` noise
        textures (one per column of robots, shared by its robots in every width, as the
        fixed experiment pairs them), each test tunnel's width within ``+-width_spread`` of
        its nominal width (a fraction; the calibration tunnel stays ``calibration_width``),
        each start within ``+-offset_spread`` m of the midline heading within
        ``+-heading_spread`` rad; without it the tunnels are ``texture_seeds`` x ``widths``
        and the robots start on the midline (the reference's experiment)."""
        if calibration_width not in widths:
            raise ValueError(f"calibration_width {calibration_width} must be one of widths {widths}")
        self.widths, self.cal, self.target, self.speed = tuple(widths), calibration_width, target, speed
        self.seeds = tuple(texture_seeds)
        self.randomise = check_flag("randomise", randomise)
        (self.width_spread,) = check_spreads(("width_spread", width_spread, 0.3))
        # the robot (radius 1 cm) starts at least 5 mm from a wall of the narrowest tunnel
        room = max(round(min(self.widths) * (1 - self.width_spread) / 2 - 0.015, 6), 0.0)
        self.offset_spread, self.heading_spread = check_spreads(
            ("offset_spread", offset_spread, room), ("heading_spread", heading_spread, 0.2))

    @property
    def n_default(self):
        return len(self.widths) * len(self.seeds) + 1

    n_quick = property(lambda self: self.n_default)
    fixed_robots = True  # widths x texture seeds + the stripes

    def worlds(self, key, n):  # n is n_default (fixed_robots: Task.batch refuses any other)
        """Robot ``j * len(texture_seeds) + i``: width ``widths[j]``, texture seed
        ``texture_seeds[i]`` (with ``randomise``: drawn from ``key``, see ``__init__``);
        ``info.nominal``: the width each robot's stop is judged against, ``info.width``
        the width it drives in."""
        k = len(self.seeds)
        if self.randomise:
            rng = rng_from(key)
            seeds = [int(v) for v in rng.integers(0, 10_000, k)]
            scale = 1 + rng.uniform(-self.width_spread, self.width_spread, (len(self.widths), k))
        else:
            seeds, scale = list(self.seeds), [[1.0] * k for _ in self.widths]
        scenes, width, nominal = [], [], []
        for j, w in enumerate(self.widths):
            for i, s in enumerate(seeds):
                wi = w if w == self.cal else float(w * scale[j][i])
                t = R.textures.noise(0.02, seed=s)
                scenes.append(R.worlds.corridor(4.0, wi, left=t, right=t, capacity=CAPACITY))
                width.append(wi)
                nominal.append(w)
        stripe = R.textures.axial_stripes(0.02)
        scenes.append(R.worlds.corridor(4.0, self.cal, left=stripe, right=stripe, capacity=CAPACITY))
        return Worlds(R.stack(scenes), Bundle(width=jnp.asarray(width + [self.cal], jnp.float32),
                                              nominal=jnp.asarray(nominal + [self.cal], jnp.float32),
                                              stripes=jnp.asarray([False] * (n - 1) + [True])))

    def robot(self):
        robot = _corridor.linearised(rb.corridor_robot(radius=0.01), warm_start=True)
        p = robot.default_params()
        return robot, p.replace(cruise=p.cruise.replace(speed=self.speed), body=p.body.replace(max_speed=0.05))

    check_start = staticmethod(_corridor.check_in_corridor)

    def _measures(self, signals):
        k = len(self.seeds)
        d2, tr = signals.distance2, signals.travelled
        ic = self.widths.index(self.cal)
        cal = slice(ic * k, (ic + 1) * k)
        setv = jnp.stack([jnp.interp(self.target, tr[i], d2[i]) for i in range(cal.start, cal.stop)])
        ratio = {}
        # at least 1 mm: a calibration whose odometer never moved stops at 0 (set value 0)
        stop_cal = jnp.maximum(first_crossing(d2[cal], tr[cal], setv), 1e-3)
        width = signals.world.width
        for j, w in enumerate(self.widths):
            rows = slice(j * k, (j + 1) * k)
            # each stop against its own tunnel's width (the nominal one's without randomise),
            # scaled back to the nominal width
            ratio[w] = jnp.mean(first_crossing(d2[rows], tr[rows], setv) / stop_cal * (w / width[rows]))
        gathered, travelled = d2[-1, -1], tr[-1, -1]
        normal = jnp.mean(jnp.stack([jnp.interp(travelled, tr[i], d2[i]) for i in range(cal.start, cal.stop)]))
        return ratio, gathered / normal, gathered >= jnp.min(setv)

    def loss(self, signals):
        ratio, _, _ = self._measures(signals)
        return sum(((ratio[w] - w / self.cal) / (w / self.cal)) ** 2 for w in self.widths) / len(self.widths)

    def metrics(self, signals):
        ratio, frac, stopped = self._measures(signals)
        out = {f"ratio_{round(w * 100)}cm": ratio[w] for w in self.widths}
        for w in self.widths:
            out[f"ratio_error_{round(w * 100)}cm"] = jnp.abs(ratio[w] - w / self.cal) / (w / self.cal)
        out["stripes_fraction"] = frac
        out["stripes_stopped"] = stopped.astype(jnp.float32)
        return out



