"""Rendering throughput against ``mujoco.mj_multiRay`` on the same scenes and rays.

Run: ``diffnav bench render`` (or ``python -m diffnav.bench.render``), ``--json`` for JSON,
``--quick`` for a short run. Prints rays/s and frames/s of ``rendering.render`` (jit +
vmap over robots) for the 250-unit ring and a 64x48 pinhole with 1, 64 and 1024 robots
in fields of 0, 8 and 32 cylinders (capacity sized to each scene), the same for ``mj_multiRay`` (one call per robot,
the C loop over rays), and their ratio; also ``rendering.render_depth`` (depth and object id
only, mj_multiRay's outputs) and its ratio; for the largest batch also ``diffnav.sharded_map``
of ``render`` over 2 CPU devices (in a fresh process). Also: one robot's ring latency (the median
single call from Python, with JAX's default asynchronous dispatch and, in a fresh process,
with inline dispatch; and each of 256 renders in a compiled ``lax.scan``), compile time,
and the compiled program's temporary memory for 1024 robots.
"""

from __future__ import annotations

import math
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import rendering as R
from rendering import mjcf


def _scene(n_obstacles: int):
    # capacity sized to the scene, as a user would allocate it: n cylinders, the floor, one
    # texture each (a shared 32-obstacle capacity makes the 0- and 8-obstacle scenes cost as
    # much as the 32-obstacle one; unused kinds cost a search and a rebuild each)
    cap = R.Capacity(walls=0, boxes=0, cylinders=n_obstacles, planes=1, spheres=0, quads=0,
                     textures=n_obstacles + 1)
    return R.worlds.obstacle_field(n_obstacles, seed=1, extent=(-2.0, 2.0, -2.0, 2.0),
                                   clear=((0.0, 0.0, 0.6),), capacity=cap)


def _poses(n: int):
    rng = np.random.default_rng(0)
    return np.stack([rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n), rng.uniform(-math.pi, math.pi, n)], 1).astype(np.float32)


def _time(f, *args, repeat: int, min_time: float = 0.2):
    jax.block_until_ready(f(*args))
    best = float("inf")
    for _ in range(repeat):
        n, t0 = 0, time.perf_counter()
        while True:
            jax.block_until_ready(f(*args))
            n += 1
            if time.perf_counter() - t0 >= min_time:
                break
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def _mj_rays(camera, pose):
    g = camera.grid()
    phi = pose[2] + np.asarray(g.azimuth, np.float64)
    tau = np.asarray(g.tan_el, np.float64)
    d = np.stack([np.broadcast_to(np.cos(phi)[:, None], tau.shape),
                  np.broadcast_to(np.sin(phi)[:, None], tau.shape), tau], -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return np.ascontiguousarray(d.reshape(-1))


def _mj_time(model, data, camera, poses, height, min_time=0.2, repeat=5):
    """Seconds a frame of ``mj_multiRay``: the best of ``repeat`` windows of ``min_time``
    (as ``_time`` takes the best of its windows: both sides see the machine at its least
    disturbed; a single window varied by 2x between runs here)."""
    import mujoco

    rays = [_mj_rays(camera, p) for p in poses]
    n = len(rays[0]) // 3
    gid = np.zeros(n, np.int32)
    dist = np.zeros(n)
    best = float("inf")
    for _ in range(repeat):
        t0, frames = time.perf_counter(), 0
        while True:
            for p, r in zip(poses, rays):
                mujoco.mj_multiRay(model, data, np.array([p[0], p[1], height]), r, None, 1, -1, gid, dist, None, n, 1e3)
                frames += 1
            if time.perf_counter() - t0 >= min_time:
                break
        best = min(best, (time.perf_counter() - t0) / frames)
    return best


def run(quick: bool = False) -> dict:
    import mujoco

    robots = (1, 64) if quick else (1, 64, 1024)
    obstacles = (0, 8) if quick else (0, 8, 32)
    # cameras and times as device arrays, as a loop that renders every step holds them
    # (Python floats are copied to the device on every call: ~5 us each)
    cams = {"ring250": jax.device_put(R.Ring()), "pinhole64x48": jax.device_put(R.Pinhole(width=64, height=48))}
    rows = []
    fn = jax.jit(jax.vmap(R.render, (None, None, 0)))
    # depth and object id only: the same outputs as mj_multiRay (like for like)
    fd = jax.jit(jax.vmap(R.render_depth, (None, None, 0)))
    for n_obs in obstacles:
        scene = _scene(n_obs)
        model = mujoco.MjModel.from_xml_string(mjcf.dump(scene))
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        for cname, cam in cams.items():
            rays = int(np.prod(cam.image_shape))
            height = float(cam.height if isinstance(cam, R.Ring) else cam.mount_height)
            mj_frame = _mj_time(model, data, cam, _poses(16), height, repeat=1 if quick else 5)
            for n in robots:
                poses = jnp.asarray(_poses(n))
                t0 = time.perf_counter()
                jax.block_until_ready(fn(scene, cam, poses))
                compile_s = time.perf_counter() - t0
                dt = _time(fn, scene, cam, poses, repeat=3 if not quick else 1)
                dd = _time(fd, scene, cam, poses, repeat=3 if not quick else 1)
                mj = rays / mj_frame
                rows.append(dict(camera=cname, obstacles=n_obs, robots=n, rays_per_frame=rays,
                                 frame_s=dt, rays_per_s=n * rays / dt, frames_per_s=n / dt,
                                 mj_rays_per_s=mj, ratio=(n * rays / dt) / mj,
                                 depth_only_rays_per_s=n * rays / dd, depth_only_ratio=(n * rays / dd) / mj,
                                 first_call_s=compile_s))
                print(f"{cname:13s} obstacles={n_obs:2d} robots={n:4d}  {n * rays / dt / 1e6:8.2f} Mray/s "
                      f"{n / dt:10.0f} frame/s   mj_multiRay {mj / 1e6:6.2f} Mray/s   "
                      f"ratio {(n * rays / dt) / mj:7.2f}   depth only {n * rays / dd / 1e6:8.2f} Mray/s "
                      f"ratio {(n * rays / dd) / mj:7.2f}   first call {compile_s:5.2f} s",
                      file=sys.stderr, flush=True)
    # the largest batch again with the robots split over 2 CPU devices, each rendering its
    # share 16 robots at a time (diffnav.sharded_map): the batch's per-ray arrays then stay
    # in the cache (a fresh process: the device count is fixed when JAX starts)
    big = max(robots)
    sharded = _sharded_rates(obstacles, big, repeat=1 if quick else 3)
    for r in rows:
        if r["robots"] == big:
            r["sharded_rays_per_s"] = sharded[f"{r['camera']}:{r['obstacles']}"]
            r["sharded_ratio"] = r["sharded_rays_per_s"] / r["mj_rays_per_s"]
            print(f"{r['camera']:13s} obstacles={r['obstacles']:2d} robots={big:4d}  sharded over 2 CPU devices "
                  f"{r['sharded_rays_per_s'] / 1e6:8.2f} Mray/s   ratio {r['sharded_ratio']:7.2f}", file=sys.stderr, flush=True)
    # single-robot ring latency and compile time of one render
    scene = _scene(8)
    one = jax.jit(R.render)
    p = jnp.asarray(_poses(1)[0])
    ring, t = cams["ring250"], jnp.float32(0.0)
    t0 = time.perf_counter()
    jax.block_until_ready(one.lower(scene, ring, p, t).compile()(scene, ring, p, t))
    compile_s = time.perf_counter() - t0
    latency = _call_latency(one, (scene, ring, p, t), 300 if quick else 2000)
    # with inline dispatch (the computation runs on the calling thread: no hand-off to
    # XLA's worker thread); JAX reads the option once, so it is measured in a fresh process
    latency_inline = _inline_latency(300 if quick else 2000)
    # the same render one robot at a time inside a compiled loop (as in a rollout): the
    # standalone call above is mostly XLA's per-call and per-thunk overhead
    ps = jnp.asarray(_poses(256))
    w = jnp.arange(250.0)
    loop = jax.jit(lambda sc, c, q: jax.lax.scan(
        lambda acc, x: (acc + jnp.sum(R.render(sc, c, x).intensity * w), None), 0.0, q)[0])
    jax.block_until_ready(loop(scene, ring, ps))
    latency_loop = _time(loop, scene, ring, ps, repeat=3) / len(ps)
    mem = None
    if not quick:
        scene = _scene(32)
        lowered = fn.lower(scene, cams["pinhole64x48"], jnp.asarray(_poses(1024)))
        ma = lowered.compile().memory_analysis()
        if ma is not None:
            mem = int(ma.temp_size_in_bytes + ma.argument_size_in_bytes + ma.output_size_in_bytes)
    return dict(rows=rows, targets=_targets(rows, big), ring_latency_s=latency, ring_latency_inline_s=latency_inline,
                ring_latency_in_loop_s=latency_loop, compile_s=compile_s, pinhole1024_obs32_bytes=mem)


def _call_latency(f, args, n: int) -> float:
    """Median wall time (s) of ``n`` single calls from Python, each waited for."""
    jax.block_until_ready(f(*args))
    ts = []
    for _ in range(n + n // 5):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts[n // 5:]))


_INLINE = """
import jax
jax.config.update("jax_cpu_enable_async_dispatch", False)
import jax.numpy as jnp
import rendering as R
from diffnav.bench.render import _call_latency, _poses, _scene
f = jax.jit(R.render)
args = (_scene(8), jax.device_put(R.Ring()), jnp.asarray(_poses(1)[0]), jnp.float32(0.0))
print(_call_latency(f, args, {n}))
"""


_SHARDED = """
import jax, json, sys
jax.config.update("jax_num_cpu_devices", {devices})
import jax.numpy as jnp, numpy as np
import rendering as R
from diffnav import sharded_map
from diffnav.bench.render import _poses, _scene, _time
cams = {{"ring250": jax.device_put(R.Ring()), "pinhole64x48": jax.device_put(R.Pinhole(width=64, height=48))}}
f = jax.jit(sharded_map(lambda p, s, c: R.render(s, c, p), chunk={chunk}))
out = {{}}
for n_obs in {obstacles}:
    scene = _scene(n_obs)
    for name, cam in cams.items():
        poses = jnp.asarray(_poses({robots}))
        dt = _time(f, poses, scene, cam, repeat={repeat})
        out[name + ":" + str(n_obs)] = {robots} * int(np.prod(cam.image_shape)) / dt
        print(name, n_obs, out[name + ":" + str(n_obs)] / 1e6, file=sys.stderr, flush=True)
print(json.dumps(out))
"""


def _fresh_process(code: str) -> str:
    """The last line ``code`` prints, run in a fresh Python process from the project's root
    (for JAX settings read once at start: device count, dispatch)."""
    import os
    import subprocess

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root, check=True)
    return out.stdout.strip().splitlines()[-1]


def _sharded_rates(obstacles, robots: int, repeat: int, devices: int = 2, chunk: int = 16) -> dict:
    """Rays/s of ``diffnav.sharded_map(render)`` over ``robots`` in a fresh process with
    ``devices`` CPU devices, keyed ``"camera:obstacles"``."""
    import json

    return json.loads(_fresh_process(_SHARDED.format(devices=devices, chunk=chunk, obstacles=tuple(obstacles),
                                                     robots=robots, repeat=repeat)))


def _inline_latency(n: int) -> float:
    """``_call_latency`` of the single-robot ring in a process with inline CPU dispatch."""
    return float(_fresh_process(_INLINE.format(n=n)))


def _targets(rows, robots: int = 1024) -> dict:
    """The smallest ratios to ``mj_multiRay`` over the cameras and obstacle counts at
    ``robots`` robots: depth and object id (``render_depth``, ``mj_multiRay``'s own outputs:
    like for like), shaded images (``render``), and ``render`` under ``sharded_map``."""
    big = [r for r in rows if r["robots"] == robots]
    out = dict(robots=robots, depth_only=min(r["depth_only_ratio"] for r in big),
               shaded=min(r["ratio"] for r in big))
    if all("sharded_ratio" in r for r in big):
        out["shaded_sharded"] = min(r["sharded_ratio"] for r in big)
    return out


def _summary(res) -> str:
    t = res["targets"]
    out = [f"{t['robots']} robots, smallest ratio to mj_multiRay over cameras and obstacle counts: "
           f"depth and object id (like for like) {t['depth_only']:.1f}x, shaded images {t['shaded']:.1f}x"
           + (f" ({t['shaded_sharded']:.1f}x with sharded_map)" if "shaded_sharded" in t else ""),
           f"single-robot ring render (median of single calls): {res['ring_latency_s'] * 1e3:.3f} ms a call, "
           f"{res['ring_latency_inline_s'] * 1e3:.3f} ms with inline dispatch "
           f"(jax_cpu_enable_async_dispatch=False), "
           f"{res['ring_latency_in_loop_s'] * 1e3:.3f} ms each in a compiled loop; "
           f"compile of one render: {res['compile_s']:.2f} s"]
    if res["pinhole1024_obs32_bytes"] is not None:
        out.append(f"memory, 1024 robots x 64x48 pinhole, 32 obstacles: {res['pinhole1024_obs32_bytes'] / 2**20:.0f} MiB")
    return "\n".join(out)


def main(argv=None) -> int:
    from ._cli import bench_main

    return bench_main("render", __doc__, run, argv, summary=_summary)


if __name__ == "__main__":
    sys.exit(main())
