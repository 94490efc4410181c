"""Visual odometry (Section 5, Fig. 8, Table 1) and the bee tunnel test.

Distance1 integrates ``omega_L + omega_R``; Distance2 integrates ``4 / (1/omega_L +
1/omega_R)``, which does not depend on the lateral position. Runs started centred,
off-centre, and off-centre at a lower speed stop when the odometer reaches a set value
(calibrated as the reading after ``target`` metres on the midline); the distances
travelled are summarised as in Table 1.
"""

from __future__ import annotations

import numpy as np

import rendering as R
from diffnav import sim

from . import _common

NAME = "odometry"
PAPER_TABLE1 = {  # SD as % of mean
    "started centred": {"distance1": 2.375, "distance2": 0.717},
    "started off-centre": {"distance1": 4.185, "distance2": 0.489},
    "off-centre, slower": {"distance1": 4.334, "distance2": 2.893},
}
REFERENCE = {"bee_width_ratio_tolerance": 0.05, "stripes_max_fraction": 0.05}


def _stop_distance(odo, travelled, value):
    """Distance travelled when each run's odometer (rows of ``odo``) first reaches ``value``
    (one for all runs, or one per run; linear in between); ``inf`` if it never does."""
    out = []
    odo = np.asarray(odo)
    values = np.broadcast_to(np.asarray(value, np.float64), (len(odo),))
    for o, d, v in zip(odo, np.asarray(travelled), values):
        i = np.argmax(o >= v)
        if o[i] < v:
            out.append(np.inf)
        elif i == 0:
            out.append(float(d[0]))
        else:
            f = (v - o[i - 1]) / (o[i] - o[i - 1])
            out.append(float(d[i - 1] + f * (d[i] - d[i - 1])))
    return np.array(out)


def world(width=0.6, length=6.0, texture=None):
    t = texture or R.textures.noise(0.04, seed=4)
    return R.worlds.corridor(length, width, left=t, right=t)


def table1(*, n_runs: int = 8, target: float = 2.0, width: float = 0.6, offset: float = 0.18,
           horizon: int = 300, centring_gain: float = 0.7, seed: int = 0) -> dict:
    """The Table 1 protocol with image and actuator noise; returns stats beside the paper's.

    A gentle ``centring_gain`` lets off-centre robots take a good part of the run to reach
    the midline, as the paper's robot did, so that the lateral position matters.
    """
    scene = world(width)
    base = sim.Params(image_noise=0.005, actuator_noise=0.05, centring_gain=centring_gain)
    env = sim.Env(sim.Config(horizon=horizon))
    # calibration: noise-free run on the midline
    _, cal = _common.run(env, sim.Params(), scene, np.array([[0.3, 0.0, 0.0]]))
    set1 = float(np.interp(target, np.asarray(cal.travelled[0]), np.asarray(cal.distance1[0])))
    set2 = float(np.interp(target, np.asarray(cal.travelled[0]), np.asarray(cal.distance2[0])))
    rng = np.random.default_rng(seed)
    conditions = {
        "started centred": (0.0, 0.12),
        "started off-centre": (offset, 0.12),
        "off-centre, slower": (offset, 0.075),
    }
    rows = {}
    for name, (y0, speed) in conditions.items():
        # steering as a curvature law: the same lateral transient per metre at either speed
        params = sim.Params(image_noise=base.image_noise, actuator_noise=base.actuator_noise, cruise_speed=speed,
                            centring_gain=base.centring_gain * speed / 0.12,
                            centring_damping=base.centring_damping * 0.12 / speed)
        # off-centre starts: random sides and distances up to ``offset`` from the midline
        ys = y0 * rng.choice([-1.0, 1.0], n_runs) * rng.uniform(0.3, 1.0, n_runs)
        poses = np.stack([np.full(n_runs, 0.3), ys, np.zeros(n_runs)], 1)
        h = int(horizon * 0.12 / speed)
        e = sim.Env(sim.Config(horizon=h, noise=True))
        _, sig = _common.run(e, params, scene, poses, seed=seed + len(rows))
        d1 = _stop_distance(sig.distance1, sig.travelled, set1)
        d2 = _stop_distance(sig.distance2, sig.travelled, set2)
        rows[name] = {"distance1": _common.stats(d1), "distance2": _common.stats(d2),
                      "paper_sd_pct": PAPER_TABLE1[name]}
    return dict(rows=rows, set_values=(set1, set2), target=target)


def format_table1(res: dict) -> str:
    lines = [f"{'runs':22s} {'measure':10s} {'min':>7s} {'max':>7s} {'mean':>7s} {'SD':>7s} {'SD %':>6s} {'paper SD %':>10s}"]
    for name, r in res["rows"].items():
        for m in ("distance1", "distance2"):
            s = r[m]
            lines.append(f"{name:22s} {m:10s} {s['min']:7.3f} {s['max']:7.3f} {s['mean']:7.3f} {s['sd']:7.4f} "
                         f"{s['sd_pct']:6.2f} {r['paper_sd_pct'][m]:10.3f}")
    return "\n".join(lines)


def bee_tunnel(*, widths=(0.07, 0.14, 0.22), calibration_width: float = 0.14, target: float = 0.6,
               speed: float = 0.02, horizon: int = 900, seed: int = 0, texture_seeds=(6, 7, 8, 9)) -> dict:
    """Calibrate the Distance2 odometer in a 14 cm tunnel; robots stop in proportion to width.

    One robot per wall texture (noise of each seed in ``texture_seeds``, batched over
    stacked scenes), as bees are tested in groups: each robot's set value is its own
    reading after ``target`` metres in the calibration tunnel, and ``ratio`` is the mean
    over the robots of their stop distance in each tunnel over that in the calibration
    tunnel (``ratio_per_texture`` lists them: single textures scatter by several %).
    Also runs the 14 cm tunnel lined with axial stripes: the odometer gathers almost
    nothing and the robot does not stop.
    """
    env = sim.Env(sim.Config(horizon=horizon, robot_radius=0.01))
    params = sim.Params(cruise_speed=speed, max_speed=0.05)
    cap = R.Capacity(walls=2, boxes=0, cylinders=0, planes=1, spheres=0, quads=0, textures=3)
    n = len(texture_seeds)
    if n < 1:
        raise ValueError("texture_seeds must name at least one seed")
    starts = np.tile([[0.3, 0.0, 0.0]], (n, 1))

    def tunnels(w):
        return R.stack([R.worlds.corridor(4.0, w, left=R.textures.noise(0.02, seed=s),
                                          right=R.textures.noise(0.02, seed=s), capacity=cap)
                        for s in texture_seeds])

    run = lambda sc: _common.run(env, params, sc, starts, seed=seed, scene_batched=True)[1]  # noqa: E731
    cal = run(tunnels(calibration_width))
    cal_travelled, cal_d2 = np.asarray(cal.travelled), np.asarray(cal.distance2)
    setv = np.array([np.interp(target, cal_travelled[i], cal_d2[i]) for i in range(n)])
    stops = {}
    for w in widths:
        sig = cal if w == calibration_width else run(tunnels(w))
        d2, tr = np.asarray(sig.distance2), np.asarray(sig.travelled)
        stops[w] = _stop_distance(d2, tr, setv)
    stripe = R.textures.axial_stripes(0.02)
    stripes = R.worlds.corridor(4.0, calibration_width, left=stripe, right=stripe, capacity=cap)
    _, st = _common.run(env, params, stripes, np.array([[0.3, 0.0, 0.0]]), seed=seed)
    gathered = float(np.asarray(st.distance2[0, -1]))
    travelled = float(np.asarray(st.travelled[0, -1]))
    normal = float(np.mean([np.interp(travelled, cal_travelled[i], cal_d2[i]) for i in range(n)]))
    per = {w: stops[w] / stops[calibration_width] for w in widths}
    return dict(stop_distance={w: float(np.mean(stops[w])) for w in widths},
                ratio={w: float(np.mean(per[w])) for w in widths},
                ratio_per_texture={w: [float(x) for x in per[w]] for w in widths},
                width_ratio={w: w / calibration_width for w in widths},
                stripes_fraction=gathered / normal, stripes_stopped=bool(gathered >= float(np.min(setv))),
                stripes_travelled=travelled, set_value=float(np.mean(setv)), reference=REFERENCE)
