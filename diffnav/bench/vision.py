"""The paper's vision experiments (Figs. 1, 3 and 9) with 64 robots, against NumPy.

Run: ``diffnav bench vision`` (``--json``, ``--quick``). For each task, frames per second
(one frame: what the task computes for one robot) of the task's own jitted ``simulate``
over 64 worlds (32 with ``--quick``), its compile time, and a plain NumPy loop of the
same computation over a few of the same worlds (vectorised over pixels and patches,
looped over robots), in the same run:

- ``peering`` (Fig. 1): nine 128 x 96 pinhole images (the peer's reference, its two
  pre-peer views and its end; the virtual peering pair and its two pre-pair views; the
  true depth) and two range maps (``peering_range``: Gaussian prefilter, per-patch I2A
  of the horizontal motion at one level, 3 iterations, for the pre-peers at a ninth and
  a third of the baseline and the peer, each started from the last);
- ``locust`` (Section 2): three 128 x 96 images (the reference, the peer's end with the
  box still and with the box moved during the peer) and two two-level range maps;
- ``surface`` (Fig. 3): two 128 x 96 images of a textured plane and its range, slope and
  tilt (``surface_orientation``: global 3-parameter I2A, 2 levels, 5 iterations);
- ``path_integration`` (Fig. 9; robot-steps per second over its 40-step paths): two
  250-unit rings a step (4 rays a unit; the task's soft edges, and hard ones, which the
  NumPy loop makes), their low-pass, one egomotion step (FFT coarse motion, two
  interpolation iterations) and the path's integration.

The NumPy ray caster intersects the same quads, vertical boxes, walls and cylinders and shades them with
the same Fourier textures, attenuated by the pixel's footprint (its depth is checked
against the renderer's: ``numpy_depth_error``); the NumPy vision runs the same
algorithms (bilinear warps, the same windows, trust region and ridge).
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np


def _log(msg):
    print(msg, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------- NumPy
from ._numpy_vision import (_np_scene, _np_rays, _np_render, _np_blur, _np_bilinear, _np_pyramid, _np_median3x3, _np_peering_range, _np_surface, _np_ring, _np_shift_ring, _np_blur_ring, _np_egomotion, _path_numpy)  # noqa: F401 (the tests reach them here)


def _task_batch(name, robots):
    """``name``'s task, setup, parameters and ``robots`` worlds and starts (seed 0)."""
    import jax

    import tasks
    from diffnav.robot import params as P

    task = tasks.get(name)
    setup, params = task.setup()
    key = jax.random.PRNGKey(0)
    worlds, starts = task.batch(key, robots, setup)
    return task, setup, P.as_arrays(params), worlds, starts, key


def _time_simulate(task, setup, params, worlds, starts, key, repeats):
    """(compile-and-first-run seconds, best of ``repeats`` seconds) of ``task.simulate``."""
    import jax

    run = lambda: jax.block_until_ready(task.simulate(setup, params, worlds, starts, key))  # noqa: E731
    first = _timed(run)
    return first, min(_timed(run) for _ in range(repeats))


def _path_case(*, robots, numpy_robots):
    import dataclasses

    import jax
    import jax.numpy as jnp

    import rendering as R

    task, setup, params, worlds, starts, key = _task_batch("path_integration", robots)
    compile_s, best = _time_simulate(task, setup, params, worlds, starts, key, 2)
    # the same rings with hard edges: the computation the NumPy loop makes
    hard = setup.replace(parts=tuple(dataclasses.replace(q, soft_edges=False) if hasattr(q, "soft_edges") else q
                                     for q in setup.parts))
    best_hard = _time_simulate(task, hard, params, worlds, starts, key, 2)[1]
    T = setup.horizon
    scenes = [_np_scene(worlds.scenes, i) for i in range(numpy_robots)]
    infos = [jax.tree_util.tree_map(lambda a, i=i: np.asarray(a[i]), worlds.info) for i in range(numpy_robots)]
    t0 = time.perf_counter()
    for i, (sc, inf) in enumerate(zip(scenes, infos)):
        _path_numpy(*sc, task, inf, starts[i], params, T)
    t_np = (time.perf_counter() - t0) / (numpy_robots * T)
    s0 = jax.tree_util.tree_map(lambda a: a[0], worlds.scenes)
    d = np.asarray(R.render_depth(s0, R.Ring(n_units=250, height=0.15), jnp.asarray(starts[0], jnp.float32)).depth)
    np_depth = _np_ring(*scenes[0], np.asarray(starts[0], np.float64), samples=1)[1]  # outside the timing
    ok = np.isfinite(np_depth) & (d < R.MAX_RANGE)
    row = dict(robots=robots, steps=T, robot_steps_per_s=robots * T / best, compile_s=compile_s,
               numpy_robot_steps_per_s=1.0 / t_np, numpy_robots=numpy_robots,
               numpy_depth_error=float(np.median(np.abs(np_depth[ok] - d[ok]) / d[ok])),
               hard_edges_robot_steps_per_s=robots * T / best_hard)
    row["ratio_vs_numpy"] = row["robot_steps_per_s"] / row["numpy_robot_steps_per_s"]
    row["hard_edges_ratio_vs_numpy"] = row["hard_edges_robot_steps_per_s"] / row["numpy_robot_steps_per_s"]
    _log(f"path_integration: {row['robot_steps_per_s']:.0f} robot-steps/s with {robots} robots (compile "
         f"{compile_s:.1f} s; hard edges {row['hard_edges_robot_steps_per_s']:.0f}), NumPy (hard edges) "
         f"{row['numpy_robot_steps_per_s']:.1f}: {row['ratio_vs_numpy']:.1f}x (hard edges "
         f"{row['hard_edges_ratio_vs_numpy']:.1f}x); NumPy depth "
         f"vs renderer {row['numpy_depth_error']:.1e}")
    return row


# ---------------------------------------------------------------------------- cases
def _np_chain(setup, kw, b, view, f0, f1):
    """``tasks.peering._chain``: the setup's pre-peers, each started from the last."""
    if setup.prepeer <= 1:
        return _np_peering_range(f0, f1, **kw)
    k, motion, levels = setup.prepeer, None, setup.prepeer_levels or setup.levels
    for j in range(setup.prepeers, -1, -1):
        t = k ** -j
        est = _np_peering_range(f0, f1 if j == 0 else view(t), **{**kw, "baseline": b * t, "levels": levels},
                                initial=None if motion is None else motion * k)
        motion, levels = est[2], 1
    return est


def _peering_numpy(s, table, setup, b):
    rays, F = _np_rays(setup.width, setup.height, math.radians(setup.fov_deg))
    at = lambda y: _np_render(s, table, rays, F, (0.0, y, 0.0))[0]  # noqa: E731
    f0, depth = _np_render(s, table, rays, F, (0.0, 0.0, 0.0))
    kw = dict(baseline=b, focal=F, patch=setup.patch, iterations=setup.iterations, levels=setup.levels, blur=setup.blur,
              step=setup.step)
    peer = _np_chain(setup, kw, b, lambda t: at(t * b), f0, at(b))
    virt = _np_chain(setup, kw, b, lambda t: at((t - 0.5) * b), at(-b / 2), at(b / 2))
    return peer, virt, depth


def _surface_numpy(s, table, setup, b):
    rays, F = _np_rays(setup.width, setup.height, math.radians(setup.fov_deg))
    f0, depth = _np_render(s, table, rays, F, (0.0, 0.0, 0.0))
    f1, _ = _np_render(s, table, rays, F, (0.0, b, 0.0))
    return _np_surface(f0, f1, baseline=b, focal=F, iterations=setup.iterations, levels=setup.levels), depth


def _depth_error(scene, i, setup, np_depth):
    """Median relative difference of the NumPy caster's range from the renderer's."""
    import jax
    import jax.numpy as jnp

    import rendering as R

    s = jax.tree_util.tree_map(lambda a: a[i], scene)
    d = np.asarray(R.render_depth(s, setup.camera(), jnp.zeros(3)).depth)
    ok = np.isfinite(np_depth) & (d < R.MAX_RANGE)
    return float(np.median(np.abs(np_depth[ok] - d[ok]) / d[ok])) if ok.any() else float("nan")


def _locust_numpy(s, table, moved, setup, b):
    """``tasks.locust``: the box's range with the box still and moved during the peer."""
    rays, F = _np_rays(setup.width, setup.height, math.radians(setup.fov_deg))
    f0, depth = _np_render(s, table, rays, F, (0.0, 0.0, 0.0))
    still, _ = _np_render(s, table, rays, F, (0.0, b, 0.0))
    moving, _ = _np_render(moved, table, rays, F, (0.0, b, 0.0))
    kw = dict(baseline=b, focal=F, patch=setup.patch, iterations=setup.iterations, levels=setup.levels,
              blur=setup.blur, step=1.0)
    return _np_peering_range(f0, still, **kw), _np_peering_range(f0, moving, **kw), depth


def _locust_scenes(worlds, i, b):
    """World ``i`` and the same world with its box moved ``motion * b`` left, as NumPy."""
    import jax

    from tasks.locust import _moved

    s, table = _np_scene(worlds.scenes, i)
    moved = _moved(jax.tree_util.tree_map(lambda a: a[i], worlds.scenes), float(worlds.info.motion[i]) * b)
    return s, table, jax.tree_util.tree_map(np.asarray, moved)


def _case(name, numpy_fn, *, robots, numpy_robots, numpy_scenes=None):
    task, setup, params, worlds, starts, key = _task_batch(name, robots)
    compile_s, best = _time_simulate(task, setup, params, worlds, starts, key, 3)
    b = float(np.asarray(params.peering.baseline))
    prep = numpy_scenes or (lambda w, i, b: _np_scene(w.scenes, i))
    scenes = [prep(worlds, i, b) for i in range(numpy_robots)]  # NumPy arrays, before timing
    t0 = time.perf_counter()
    outs = [numpy_fn(*sc, setup, b) for sc in scenes]
    t_np = (time.perf_counter() - t0) / numpy_robots
    depth_err = _depth_error(worlds.scenes, 0, setup, outs[0][-1])
    row = dict(robots=robots, frames_per_s=robots / best, compile_s=compile_s, numpy_frames_per_s=1.0 / t_np,
               numpy_robots=numpy_robots, numpy_depth_error=depth_err)
    row["ratio_vs_numpy"] = row["frames_per_s"] / row["numpy_frames_per_s"]
    _log(f"{name}: {row['frames_per_s']:.1f} frames/s with {robots} robots (compile {compile_s:.1f} s), NumPy "
         f"{row['numpy_frames_per_s']:.2f} frames/s: {row['ratio_vs_numpy']:.0f}x; NumPy depth vs renderer "
         f"{depth_err:.1e}")
    return row


def _timed(fn):
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def run(quick: bool = False) -> dict:
    import jax

    jax.config.update("jax_numpy_rank_promotion", "raise")
    n, m = (32, 1) if quick else (64, 3)
    return {"peering": _case("peering", _peering_numpy, robots=n, numpy_robots=m),
            "locust": _case("locust", _locust_numpy, robots=n, numpy_robots=m, numpy_scenes=_locust_scenes),
            "surface": _case("surface", _surface_numpy, robots=n, numpy_robots=m),
            "path_integration": _path_case(robots=n, numpy_robots=m)}


def _summary(res: dict) -> str:
    out = []
    for k, r in res.items():
        unit = "frames" if "frames_per_s" in r else "robot-steps"
        rate, np_rate = r.get("frames_per_s", r.get("robot_steps_per_s")), r.get("numpy_frames_per_s",
                                                                                   r.get("numpy_robot_steps_per_s"))
        out.append(f"{k:16s} {rate:8.1f} {unit}/s ({r['robots']} robots; compile {r['compile_s']:.1f} s)  NumPy "
                   f"{np_rate:.2f}  ratio {r['ratio_vs_numpy']:.0f}x")
    return "\n".join(out)


def main(argv=None) -> int:
    from ._cli import bench_main

    return bench_main("vision", __doc__, run, argv, summary=_summary)


if __name__ == "__main__":
    sys.exit(main())
