"""Soft edges (``Ring(soft_edges=True)``): a ring's image continuous in the camera's pose.

Measured before: crossing a cylinder's silhouette, a box's corner between faces, the
corner of two walls or a cylinder's texture seam, one sample of a ring jumped by up to
0.035 in intensity, and the egomotion task's gradient by the rings' separation was off
by 330 % (the loss was mostly jumps)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rendering as R
from rendering import textures as tx


def _scene():
    """Two walls meeting at a corner (different textures), a cylinder and a box."""
    b = R.SceneBuilder(R.Capacity(walls=2, boxes=1, cylinders=1, planes=0, spheres=0, quads=0, textures=4))
    b.add_wall((2.0, -2.0), (2.0, 0.0), z=(0.0, 1.0), texture=tx.noise(0.05, seed=1))
    b.add_wall((2.0, 0.0), (2.0, 2.0), z=(0.0, 1.0), texture=tx.noise(0.05, seed=2))
    b.add_cylinder((1.0, 0.35), 0.12, z=(0.0, 0.8), texture=tx.noise(0.03, seed=3))
    b.add_box((1.0, -0.5), (0.12, 0.08), yaw=0.6, z=(0.0, 0.8), texture=tx.noise(0.03, seed=4))
    return b.build()


def _ring(soft):
    return R.Ring(n_units=120, samples=4, acceptance=2 * (2 * math.pi / 120), soft_edges=soft)


def _profile(scene, ring, ys, yaw=0.0):
    f = jax.jit(jax.vmap(lambda y: R.render(scene, ring, jnp.stack([0.0, y, yaw])).intensity))
    return np.asarray(f(jnp.asarray(ys, jnp.float32)))


def test_soft_edges_make_the_image_continuous_in_the_pose():
    """Moving 4 mm sideways in 0.05 mm steps: hard edges jump, soft ones do not."""
    sc = _scene()
    ys = np.linspace(0.0, 0.004, 81)
    hard = np.abs(np.diff(_profile(sc, _ring(False), ys), axis=0)).max()
    soft = np.abs(np.diff(_profile(sc, _ring(True), ys), axis=0)).max()
    assert hard > 5e-3  # the scene has edges that cross rays over this path
    assert soft < 5e-4 and soft < hard / 20


def test_soft_edges_gradient_matches_differences_across_edges():
    """The mean pathwise gradient over an interval equals the difference across it
    (within 2 %) with soft edges, where hard ones miss what the crossings change."""
    sc = _scene()
    ys = np.linspace(-0.01, 0.01, 17)
    errs = {}
    for soft in (False, True):
        ring = _ring(soft)

        def loss(y):
            img = R.render(sc, ring, jnp.stack([0.0, y, 0.0])).intensity
            return jnp.sum(jnp.sin(6.0 * img))

        mids = jnp.asarray(0.5 * (ys[1:] + ys[:-1]), jnp.float32)
        g = np.asarray(jax.jit(jax.vmap(jax.grad(loss)))(mids), np.float64)
        v = np.asarray(jax.jit(jax.vmap(loss))(jnp.asarray(ys, jnp.float32)), np.float64)
        fd = (v[-1] - v[0]) / (ys[-1] - ys[0])
        errs[soft] = abs(g.mean() - fd) / abs(fd)
    assert errs[True] < 0.02
    assert errs[False] > 3 * errs[True]


def test_soft_edges_change_only_what_is_near_an_edge():
    sc = R.worlds.textured_room(n_objects=4, seed=1)
    pose = jnp.array([0.1, -0.2, 0.3])
    hard, soft = (R.render(sc, _ring(s), pose) for s in (False, True))
    np.testing.assert_array_equal(np.asarray(hard.depth), np.asarray(soft.depth))
    np.testing.assert_array_equal(np.asarray(hard.object_id), np.asarray(soft.object_id))
    d = np.abs(np.asarray(hard.intensity) - np.asarray(soft.intensity))
    assert np.mean(d < 1e-5) > 0.5 and d.max() < 0.2


def test_soft_edges_work_batched_and_under_grad():
    sc = _scene()
    ring = _ring(True)
    poses = jnp.array([[0.0, 0.0, 0.0], [0.1, 0.05, 0.3]])
    out = jax.vmap(lambda p: R.render(sc, ring, p).intensity)(poses)
    one = R.render(sc, ring, poses[1]).intensity
    np.testing.assert_allclose(np.asarray(out[1]), np.asarray(one), atol=1e-6)
    g = jax.grad(lambda p: jnp.sum(R.render(sc, ring, p).intensity))(poses[1])
    assert np.all(np.isfinite(np.asarray(g)))
    rig = R.ring_pair(0.04, ring)
    assert R.render(sc, rig, poses[0]).intensity.shape == (2, 120)


def test_soft_edges_must_be_a_bool():
    with pytest.raises(ValueError, match="soft_edges"):
        R.Ring(soft_edges=1)
