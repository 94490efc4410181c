"""Property-based checks (hypothesis) over random worlds, poses, cameras and parameters:
every rendered value and every gradient is finite, wherever the camera stands (inside
objects, against walls, above the tallest object, under the floor's level) and with every
camera parameter drawn anywhere in its declared range. Under -m slow: compiling the
render's gradient for the strategies' capacity takes 20-40 s (CI's default run is kept
under ten minutes)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import rendering as R
from rendering import textures as tx

CAP = R.Capacity(walls=4, boxes=4, cylinders=4, planes=1, spheres=1, quads=0, textures=12)


@functools.lru_cache(maxsize=64)
def _world(kind: str, seed: int) -> R.Scene:
    """A random world of one capacity (so that one compiled function serves them all)."""
    rng = np.random.default_rng(seed)
    if kind == "room":
        return R.worlds.textured_room((float(rng.uniform(1.0, 5.0)), float(rng.uniform(1.0, 5.0))), n_objects=4,
                                      seed=seed, capacity=CAP)
    b = R.SceneBuilder(CAP)
    texture = [tx.noise(float(rng.uniform(0.005, 0.2)), seed=seed), tx.square_grating(float(rng.uniform(0.005, 0.2))),
               tx.checkerboard(float(rng.uniform(0.01, 0.3))), tx.constant(float(rng.uniform(0, 1)))]
    pick = lambda: texture[int(rng.integers(len(texture)))]  # noqa: E731
    w = float(rng.uniform(0.1, 2.0))
    z = lambda: (float(rng.uniform(0.0, 0.3)), float(rng.uniform(0.35, 1.0)))  # noqa: E731  (floating or standing)
    b.add_wall((-1.0, w / 2), (5.0, w / 2), z=(0.0, float(rng.uniform(0.05, 1.0))), texture=pick())
    b.add_wall((-1.0, -w / 2), (5.0, -w / 2), z=(0.0, float(rng.uniform(0.05, 1.0))), texture=pick())
    b.add_box((float(rng.uniform(0, 4)), float(rng.uniform(-1, 1))), tuple(float(h) for h in rng.uniform(0.02, 0.5, 2)),
              yaw=float(rng.uniform(-3, 3)), z=z(), texture=pick())
    b.add_cylinder((float(rng.uniform(0, 4)), float(rng.uniform(-1, 1))), float(rng.uniform(0.01, 0.3)),
                   z=z(), texture=pick())
    b.add_sphere((float(rng.uniform(0, 4)), float(rng.uniform(-1, 1)), float(rng.uniform(0.0, 0.5))),
                 float(rng.uniform(0.02, 0.3)), texture=pick())
    b.add_plane(0.0, texture=pick())
    return b.build()


def _finite(tree) -> bool:
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree_util.tree_leaves(tree))


@jax.jit
def _ring(scene, pose, cam, t):
    """Sum of the ring's intensity and depth and their gradients by pose and camera values."""
    def f(pose, cam):
        ring = R.Ring(n_units=48, acceptance=cam[0], elevation_band=cam[1], height=cam[2])
        out = R.render(scene, ring, pose, t)
        return jnp.sum(jnp.sin(3 * out.intensity)) + jnp.sum(jnp.minimum(out.depth, 10.0)), out

    (v, out), g = jax.value_and_grad(f, argnums=(0, 1), has_aux=True)(pose, cam)
    return v, out, g


@jax.jit
def _pinhole(scene, pose, cam, t):
    def f(pose, cam):
        pin = R.Pinhole(width=12, height=9, fov=cam[0], mount_height=cam[1], blur=cam[2])
        out = R.render(scene, pin, pose, t)
        return jnp.sum(jnp.sin(3 * out.intensity)) + jnp.sum(jnp.minimum(out.depth, 10.0)), out

    (v, out), g = jax.value_and_grad(f, argnums=(0, 1), has_aux=True)(pose, cam)
    return v, out, g


worlds = st.tuples(st.sampled_from(["room", "corridor"]), st.integers(0, 40))
poses = st.tuples(st.floats(-1.5, 5.5), st.floats(-2.5, 2.5), st.floats(-7.0, 7.0))
times = st.floats(0.0, 100.0)


@pytest.mark.slow
@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(world=worlds, pose=poses, t=times,
       acceptance=st.floats(1e-3, 0.5), band=st.floats(1e-3, 0.5), height=st.floats(0.0, 1.5))
def test_ring_values_and_gradients_are_finite_anywhere(world, pose, t, acceptance, band, height):
    scene = _world(*world)
    v, out, g = _ring(scene, jnp.asarray(pose, jnp.float32), jnp.asarray([acceptance, band, height], jnp.float32), t)
    assert _finite((v, out.intensity, out.depth, g)), (world, pose, acceptance, band, height)
    assert bool(jnp.all((out.depth > 0) & (out.depth <= R.MAX_RANGE)))
    # within [0, 1] but for the Gibbs overshoot of truncated square waves (at most 9 % of the contrast)
    assert bool(jnp.all((out.intensity >= -0.1) & (out.intensity <= 1.1)))


@pytest.mark.slow
@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(world=worlds, pose=poses, t=times,
       fov=st.floats(0.05, 3.0), mount=st.floats(0.0, 1.5), blur=st.floats(0.05, 3.0))
def test_pinhole_values_and_gradients_are_finite_anywhere(world, pose, t, fov, mount, blur):
    scene = _world(*world)
    v, out, g = _pinhole(scene, jnp.asarray(pose, jnp.float32), jnp.asarray([fov, mount, blur], jnp.float32), t)
    assert _finite((v, out.intensity, out.depth, g)), (world, pose, fov, mount, blur)
    assert bool(jnp.all((out.depth > 0) & (out.depth <= R.MAX_RANGE)))


@pytest.mark.slow
def test_the_property_checks_compile_once():
    """Every world of the strategy shares one capacity: the checks above compile once."""
    before = _ring._cache_size()
    for seed in range(3):
        for kind in ("room", "corridor"):
            _ring(_world(kind, seed), jnp.zeros(3), jnp.asarray([0.03, 0.02, 0.15]), 0.0)
    assert _ring._cache_size() - before <= 1
