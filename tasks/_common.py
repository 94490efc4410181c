"""Helpers shared by the task modules: batched rollouts and summary statistics."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from diffnav import sim


@functools.lru_cache(maxsize=32)
def _batched(env: sim.Env, scene_batched: bool):
    f = lambda p, s, k, x: sim.rollout(env, p, s, k, x)  # noqa: E731
    return jax.jit(jax.vmap(f, (None, 0 if scene_batched else None, 0, 0)))


def run(env: sim.Env, params: sim.Params, scene, poses, *, seed: int = 0, scene_batched: bool = False):
    """Roll out one robot per row of ``poses`` (n, 3); ``scene`` may be stacked (n, ...)."""
    params.check()
    poses = np.asarray(poses, np.float32)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise ValueError(f"poses must have shape (n, 3), got {poses.shape}")
    for p in poses if not scene_batched else []:
        sim.check_start(scene, p, clearance=env.config.robot_radius)
    keys = jax.random.split(jax.random.PRNGKey(seed), len(poses))
    return _batched(env, scene_batched)(params, scene, keys, jnp.asarray(poses))


def stats(x) -> dict:
    x = np.asarray(x, np.float64)
    m = float(x.mean())
    sd = float(x.std(ddof=1)) if x.size > 1 else 0.0
    return dict(min=float(x.min()), max=float(x.max()), mean=m, sd=sd, sd_pct=100 * sd / m if m else float("nan"))
