"""Visual odometry (Section 5, Fig. 8, Table 1).

Distance1 integrates ``omega_L + omega_R``; Distance2 integrates ``4 / (1/omega_L +
1/omega_R)``, which does not depend on the lateral position. Runs started centred,
off-centre, and off-centre at a lower speed stop when the odometer reaches a set value
(calibrated as the reading after ``target`` metres of a noise-free run on the midline);
the distances travelled are summarised as in Table 1.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

import rendering as R
from rendering.checks import to_device
from diffnav import robot as rb
from diffnav.robot import Bundle

from . import _corridor
from .base import Ref, Task, Worlds, check_flag, check_range_pair, first_crossing, per_robot, rng_from

PAPER_TABLE1 = {  # SD as % of mean
    "started centred": {"distance1": 2.375, "distance2": 0.717},
    "started off-centre": {"distance1": 4.185, "distance2": 0.489},
    "off-centre, slower": {"distance1": 4.334, "distance2": 2.893},
}
CONDITIONS = {"started centred": (0.0, 0.12), "started off-centre": (1.0, 0.12), "off-centre, slower": (1.0, 0.075)}


LENGTH = 8.5  # m: the fastest runs' 480 steps (5.76 m) from ``_corridor.START_X``, and 1.2 m beyond


def world(width=0.6, length=LENGTH, texture=None):
    """The odometry corridor: both walls carry ``texture`` (default: noise of 4 cm)."""
    t = texture or R.textures.noise(0.04, seed=4)
    cap = _corridor.lean()
    if t.kind == "image":
        cap = dataclasses.replace(cap, images=1)
    return R.worlds.corridor(length, width, left=t, right=t, capacity=cap)


def _key(name):
    return name.replace(",", "").replace(" ", "_").replace("-", "_")


class Odometry(Task):
    """Robot 0 is the calibration run (noise-free, on the midline); robots 1.. are the
    trials, ``runs`` per condition, with image and actuator noise.

    The centring's rate term is low-passed here (``centring.rate_filter`` 0.5 s): the
    slower runs (0.075 m/s, so a damping of 4.8 s by the curvature law) amplified the
    one-step difference of noisy image speeds, and their pathwise derivative grew by
    about 1e3 every 4 s (d pose / d gain 2.6e9 at gain 1.5 by the end) while the robots
    stayed centred. Table 1 holds (SD % off-centre, Distance1 / Distance2: 0.98 / 0.42;
    slower 1.11 / 0.36; no wall touched).

    The runs start 1.5 m into a corridor of 8.5 m (``_corridor.START_X``; before: 0.3 m
    into 6 m, where Distance1 / Distance2 read 1.23 / 0.27 and 0.95 / 0.29): the lateral
    windows of a robot turned toward the midline looked back past the walls' start (a
    miss, read as no motion), and its stop distance jumped by about 1e-4 m between gains
    2.5e-3 apart, always the same way, so that the gain's gradient was 7.2 % off its 3 %
    difference over 64 robots at gain 1 (0.01 % now).

    Gradients, measured (the full run's 25 robots, 3 % steps, the gradient averaged over
    8 points of each interval; ``-m slow`` test; 1 % differences are float32 scatter
    here, 9 % apart between XLA's optimisation levels at gain 0.3): the centring gain
    0.036-2.25 within 1.2 % (0.3-2.25 within 0.7 %; with the old start: 0.3-1 within 3.1 %,
    1.5-2 within 5.5 %); the ring blur 0.8-3 within 1.5 %. From a gain of 2.5 the robots
    weave (2.5: 10.6 % off, 30 % over 64 robots; 3 and 4: 1.7x and 3.2x): search there.
    The loss by the gain (the 25 robots, seed 0): 0.115, 0.182, 0.227, 0.251, 0.294,
    0.263, 0.200, 0.269, 0.393, 0.606, 1.386 and 2.314 at 0.036, 0.1, 0.2, 0.3, 0.7, 1,
    1.5, 2, 2.25, 2.5, 3 and 4: a local minimum near 1.5, and lower still with hardly any
    centring (the loss is the odometer's spread alone: robots that keep their line
    travel alike; ``diffnav tune odometry --params centring.gain --set centring.gain=0.3``,
    15 iterations of 25 robots: validation 0.231 -> 0.112 at 0.036, 80 s; there the robots
    keep their offsets, no wall touched, and Table 1 holds all the more: off-centre
    Distance1 / Distance2 5.85 / 0.14 %). The reference
    step is not tuned: the loss changes by 0.6 % over 0.5-1.5 (0.2949 to 0.2931)."""

    name = "odometry"
    description = "Visual odometry (Table 1): Distance2 is more consistent than Distance1 off-centre"
    reference = {"off_centre_sd2_over_sd1": Ref.at_most(1.0, "Table 1: Distance2 SD < Distance1 SD off-centre"),
                 "slower_sd2_over_sd1": Ref.at_most(1.0, "Table 1: also off-centre at a lower speed")}
    n_quick = 13
    horizon = 480  # the slower runs' 300 steps at 0.12 m/s
    # the speed is each condition's (``per_robot_params``) and the noise is the experiment's
    tunable = ("ring.blur", "centring.gain")  # the reference step: the loss is flat in it
    runs = 8

    def __init__(self, *, target: float = 2.0, width: float = 0.6, offset: float = 0.18, centring_gain: float = 0.7,
                 photograph: str | None = None, photo_size: float = 0.5, randomise: bool = False,
                 width_range=(0.4, 1.0), period_range=(0.02, 0.08)):
        """``photograph``: a real photograph on both walls (``rendering.textures.PHOTOGRAPHS``,
        one copy per ``photo_size`` m; needs scikit-image) instead of procedural noise.
        ``randomise``: each batch (the calibration run and its trials) in a corridor drawn
        from the key, so that each tuning iteration, and the validation, calibrates in
        another corridor: the width uniform in ``width_range`` m, the walls' noise of a
        period log-uniform in ``period_range`` m and a random seed (a photograph stays),
        the off-centre starts ``offset`` m in a ``width`` m corridor, scaled to the width;
        without it one ``width`` m corridor (the reference's experiment)."""
        if photograph is not None and photograph not in R.textures.PHOTOGRAPHS:
            raise ValueError(f"photograph must be one of {list(R.textures.PHOTOGRAPHS)} or None, got {photograph!r}")
        self.target, self.width, self.offset, self.centring_gain = target, width, offset, centring_gain
        self.photograph, self.photo_size = photograph, float(photo_size)
        self.randomise = check_flag("randomise", randomise)
        # the off-centre starts (offset / width = 0.3 of the width) clear the footprint from 0.4 m
        self.width_range = check_range_pair("width_range", width_range, 0.4, 2.0, unit=" m")
        self.period_range = check_range_pair("period_range", period_range, 0.01, 0.2, unit=" m")

    @property
    def n_default(self):
        return 1 + 3 * self.runs

    def worlds(self, key, n):
        """One corridor for all (with ``randomise``: drawn from ``key``, see ``__init__``);
        ``info``: each robot's condition (-1: calibration), speed (m/s) and the corridor's
        width (m)."""
        cond = np.array([-1] + [i % 3 for i in range(n - 1)])
        speed = np.array([0.12] + [CONDITIONS[list(CONDITIONS)[c]][1] for c in cond[1:]], np.float32)
        tex = None if self.photograph is None else R.textures.photograph(self.photograph, size=self.photo_size)
        width = self.width
        if self.randomise:
            rng = rng_from(key)
            width = float(rng.uniform(*self.width_range))
            period = float(np.exp(rng.uniform(*np.log(self.period_range))))
            seed = int(rng.integers(0, 2**31 - 1))
            tex = tex or R.textures.noise(period, seed=seed)
        return Worlds(R.stack([world(width, texture=tex)] * n),
                      Bundle(condition=to_device(cond, np.int32), speed=to_device(speed, np.float32),
                             width=to_device(np.full(n, width, np.float32))))

    def robot(self):
        robot = rb.corridor_robot(noise=True)
        p = robot.default_params()
        # photographs (most of their contrast at fine scales, RMS 0.035 on the ring) need a
        # finer ring filter under image noise: measured (gravel, 24 noisy runs, seed 0): blur
        # 1.5 (the default) 5 collisions and Distance2 SD 2.8 % started centred; 1.0: one
        # collision; 0.8: none, 0.06 % (brick, grass: none, 0.05 and 0.12 %)
        ring = p.ring.replace(image_noise=0.005, **({} if self.photograph is None else {"blur": 0.8}))
        # the rate term low-passed (0.5 s): the slower runs' 4.8 s damping amplified noise
        p = p.replace(ring=ring, body=p.body.replace(actuator_noise=0.05),
                      centring=p.centring.replace(gain=self.centring_gain, rate_filter=0.5))
        return robot, p

    def starts(self, key, n, worlds):
        """Off-centre starts: random sides and distances up to ``offset`` from the midline
        (in proportion to the corridor's width: ``offset`` in a ``width`` m corridor)."""
        rng = rng_from(key)
        cond = np.asarray(worlds.info.condition)
        offset = self.offset * (np.asarray(worlds.info.width, np.float64) / self.width if self.randomise else 1.0)
        y0 = np.array([0.0 if c < 0 else CONDITIONS[list(CONDITIONS)[c]][0] for c in cond]) * offset
        ys = y0 * rng.choice([-1.0, 1.0], n) * rng.uniform(0.3, 1.0, n)
        return np.stack([np.full(n, _corridor.START_X), ys, np.zeros(n)], 1)

    check_start = staticmethod(_corridor.check_in_corridor)

    def per_robot_params(self, params, worlds):
        """Each condition's speed; steering as a curvature law (the same lateral transient
        per metre at either speed); no noise for the calibration run."""
        n = worlds.info.speed.shape[0]
        per = per_robot(params, n)
        v = worlds.info.speed
        calib = worlds.info.condition < 0
        quiet = jnp.where(calib, 0.0, 1.0)
        return per.replace(cruise=per.cruise.replace(speed=v),
                           centring=per.centring.replace(gain=jnp.where(calib, 2.0, per.centring.gain * v / 0.12),
                                                         damping=per.centring.damping * 0.12 / v),
                           ring=per.ring.replace(image_noise=per.ring.image_noise * quiet),
                           body=per.body.replace(actuator_noise=per.body.actuator_noise * quiet))

    def _stops(self, signals):
        """Set values from the calibration run, and each trial's stop distances (m)."""
        tr = signals.travelled
        out = {}
        for m in ("distance1", "distance2"):
            o = signals[m]
            setv = jnp.interp(self.target, tr[0], o[0])
            out[m] = first_crossing(o[1:], tr[1:], setv)
        return out

    def table(self, signals) -> dict:
        """Table 1: per condition and odometer, min, max, mean, SD and SD % of the mean."""
        stops = {k: np.asarray(v) for k, v in self._stops(signals).items()}
        cond = np.asarray(signals.world.condition)[1:]
        rows = {}
        for c, name in enumerate(CONDITIONS):
            row = {}
            for m, d in stops.items():
                x = d[cond == c]
                mean = float(x.mean()) if x.size else float("nan")
                sd = float(x.std(ddof=1)) if x.size > 1 else 0.0
                row[m] = dict(min=float(x.min()) if x.size else float("nan"), max=float(x.max()) if x.size else float("nan"),
                              mean=mean, sd=sd, sd_pct=100 * sd / mean if mean else float("nan"))
            row["paper_sd_pct"] = PAPER_TABLE1[name]
            rows[name] = row
        return rows

    def _sd_pct(self, signals):
        stops = self._stops(signals)
        cond = signals.world.condition[1:]
        out = {}
        for c, name in enumerate(CONDITIONS):
            w = (cond == c).astype(jnp.float32)
            k = jnp.maximum(jnp.sum(w), 2.0)
            for m, d in stops.items():
                d = jnp.where(jnp.isfinite(d), d, 0.0)
                mean = jnp.sum(w * d) / k
                sd = jnp.sqrt(jnp.sum(w * (d - mean) ** 2) / (k - 1) + 1e-12)
                out[(name, m)] = 100 * sd / jnp.maximum(mean, 1e-6)
        return out

    def loss(self, signals):
        """The Distance2 odometer's spread (SD % of the mean) over every condition."""
        sd = self._sd_pct(signals)
        return sum(sd[(name, "distance2")] for name in CONDITIONS) / len(CONDITIONS)

    def figure(self, result):
        """Table 1: the odometers' stop distances per condition."""
        from . import _figures

        return _figures.table(format_table1(self.table(result.signals)), title="Visual odometry (Table 1)")

    def metrics(self, signals):
        sd = self._sd_pct(signals)
        out = {f"{_key(name)}_{m}_sd_pct": v for (name, m), v in sd.items()}
        out["off_centre_sd2_over_sd1"] = sd[("started off-centre", "distance2")] / sd[("started off-centre", "distance1")]
        out["slower_sd2_over_sd1"] = sd[("off-centre, slower", "distance2")] / sd[("off-centre, slower", "distance1")]
        return out


def format_table1(rows: dict) -> str:
    lines = [f"{'runs':22s} {'measure':10s} {'min':>7s} {'max':>7s} {'mean':>7s} {'SD':>7s} {'SD %':>6s} {'paper SD %':>10s}"]
    for name, r in rows.items():
        for m in ("distance1", "distance2"):
            s = r[m]
            lines.append(f"{name:22s} {m:10s} {s['min']:7.3f} {s['max']:7.3f} {s['mean']:7.3f} {s['sd']:7.4f} "
                         f"{s['sd_pct']:6.2f} {r['paper_sd_pct'][m]:10.3f}")
    return "\n".join(lines)
