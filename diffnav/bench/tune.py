"""Gradient tuning against grid and random search, measured in the same run.

Run: ``diffnav bench tune`` (``--json``, ``--quick``). Four cases:

- ``cruise`` (centring with speed control, ``tasks.get("cruise")``): from a poor start
  (centring gain a tenth of the default, ring blur four times the default, speed set
  point halved), ``diffnav.tune`` tunes those three parameters; a grid search evaluates
  8 values of each (512 points) on the same validation worlds.
- ``egomotion`` (``tasks.get("egomotion", randomise=True)``: random rooms, poses and
  steps): the rings' blur, the software rotation step and the rings' separation (the
  translation reference step), from half the default blur, three times the default step
  and 0.3 times the default separation, against an 8 x 8 x 8 grid (80 iterations of 8
  robots). (With the blur and
  step alone the landscape has two basins and a grid of 64 costs 12 s: less than the
  tuning step's compilation.)
- ``many`` (the cruise task, 8 parameters at once: gains, set point, blur, reference
  step, texture gate, initial speed), where a grid is out of reach: tuning against random
  search given the same wall time, both in this run.
- ``chaotic`` (``tasks.get("obstacle", randomise=True)``, whose pathwise gradient
  scatters 60x its loss's trend): the centring gain and damping from 0.3 and 6 s by the
  smoothed gradient (``tune.Smoothed(0.1, 2)``) and by the pathwise one, 20 iterations
  of 8 robots each, and random search for the smoothed run's time (``smoothed_val_loss``,
  ``pathwise_val_loss``, ``random_val_loss`` and their times).

Each case reports ``start_val_loss``, ``tuned_val_loss``, ``grid_val_loss`` (or
``random_val_loss``), ``loss_ratio`` (tuned / grid), ``time_ratio`` (tuning / grid wall
time, compilation included on both sides) and the parameters found. ``gradient_check``:
the largest relative error of the tasks' gradients against central differences (1 %
steps, errors relative to max(|fd|, 1e-4)) over sweeps of each tuned parameter of both
tasks (``sweeps``, keyed ``task/parameter``; cruise 32 robots, egomotion 16; the
egomotion rotation step at 3 % steps, where 1 % differences are float32 scatter):
``max_relative_error`` for the gradient averaged over 8 points of the difference's
interval (``gradcheck.sweep(samples=8)``), ``max_point_error`` for the gradient at each
value alone.
"""

from __future__ import annotations

import sys
import time

import numpy as np


def _log(msg):
    print(msg, file=sys.stderr, flush=True)


def _grid(task, base, axes: dict, *, val_robots, seed):
    """The best of a grid over ``axes`` on the validation worlds (``diffnav.search``). (It
    runs the validation program the tuning run before it compiled, so its time leaves out
    that compilation, 2-4 s, which a grid search alone would pay: the time ratio errs
    against tuning.)"""
    from diffnav.search import search

    t0 = time.perf_counter()
    res = search(task, values=axes, params=base, val_robots=val_robots, seed=seed, progress=False)
    return res.best_val_loss, _found(res, axes), time.perf_counter() - t0, res.points


def _random(task, base, names, budget_s, *, val_robots, seed, bounds=None):
    """Random search (``diffnav.search``: log-uniform within each parameter's range, or
    uniform where a range includes 0) for ``budget_s`` seconds of wall time, compilation
    included."""
    from diffnav.search import search

    t0 = time.perf_counter()
    res = search(task, points=10**9, names=names, params=base, budget_s=budget_s, val_robots=val_robots, seed=seed,
                 bounds=bounds, progress=False)
    return res.best_val_loss, _found(res, names), time.perf_counter() - t0, res.points + 1  # and the start


def _found(res, names):
    from diffnav.robot import params as P

    flat = P.flatten(res.params)
    return {n: float(flat[n]) for n in names}


def _tune(task, base, names, *, iterations, robots, val_robots, lr, seed, val_every=None, gradient="auto"):
    from diffnav.robot import params as P
    from diffnav.tune import tune

    t0 = time.perf_counter()
    res = tune(task, names=names, params=base, iterations=iterations, robots=robots, val_robots=val_robots,
               learning_rate=lr, seed=seed, val_every=val_every or max(1, iterations // 10), progress=False,
               gradient=gradient)
    dt = time.perf_counter() - t0
    flat = P.flatten(res.params)
    return res, {n: float(flat[n]) for n in names}, dt


def _case_grid(name, task, base, axes, *, iterations, robots, val_robots, lr, seed, val_every=None):
    res, tuned, t_tune = _tune(task, base, tuple(axes), iterations=iterations, robots=robots, val_robots=val_robots,
                               lr=lr, seed=seed, val_every=val_every)
    _log(f"{name}: tuned {res.start_val_loss:.4g} -> {res.best_val_loss:.4g} in {t_tune:.1f} s  {tuned}")
    g_loss, g_best, t_grid, n_grid = _grid(task, base, axes, val_robots=val_robots, seed=seed)
    _log(f"{name}: grid of {n_grid}: {g_loss:.4g} in {t_grid:.1f} s  {g_best}")
    first = next(i for i, v in enumerate(res.history["val_loss"]) if v == v)  # noqa: PLR0124 (NaN between checks)
    fivefold = next((i + 1 for i, v in enumerate(res.history["val_loss"]) if v <= res.start_val_loss / 5), None)
    return dict(start_val_loss=res.start_val_loss, tuned_val_loss=res.best_val_loss, grid_val_loss=g_loss,
                loss_ratio=res.best_val_loss / g_loss, improvement=res.start_val_loss / res.best_val_loss,
                iterations=res.iterations, iterations_to_fivefold=fivefold, first_validation=first + 1,
                skipped=int(sum(res.history["skipped"])), rescaled=int(sum(res.history["rescaled"])), tune_s=t_tune, grid_s=t_grid, grid_points=n_grid,
                time_ratio=t_tune / t_grid, tuned=tuned, grid_best=g_best, robots=robots, val_robots=val_robots)


def _case_chaotic(*, quick, seed):
    """The obstacle task (random approaches), whose pathwise gradient scatters 60x its
    loss's trend: its gains from a poor start (0.3, 6 s) by the smoothed gradient
    (``Smoothed(0.1, 2)``) and the pathwise one, and random search for the smoothed run's
    time, all on the same validation worlds."""
    import tasks
    from diffnav.robot import params as P
    from diffnav.tune import Smoothed

    task = tasks.get("obstacle", randomise=True)
    _, p0 = task.setup()
    start = P.replace(P.as_arrays(p0), {"centring.gain": 0.3, "centring.damping": 6.0})
    names = task.tunable
    kw = dict(iterations=6 if quick else 20, robots=8, val_robots=16, lr=0.1, seed=seed, val_every=2)
    out = {"task": "obstacle", "names": list(names), "iterations": kw["iterations"]}
    for label, gradient in (("smoothed", Smoothed(0.1, 2)), ("pathwise", "auto")):
        res, tuned, t = _tune(task, start, names, gradient=gradient, **kw)
        out.update({f"{label}_val_loss": res.best_val_loss, f"{label}_s": t, label: tuned})
        out["start_val_loss"] = res.start_val_loss
        _log(f"chaotic ({label}): {res.start_val_loss:.4g} -> {res.best_val_loss:.4g} in {t:.1f} s  {tuned}")
    r_loss, r_best, t_rand, n_rand = _random(task, start, names, out["smoothed_s"], val_robots=16, seed=seed,
                                             bounds={"centring.gain": (0.2, 5.0), "centring.damping": (0.5, 10.0)})
    _log(f"chaotic: random search of {n_rand} in {t_rand:.1f} s: {r_loss:.4g}")
    out.update(random_val_loss=r_loss, random_s=t_rand, random_points=n_rand, random_best=r_best,
               smoothed_vs_pathwise=out["smoothed_val_loss"] / out["pathwise_val_loss"],
               smoothed_vs_random=out["smoothed_val_loss"] / r_loss)
    return out


def _gradient_check(cases, *, samples):
    """``cases``: (task name, task, params, {parameter: values}, robots, {parameter:
    relative step}); steps not given are 1 %. The sweeps of each, keyed ``task/parameter``."""
    from diffnav.gradcheck import sweep

    worst, rows = 0.0, {}
    for tname, task, base, values, robots, steps in cases:
        for nm, vals in values.items():
            step = steps.get(nm, 0.01)
            pts = sweep(task, nm, vals, robots=robots, seed=0, params=base, floor=1e-4, samples=samples, rel_step=step)
            rows[f"{tname}/{nm}"] = [dict(value=p.value, rel_step=step, gradient=p.gradient, point_gradient=p.point,
                                          fd=p.fd, error=p.error,
                                          point_error=abs(p.point - p.fd) / max(abs(p.fd), 1e-4))
                                     for p in pts]
            worst = max(worst, max(p.error for p in pts))
            _log(f"gradient check {tname} {nm}: worst relative error {max(p.error for p in pts):.3g}")
    return dict(max_relative_error=worst, max_point_error=max(r["point_error"] for v in rows.values() for r in v),
                robots={c[0]: c[4] for c in cases}, floor=1e-4, samples=samples, sweeps=rows)


def run(quick: bool = False) -> dict:
    import jax

    import tasks
    from diffnav.robot import params as P

    jax.config.update("jax_numpy_rank_promotion", "raise")
    seed = 0
    out = {}
    cruise = tasks.get("cruise")
    _, p0 = cruise.setup(quick=True)
    p0 = P.as_arrays(p0)
    d = P.flatten(p0)
    poor = P.replace(p0, {"centring.gain": d["centring.gain"] / 10, "ring.blur": d["ring.blur"] * 4,
                          "speed.setpoint": d["speed.setpoint"] / 2})
    k = 4 if quick else 8
    axes = {"centring.gain": np.geomspace(0.2, 6.4, k), "ring.blur": np.geomspace(0.5, 6.0, k),
            "speed.setpoint": np.geomspace(0.5, 2.0, k)}
    vr = 32 if quick else 256
    # 30 iterations, validated every 10: the validation loss (256 robots) was 0.0103, 0.0037,
    # 0.0061 after 10, 20, 30, and 0.0036 at best over 40 validated every 5 (1.6 s more);
    # the grid's best is 0.0094
    out["cruise"] = _case_grid("cruise", cruise, poor, axes, iterations=30, robots=8,
                               val_robots=vr, lr=0.2, seed=seed, val_every=10)

    ego = tasks.get("egomotion", randomise=True)
    _, e0 = ego.setup()
    e0 = P.as_arrays(e0)
    ed = P.flatten(e0)
    epoor = P.replace(e0, {"ring.blur": ed["ring.blur"] / 2, "egomotion.rotation_step": ed["egomotion.rotation_step"] * 3,
                           "ring.separation": ed["ring.separation"] * 0.3})
    eaxes = {"ring.blur": np.geomspace(0.3, 6.0, k), "egomotion.rotation_step": np.geomspace(0.005, 0.2, k),
             "ring.separation": np.geomspace(0.01, 0.1, k)}
    # 80 iterations: with soft-edged rings the landscape's best lies at a wider blur (3.6)
    # than with hard edges, and 40 iterations of 16 robots stopped on the way there
    # (measured with 32 validation robots: 1.27x the grid's loss after 40, 1.03x after 80).
    # 8 robots at a learning rate of 0.15: an iteration costs 0.19 s against 0.29 s with 16
    # (forward mode's three tangents all pass the ray caster: 12x the forward rollout), and
    # the best validation loss (256 robots) was 4.05e-4 against 4.16e-4 with 16 at 0.1
    out["egomotion"] = _case_grid("egomotion", ego, epoor, eaxes, iterations=20 if quick else 80,
                                  robots=8, val_robots=32 if quick else 256, lr=0.15, seed=seed)

    many = ("centring.gain", "centring.damping", "speed.setpoint", "speed.gain", "speed.initial", "ring.blur",
            "lateral.ref_step", "lateral.min_texture")
    mpoor = P.replace(poor, {"centring.damping": d["centring.damping"] / 3, "speed.gain": d["speed.gain"] / 3,
                             "lateral.ref_step": 0.5})
    res, tuned, t_tune = _tune(cruise, mpoor, many, iterations=30 if quick else 100, robots=8, val_robots=vr, lr=0.1,
                               seed=seed)
    _log(f"many: tuned {res.start_val_loss:.4g} -> {res.best_val_loss:.4g} in {t_tune:.1f} s")
    r_loss, r_best, t_rand, n_rand = _random(cruise, mpoor, many, t_tune, val_robots=vr, seed=seed)
    _log(f"many: random search of {n_rand} in {t_rand:.1f} s: {r_loss:.4g}")
    out["many"] = dict(parameters=list(many), start_val_loss=res.start_val_loss, tuned_val_loss=res.best_val_loss,
                       random_val_loss=r_loss, loss_ratio=res.best_val_loss / r_loss, random_points=n_rand,
                       tune_s=t_tune, random_s=t_rand, tuned=tuned, random_best=r_best)

    out["chaotic"] = _case_chaotic(quick=quick, seed=seed)

    sweeps = {"centring.gain": [0.2, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0], "ring.blur": [0.5, 1.0, 1.5, 3.0, 4.0],
              "speed.setpoint": [0.5, 0.75, 1.0, 1.5, 2.0]}
    if quick:
        sweeps = {n: v[::2] for n, v in sweeps.items()}
    esweeps = {"ring.separation": [0.015, 0.03, 0.05, 0.08], "ring.blur": [0.5, 1.0, 2.0, 4.0],
               "egomotion.rotation_step": [0.01, 0.03, 0.1]}
    if quick:
        esweeps = {n: v[::2] for n, v in esweeps.items()}
    # the rotation step's 1 % differences are float32 scatter: at 0.01 the loss (1e-3)
    # changes by 8e-8 over the interval; measured (16 robots, the gradient averaged over 8
    # points): 8.8 % off the 1 % difference, 0.9 % off the 3 % one, 1.6 % off the 5 % one,
    # the averaged gradient the same to 1e-4 over all three intervals. 2026-12-25, this
    # program (XLA's default level): 8.4 % off the 3 % difference (1.6 % at the tests'
    # level 0), 0.4 / 0.1 / 0.2 % off the 10 % ones at 0.01 / 0.03 / 0.1; a quadratic
    # through 41 losses over +-10 % at 0.01 left residuals of 5.5e-9, so a 3 % difference
    # (a change of 2.5e-7) is uncertain by about 3 %
    out["gradient_check"] = _gradient_check([("cruise", cruise, p0, sweeps, 32, {}),
                                             ("egomotion", ego, e0, esweeps, 16, {"egomotion.rotation_step": 0.1})],
                                            samples=2 if quick else 8)
    return out


def _summary(res: dict) -> str:
    lines = []
    for name in ("cruise", "egomotion"):
        c = res[name]
        lines.append(f"{name:10s} start {c['start_val_loss']:.4g}  tuned {c['tuned_val_loss']:.4g}  grid "
                     f"{c['grid_val_loss']:.4g} ({c['grid_points']} points)  loss ratio {c['loss_ratio']:.3f}  "
                     f"time ratio {c['time_ratio']:.3f}")
    m = res["many"]
    lines.append(f"{'many':10s} start {m['start_val_loss']:.4g}  tuned {m['tuned_val_loss']:.4g}  random "
                 f"{m['random_val_loss']:.4g} ({m['random_points']} points, same time)  ratio {m['loss_ratio']:.3f}")
    c = res["chaotic"]
    lines.append(f"{'chaotic':10s} {c['task']} start {c['start_val_loss']:.4g}  smoothed {c['smoothed_val_loss']:.4g} "
                 f"({c['smoothed_s']:.0f} s)  pathwise {c['pathwise_val_loss']:.4g} ({c['pathwise_s']:.0f} s)  random "
                 f"{c['random_val_loss']:.4g} ({c['random_points']} points, the smoothed run's time)")
    gc = res["gradient_check"]
    lines.append(f"gradient check: largest relative error {gc['max_relative_error']:.3g} (averaged over "
                 f"{gc['samples']} points of each 1 % interval; at the points alone {gc['max_point_error']:.3g})")
    return "\n".join(lines)


def main(argv=None) -> int:
    from ._cli import bench_main

    return bench_main("tune", __doc__, run, argv, summary=_summary)


if __name__ == "__main__":
    sys.exit(main())
