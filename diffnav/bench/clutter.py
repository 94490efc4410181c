"""Clutter-robot throughput: robot-steps per second of the Fig. 6 robot, against NumPy.

Run: ``diffnav bench clutter`` (``--json``, ``--quick``). Each step renders the 360-unit
ring among the field's cylinders, filters it, removes the rotation, measures 36 sectors'
image motion by iterated I2A, fuses inverse ranges, updates the 576-point map at segment
ends, scores 36 directions against the map, chooses by the soft arg-max and moves the
body. ``diffnav.robot.rollout`` (jit + vmap + scan) is timed with 64 robots (and 1, and
256 unless ``--quick``), with its compile time; the baseline is a plain NumPy loop of the
same step (vectorised over rays, sectors and map points, looping over robots and steps)
in the same run.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np


def _numpy_step_factory(scene, *, n_units=360, n_sectors=36, capacity=576, dt=0.1, blur=1.5, iterations=3,
                        goal=(4.0, 0.0)):
    """A NumPy version of one step of ``tasks.clutter.clutter_robot()`` (default
    parameters) among the scene's cylinders."""
    from rendering import textures as tx

    kvec, amp, ph = (np.asarray(a, np.float64) for a in tx.fourier_table(scene.textures, scene.capacity.components))
    mean, contrast = np.asarray(scene.textures.mean), np.asarray(scene.textures.contrast)
    cyl = scene.cylinders
    keep = np.asarray(cyl.mask)
    cen, rad, tex = np.asarray(cyl.center)[keep], np.asarray(cyl.radius)[keep], np.asarray(cyl.tex)[keep]
    az = 2 * np.pi * np.arange(n_units) / n_units
    r = int(math.ceil(3 * blur))
    kern = np.exp(-0.5 * (np.arange(-r, r + 1) / blur) ** 2)
    kern /= kern.sum()
    centres = 2 * np.pi * np.arange(n_sectors) / n_sectors
    off = np.angle(np.exp(1j * (az[None] - centres[:, None])))
    width = 2 * (2 * np.pi / n_sectors)
    win = np.where(np.abs(off) < width / 2, np.cos(np.pi * off / width) ** 2, 0.0)
    moment = win * off
    freqs = np.fft.rfftfreq(n_units)
    unit = 2 * np.pi / n_units
    dirs = 2 * np.pi * np.arange(36) / 36
    sig = lambda x: 1 / (1 + np.exp(-x))  # noqa: E731

    def shift(f, s):
        s = np.asarray(s, np.float64)[..., None]
        return np.fft.irfft(np.fft.rfft(f, axis=-1) * np.exp(-2j * np.pi * freqs * s), n=n_units, axis=-1)

    def render(pose):
        phi = pose[2] + az
        dx, dy = np.cos(phi), np.sin(phi)
        fx, fy = cen[:, 0:1] - pose[0], cen[:, 1:2] - pose[1]
        bb = dx[None] * fx + dy[None] * fy
        disc = bb * bb - (fx * fx + fy * fy - rad[:, None] ** 2)
        t = np.where(disc > 0, bb - np.sqrt(np.maximum(disc, 0.0)), np.inf)
        t = np.where(t > 1e-4, t, np.inf)
        k = np.argmin(t, 0)
        hit = np.isfinite(t[k, np.arange(n_units)])
        px, py = pose[0] + t[k, np.arange(n_units)] * dx, pose[1] + t[k, np.arange(n_units)] * dy
        u = rad[k] * np.arctan2(py - cen[k, 1], px - cen[k, 0])
        tt = tex[k]
        val = mean[tt] + contrast[tt] * np.sum(amp[tt] * np.cos(2 * np.pi * (kvec[tt, :, 0] * np.where(hit, u, 0)[:, None]
                                                                          + kvec[tt, :, 1] * 0.15) + ph[tt]), 1)
        out = np.where(hit, val, 0.5)
        return np.convolve(np.concatenate([out[-r:], out, out[:r]]), kern, mode="valid")

    def i2a(f0, f):
        s = np.zeros(n_sectors)
        for _ in range(iterations):
            ref = shift(np.broadcast_to(f0, (n_sectors, n_units)), s)
            dd = shift(ref, 1.0) - shift(ref, -1.0)
            den = np.sum(win * dd * dd, 1)
            s = s + np.where(den > 1e-12, 2 * np.sum(win * (f[None] - ref) * dd, 1) / np.where(den > 1e-12, den, 1), 0)
        return s, den

    def scores(xy, d, pts, conf, margin=0.11, look=0.8):
        u = np.stack([np.cos(d), np.sin(d)], -1)
        q = pts - xy
        along = u @ q.T
        across = u[:, :1] * q[None, :, 1] - u[:, 1:] * q[None, :, 0]
        s = sig((margin - np.abs(across)) / 0.03) * sig(along / 0.03) * sig((look - along) / 0.03)
        return 1 - np.exp(-(s @ conf))

    def step(state):
        pose, v, w, prev, num, den, pts, conf, nxt, dist, seg, head = state
        ring = render(pose)
        dist = dist + v * dt
        new = dist >= 0.2
        if new:
            dist, seg = 0.0, seg + 1
        s, energy = i2a(prev, shift(ring, w * dt / unit))
        gate = energy**2 / (energy**2 + 1e-10)
        wt = gate * np.exp(-((w / 0.5) ** 2))
        b = v * dt * np.sin(centres)
        keep = np.exp(-1 / 6.0)
        num, den = keep * num + wt * b * s * unit, keep * den + wt * b * b
        if new:
            rho = np.where(den > 1e-12, num / np.maximum(den, 1e-12), 0.0)
            rng = 1 / np.maximum(rho, 1 / 3.0)
            prec = den / (rng / 0.5) ** 4
            c = sig((rho - 1 / 3.0) * 30) * sig((rng - 0.07) / 0.01) * prec / (prec + 0.02**2)
            e = (0.5 * (np.roll(ring, -1) - np.roll(ring, 1))) ** 2
            bearing = centres + (moment @ e) / np.maximum(win @ e, 1e-12)
            a = pose[2] + bearing
            slots = (nxt + np.arange(n_sectors)) % capacity
            pts, conf = pts.copy(), conf.copy()
            pts[slots] = pose[:2] + rng[:, None] * np.stack([np.cos(a), np.sin(a)], -1)
            conf[slots] = c
            nxt = (nxt + n_sectors) % capacity
        g = np.asarray(goal) - pose[:2]
        gd = np.hypot(*g)
        pref = math.atan2(g[1], g[0]) + (1 if seg % 2 == 0 else -1) * 0.35 * math.tanh(gd / 0.8)
        cost = (1 - np.cos(dirs - pref)) + 4 * scores(pose[:2], dirs, pts, conf, look=min(0.8, gd)) + (1 - np.cos(dirs - head))
        best = int(np.argmin(cost))
        idx = (best + np.arange(-3, 4)) % 36
        ww = np.exp(-(cost[idx] - cost[idx].min()) / 0.05)
        new_head = dirs[best] + np.sum(ww * np.angle(np.exp(1j * (dirs[idx] - dirs[best])))) / ww.sum()
        if new:
            head = new_head
        scores(pose[:2], np.array([head]), pts, conf, look=min(0.8, gd))
        err = math.atan2(math.sin(head - pose[2]), math.cos(head - pose[2]))
        arrive = sig((gd - 0.1) / 0.02)
        vc = np.clip(0.15 * ((1 + math.cos(err)) / 2) ** 4 * arrive, 0, 0.3)
        wc = np.clip(3.0 * err * arrive, -1.5, 1.5)
        a = dt / (0.2 + dt)
        v, w = v + a * (vc - v), w + a * (wc - w)
        gap = np.min(np.hypot(cen[:, 0] - pose[0], cen[:, 1] - pose[1]) - rad) - 0.05
        if gap < 0:
            v = w = 0.0
        pose = np.array([pose[0] + v * math.cos(pose[2]) * dt, pose[1] + v * math.sin(pose[2]) * dt, pose[2] + w * dt])
        return (pose, v, w, ring, num, den, pts, conf, nxt, dist, seg, head)

    def reset(pose):
        pose = np.asarray(pose, np.float64)
        z = np.zeros(n_sectors)
        return (pose, 0.0, 0.0, render(pose), z, z, np.zeros((capacity, 2)), np.zeros(capacity), 0, 0.0, 0, 0.0)

    return reset, step


def run(quick: bool = False) -> dict:
    import jax
    import jax.numpy as jnp

    import tasks
    from diffnav import robot as rb
    from diffnav.robot import params as P
    from tasks.base import per_robot

    task = tasks.get("clutter")
    horizon = 50
    setup, params = task.setup(horizon=horizon)
    params = P.as_arrays(params)
    # the robot is static (a pytree without leaves); scenes and parameters are arguments
    fn = jax.jit(jax.vmap(lambda r, p, s, k, x: rb.rollout(r, p, s, k, x)[0].pose, (None, 0, 0, 0, 0)))
    worlds, _ = task.batch(jax.random.PRNGKey(0), 1, setup)
    scene0 = jax.tree_util.tree_map(lambda a: a[0], worlds.scenes)
    reset, step = _numpy_step_factory(scene0)
    n_np, steps_np = 2, 15
    t0 = time.perf_counter()
    for _ in range(n_np):
        s = reset([0.0, 0.0, 0.0])
        for _ in range(steps_np):
            s = step(s)
    np_rate = n_np * steps_np / (time.perf_counter() - t0)
    print(f"numpy: {np_rate:8.1f} robot-steps/s", file=sys.stderr, flush=True)
    rows = []
    for n in ((64,) if quick else (1, 64, 256)):
        scenes = jax.tree_util.tree_map(lambda a, n=n: jnp.broadcast_to(a, (n, *a.shape[1:])), worlds.scenes)
        p = per_robot(params, n)
        keys = jax.random.split(jax.random.PRNGKey(0), n)
        poses = jnp.zeros((n, 3))
        t0 = time.perf_counter()
        compiled = fn.lower(setup, p, scenes, keys, poses).compile()
        compile_s = time.perf_counter() - t0
        jax.block_until_ready(compiled(setup, p, scenes, keys, poses))
        t0 = time.perf_counter()
        reps = 2
        for _ in range(reps):
            jax.block_until_ready(compiled(setup, p, scenes, keys, poses))
        rate = n * horizon * reps / (time.perf_counter() - t0)
        rows.append(dict(robots=n, robot_steps_per_s=rate, compile_s=compile_s, numpy_robot_steps_per_s=np_rate,
                         ratio_vs_numpy=rate / np_rate))
        print(f"robots={n:5d}  {rate:10.0f} robot-steps/s  compile {compile_s:5.2f} s  numpy {np_rate:8.1f} "
              f"robot-steps/s  ratio {rate / np_rate:7.1f}", file=sys.stderr, flush=True)
    return {"rollout": rows, "horizon": horizon, "obstacles": int(np.asarray(worlds.info.obstacles)[0])}


def _summary(res: dict) -> str:
    return "\n".join(f"clutter robot, {r['robots']:4d} robots: {r['robot_steps_per_s']:9.0f} robot-steps/s, "
                     f"{r['ratio_vs_numpy']:.1f} x NumPy ({r['numpy_robot_steps_per_s']:.1f}), compile "
                     f"{r['compile_s']:.1f} s" for r in res["rollout"])


def main(argv=None) -> int:
    from ._cli import bench_main

    return bench_main("clutter", __doc__, run, argv, summary=_summary)


if __name__ == "__main__":
    sys.exit(main())
