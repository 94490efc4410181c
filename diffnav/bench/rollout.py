"""Closed-loop throughput: robot-steps per second of the centring task, against NumPy.

Run: ``diffnav bench rollout`` (``--json``, ``--quick``). Each step renders the 250-unit
ring, filters it, measures the lateral image speeds by I2A, runs the controllers and the
dynamics. ``diffnav.robot.rollout`` (jit + vmap + scan) is timed with 1, 64 and 1024
robots, with its compile time; the baseline is a plain NumPy loop of the same step
(vectorised over the ring's rays, looping over robots and steps) in the same run. Also
the gradient of a tuning loss with respect to the centring gain through 64 rollouts: its
compile time and its cost in units of the forward rollouts' time. And the scaling of a
task's rollouts (``tasks.base.rollouts``) with the CPU split into 1, 2 and 4 JAX devices.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np


def _numpy_step_factory(scene, n_units=250, dt=0.1, blur=1.5, gain=2.0, damping=3.0, iterations=4):
    """A NumPy version of one step of ``diffnav.robot.corridor_robot()`` for a corridor of two
    textured walls."""
    from rendering import textures as tx

    kvec, amp, ph = (np.asarray(a, np.float64) for a in tx.fourier_table(scene.textures, scene.capacity.components))
    mean, contrast = np.asarray(scene.textures.mean), np.asarray(scene.textures.contrast)
    p0, p1 = np.asarray(scene.walls.p0), np.asarray(scene.walls.p1)
    tex_ids = np.asarray(scene.walls.tex)
    az = 2 * np.pi * np.arange(n_units) / n_units
    r = int(math.ceil(3 * blur))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / blur) ** 2)
    k /= k.sum()
    d = np.angle(np.exp(1j * (az[None] - np.array([np.pi / 2, -np.pi / 2])[:, None])))
    windows = (np.abs(d) <= math.radians(15)).astype(np.float64)
    sin2 = float((windows[0] * np.sin(az) ** 2).sum() / windows[0].sum())
    freqs = np.fft.rfftfreq(n_units)

    def shift(f, s):
        return np.fft.irfft(np.fft.rfft(f) * np.exp(-2j * np.pi * freqs * s), n=n_units)

    def render(pose):
        phi = pose[2] + az
        dx, dy = np.cos(phi), np.sin(phi)
        best = np.full(n_units, np.inf)
        out = np.full(n_units, 0.5)
        for w in range(2):
            e = p1[w] - p0[w]
            wx, wy = p0[w] - pose[:2]
            den = dx * e[1] - dy * e[0]
            with np.errstate(divide="ignore", invalid="ignore"):
                rho = (wx * e[1] - wy * e[0]) / den
                s = (wx * dy - wy * dx) / den
            ok = (np.abs(den) > 1e-9) & (rho > 1e-4) & (s >= 0) & (s <= 1) & (rho < best)
            t = tex_ids[w]
            u = np.where(ok, s, 0.0) * np.linalg.norm(e)
            val = mean[t] + contrast[t] * np.sum(amp[t][None] * np.cos(2 * np.pi * (kvec[t][None, :, 0] * u[:, None]
                                                                                     + kvec[t][None, :, 1] * 0.15) + ph[t][None]), 1)
            best = np.where(ok, rho, best)
            out = np.where(ok, val, out)
        return np.convolve(np.concatenate([out[-r:], out, out[:r]]), k, mode="valid")

    def i2a(f0, f, w):
        s = 0.0
        for _ in range(iterations):
            ref = shift(f0, s)
            dd = shift(ref, 1.0) - shift(ref, -1.0)
            den = np.sum(w * dd * dd)
            s += 2 * np.sum(w * (f - ref) * dd) / den if den > 1e-12 else 0.0
        return s

    def step(state):
        pose, v, turn, prev, imb_prev, t = state
        ring = render(pose)
        prev = shift(prev, -turn * dt / (2 * np.pi / n_units))
        unit = 2 * np.pi / n_units
        wl = i2a(prev, ring, windows[0]) * unit / dt / sin2
        wr = -i2a(prev, ring, windows[1]) * unit / dt / sin2
        imb = (wl - wr) / (wl + wr) if abs(wl + wr) > 1e-6 else 0.0
        cmd = np.clip(-gain * (imb + damping * (imb - imb_prev) / dt), -1.5, 1.5)
        a = dt / (0.2 + dt)
        v = v + a * (0.12 - v)
        turn = turn + a * (cmd - turn)
        pose = np.array([pose[0] + v * np.cos(pose[2]) * dt, pose[1] + v * np.sin(pose[2]) * dt, pose[2] + turn * dt])
        return (pose, v, turn, ring, imb, t + dt)

    def reset(pose):
        return (np.asarray(pose, np.float64), 0.12, 0.0, render(np.asarray(pose, np.float64)), 0.0, 0.0)

    return reset, step


def run(quick: bool = False, dynamics: str = "kinematic") -> dict:
    import jax
    import jax.numpy as jnp

    import rendering as R
    from diffnav import robot as rb

    scene = R.worlds.corridor(40.0, 0.6, left=R.textures.square_grating(0.05), right=R.textures.noise(0.03, seed=1),
                              floor=None, capacity=R.Capacity(walls=2, boxes=0, cylinders=0, planes=0, spheres=0, quads=0,
                                                              textures=2))
    horizon = 50
    robot = rb.corridor_robot(horizon=horizon)
    params = robot.default_params()
    # the scene and parameters are arguments, not constants: captured constants make XLA
    # constant-fold the renderer and compile many times slower
    fn = jax.jit(jax.vmap(lambda p, s, k, x: rb.rollout(robot, p, s, k, x)[0].pose, (None, None, 0, 0)))
    rows = []
    # NumPy baseline: a few robots, a few steps
    reset, step = _numpy_step_factory(scene)
    n_np, steps_np = 2, 20
    t0 = time.perf_counter()
    for i in range(n_np):
        s = reset([0.5, 0.05 * i, 0.0])
        for _ in range(steps_np):
            s = step(s)
    np_rate = n_np * steps_np / (time.perf_counter() - t0)
    for n in ((1, 64) if quick else (1, 64, 1024)):
        poses = jnp.stack([jnp.full(n, 0.5), jnp.linspace(-0.1, 0.1, n), jnp.zeros(n)], 1)
        keys = jax.random.split(jax.random.PRNGKey(0), n)
        t0 = time.perf_counter()
        lowered = fn.lower(params, scene, keys, poses)
        compiled = lowered.compile()
        compile_s = time.perf_counter() - t0
        jax.block_until_ready(compiled(params, scene, keys, poses))
        t0 = time.perf_counter()
        reps = 2 if n < 1024 else 1
        for _ in range(reps):
            jax.block_until_ready(compiled(params, scene, keys, poses))
        dt = (time.perf_counter() - t0) / reps
        rate = n * horizon / dt
        rows.append(dict(robots=n, robot_steps_per_s=rate, compile_s=compile_s, numpy_robot_steps_per_s=np_rate,
                         ratio_vs_numpy=rate / np_rate))
        print(f"robots={n:5d}  {rate:10.0f} robot-steps/s  compile {compile_s:5.2f} s  numpy {np_rate:8.0f} "
              f"robot-steps/s  ratio {rate / np_rate:7.1f}", file=sys.stderr, flush=True)
    # the gradient of a tuning loss (mean squared lateral offset) with respect to the
    # centring gain through 64 rollouts, against the forward rollouts of the same run
    n = 64
    poses = jnp.stack([jnp.full(n, 0.5), jnp.linspace(-0.1, 0.1, n), jnp.zeros(n)], 1)
    keys = jax.random.split(jax.random.PRNGKey(0), n)

    def loss(gain, s):
        p = params.replace(centring=params.centring.replace(gain=gain))
        pose = jax.vmap(lambda k, x: rb.rollout(robot, p, s, k, x)[0].pose)(keys, poses)
        return jnp.mean(pose[:, 1] ** 2)

    t0 = time.perf_counter()
    grad = jax.jit(jax.grad(loss)).lower(2.0, scene).compile()
    grad_compile_s = time.perf_counter() - t0
    jax.block_until_ready(grad(2.0, scene))
    t0 = time.perf_counter()
    for _ in range(2):
        jax.block_until_ready(grad(2.0, scene))
    grad_dt = (time.perf_counter() - t0) / 2
    fwd_rate = next(r["robot_steps_per_s"] for r in rows if r["robots"] == n)
    gradient = dict(robots=n, robot_steps_per_s=n * horizon / grad_dt, compile_s=grad_compile_s,
                    cost_vs_forward=fwd_rate * grad_dt / (n * horizon))
    print(f"gradient wrt the centring gain, robots={n}  {gradient['robot_steps_per_s']:10.0f} robot-steps/s  "
          f"compile {grad_compile_s:5.2f} s  {gradient['cost_vs_forward']:5.1f}x the forward rollout's time",
          file=sys.stderr, flush=True)
    scaling = _scaling((1, 2) if quick else (1, 2, 4), robots=64 if quick else 256)
    out = dict(rows=rows, horizon=horizon, gradient=gradient, scaling=scaling)
    if dynamics == "mjx":
        out["mjx"] = _mjx_rows(scene, params, fn, (1, 16) if quick else (1, 16, 64), horizon)
    return out


def _mjx_rows(scene, params, kinematic_fn, sizes, horizon):
    """The same rollouts with the MJX body, against the kinematic body's in this run."""
    import jax
    import jax.numpy as jnp

    from diffnav import robot as rb
    from diffnav.robot.mjx_body import MJXDrive
    from tasks.base import _with_mjx

    robot, p = _with_mjx(rb.corridor_robot(horizon=horizon), params)
    fn = jax.jit(jax.vmap(lambda p, s, k, x: rb.rollout(robot, p, s, k, x)[0].pose, (None, None, 0, 0)))
    rows = []
    for n in sizes:
        poses = jnp.stack([jnp.full(n, 0.5), jnp.linspace(-0.1, 0.1, n), jnp.zeros(n)], 1)
        keys = jax.random.split(jax.random.PRNGKey(0), n)
        rates = []
        for f, q in ((fn, p), (kinematic_fn, params)):
            t0 = time.perf_counter()
            c = f.lower(q, scene, keys, poses).compile()
            comp = time.perf_counter() - t0
            jax.block_until_ready(c(q, scene, keys, poses))
            t0 = time.perf_counter()
            jax.block_until_ready(c(q, scene, keys, poses))
            rates.append((n * horizon / (time.perf_counter() - t0), comp))
        (mjx_rate, mjx_comp), (kin_rate, _) = rates
        rows.append(dict(robots=n, mjx_robot_steps_per_s=mjx_rate, kinematic_robot_steps_per_s=kin_rate,
                         cost_vs_kinematic=kin_rate / mjx_rate, mjx_compile_s=mjx_comp,
                         substeps=MJXDrive().substeps))
        print(f"MJX body, robots={n:4d}  {mjx_rate:9.0f} robot-steps/s  compile {mjx_comp:5.1f} s  kinematic "
              f"{kin_rate:9.0f}: MJX costs {kin_rate / mjx_rate:6.1f}x", file=sys.stderr, flush=True)
    return rows


_SCALING = r"""
import sys, time, jax
jax.config.update("jax_num_cpu_devices", int(sys.argv[1]))
import jax.numpy as jnp, tasks
from diffnav.robot import params as P
from tasks.base import rollouts
n = int(sys.argv[2])
t = tasks.get("centring", randomise=True)
setup, p = t.setup(horizon=50)
w, s = t.batch(jax.random.PRNGKey(0), n, setup)
keys = jax.random.split(jax.random.PRNGKey(1), n)
f = jax.jit(lambda p, sc, k, x: rollouts(setup, p, sc, k, x).pose)
args = (P.as_arrays(p), w.scenes, keys, jnp.asarray(s))
t0 = time.perf_counter(); c = f.lower(*args).compile(); comp = time.perf_counter() - t0
jax.block_until_ready(c(*args))
t0 = time.perf_counter()
for _ in range(2):
    jax.block_until_ready(c(*args))
print(len(jax.devices()), n * 50 * 2 / (time.perf_counter() - t0), comp)
"""


def _scaling(devices, *, robots):
    """Robot-steps/s of the centring task's rollouts (``tasks.base.rollouts``: the robots
    split over the devices) with the CPU split into 1, 2, 4 JAX devices, each in a fresh
    process (JAX reads the device count once)."""
    import os
    import subprocess

    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    rows = []
    for d in devices:
        out = subprocess.run([sys.executable, "-c", _SCALING, str(d), str(robots)], capture_output=True, text=True,
                             cwd=root, check=True)
        got, rate, comp = out.stdout.split()
        rows.append(dict(devices=int(got), robots=robots, robot_steps_per_s=float(rate), compile_s=float(comp)))
        base = rows[0]["robot_steps_per_s"]
        print(f"devices={int(got)}  robots={robots}  {float(rate):10.0f} robot-steps/s  {float(rate) / base:4.2f}x one "
              f"device  compile {float(comp):5.2f} s", file=sys.stderr, flush=True)
    return rows


def main(argv=None) -> int:
    from ._cli import bench_main

    return bench_main("rollout", __doc__, run, argv,
                      options={"--dynamics": dict(choices=["kinematic", "mjx"], default="kinematic",
                                                  help="mjx: also the MJX body's rollouts against the kinematic "
                                                       "body's, in the same run")})


if __name__ == "__main__":
    sys.exit(main())
