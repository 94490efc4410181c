"""Soft edges (``Ring(soft_edges=True)``): a ring's image continuous in the camera's pose.

Measured before: crossing a cylinder's silhouette, a box's corner between faces, the
corner of two walls or a cylinder's texture seam, one sample of a ring jumped by up to
0.035 in intensity, and the egomotion task's gradient by the rings' separation was off
by up to 205 % (the loss was mostly jumps)."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rendering as R
from rendering import textures as tx

# 41 positions 0.5 mm apart sideways: every test here shares one compiled program a ring
YS = np.linspace(-0.01, 0.01, 41)


@functools.lru_cache(maxsize=None)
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


@functools.lru_cache(maxsize=None)
def _sweep(soft):
    """At each of ``YS`` (camera at (0, y) facing +x): the loss sum(sin(6 I)), its
    gradient by y, and the render (intensity, depth, ids)."""
    sc, ring = _scene(), _ring(soft)

    def loss(y):
        out = R.render(sc, ring, jnp.stack([0.0, y, 0.0]))
        return jnp.sum(jnp.sin(6.0 * out.intensity)), out

    # forward mode (the derivative by one number): compiles in 10 s against reverse mode's
    # 25 s for the soft-edged ring, the same gradient to 3e-4 (reverse mode through soft
    # edges: test_tasks' rollout gradients of egomotion and path integration, -m slow)
    def value_and_slope(y):
        (v, out), (g, _) = jax.jvp(loss, (y,), (jnp.ones_like(y),))
        return (v, out), g

    (v, out), g = jax.jit(jax.vmap(value_and_slope))(jnp.asarray(YS, jnp.float32))
    return np.asarray(v, np.float64), np.asarray(g, np.float64), jax.tree_util.tree_map(np.asarray, out)


def test_soft_edges_make_the_image_continuous_in_the_pose():
    """Moving 2 cm sideways in 0.5 mm steps: hard edges jump, soft ones change smoothly
    (the largest step of a unit is what its slope gives, not a jump)."""
    hard = np.abs(np.diff(_sweep(False)[2].intensity, axis=0))
    soft = np.abs(np.diff(_sweep(True)[2].intensity, axis=0))
    assert hard.max() > 0.02  # the scene has edges that cross rays over this path
    assert soft.max() < hard.max() / 4
    # the second difference: a jump stands out of a smooth profile
    d2 = lambda x: np.abs(np.diff(x, 2, axis=0)).max()  # noqa: E731
    assert d2(_sweep(True)[2].intensity) < d2(_sweep(False)[2].intensity) / 10


def test_soft_edges_gradient_matches_differences_across_edges():
    """The pathwise gradient integrated over the path (trapezoid) equals the loss's change
    along it within 2 % with soft edges; hard ones miss what the crossings change."""
    errs = {}
    for soft in (False, True):
        v, g, _ = _sweep(soft)
        change = v[-1] - v[0]
        integral = np.sum(0.5 * (g[1:] + g[:-1]) * np.diff(YS))  # trapezoid (numpy 1.26 has no np.trapezoid)
        errs[soft] = abs(integral - change) / abs(change)
    assert errs[True] < 0.02, errs
    assert errs[False] > 3 * errs[True], errs


def test_soft_edges_change_only_what_is_near_an_edge():
    hard, soft = _sweep(False)[2], _sweep(True)[2]
    np.testing.assert_array_equal(hard.depth, soft.depth)
    np.testing.assert_array_equal(hard.object_id, soft.object_id)
    d = np.abs(hard.intensity - soft.intensity)
    assert np.mean(d < 1e-5) > 0.5 and d.max() < 0.2


def test_soft_edges_work_batched_and_in_rigs():
    _, g, out = _sweep(True)
    assert np.all(np.isfinite(g)) and out.intensity.shape == (41, 120)
    # a rig's front ring (mounted 2 cm ahead) from 2 cm behind is the ring at y = 0 (YS[20])
    pair = jax.jit(lambda p: R.render(_scene(), R.ring_pair(0.04, _ring(True)), p).intensity)(jnp.array([-0.02, 0.0, 0.0]))
    assert pair.shape == (2, 120)
    np.testing.assert_allclose(np.asarray(pair[1]), out.intensity[20], atol=1e-5)


def test_soft_edges_must_be_a_bool():
    with pytest.raises(ValueError, match="soft_edges"):
        R.Ring(soft_edges=1)


def _step(x):
    """The largest change of a unit between neighbouring poses."""
    return np.abs(np.diff(x, axis=0)).max()


def _d2(x):
    """The largest second difference: a jump stands out of a smooth profile."""
    return np.abs(np.diff(x, 2, axis=0)).max()


def _turned(sc, x, y, yaw, soft):
    """A 250-unit ring at (x, y) turned by 0.04 rad about ``yaw`` in steps of 1e-3:
    intensities (41, 250)."""
    ring = R.Ring(n_units=250, acceptance=2 * (2 * math.pi / 250), soft_edges=soft)
    poses = jnp.stack([jnp.full(41, x), jnp.full(41, y), jnp.asarray(yaw + 2 * YS, jnp.float32)], -1)
    return np.asarray(jax.jit(lambda p: R.render_each(sc, ring, p).intensity)(poses))


@functools.lru_cache(maxsize=None)
def _beside_the_box(soft):
    """A ring 0.38 m from where a box meets the wall behind it (the obstacle task's
    corridor), turned across the corner."""
    sc = R.worlds.corridor_with_obstacle(6.0, 0.6, obstacle_x=2.5, obstacle_depth=0.2, obstacle_length=1.0,
                                         left=tx.noise(0.04, seed=2), obstacle=tx.noise(0.03, seed=9), floor=None)
    return _turned(sc, 3.10, -0.07, 0.41, soft)


def test_a_box_against_a_wall_is_continuous():
    """Where a box abuts a wall that runs on behind it (a concave corner) a ray hitting the
    wall beside the box sees the box's corner as an edge (it touches the wall's line), as
    a ray hitting the box does, so both sides blend. (Measured before, when only an edge
    nearer than the ray's hit counted: the largest step 0.126, the second difference
    0.13; one unit of the obstacle task jumped by 0.12 for a turn of 4e-5 rad; the same
    with the wall ending at the box: 0.0087 and 0.0013.) Hard edges jump here by 0.24."""
    hard, soft = _beside_the_box(False), _beside_the_box(True)
    assert _step(hard) > 0.1
    assert _step(soft) < 0.02 and _d2(soft) < _d2(hard) / 30


@functools.lru_cache(maxsize=None)
def _beside_a_wall_end(soft):
    """A wall ending against a box's face (a T), a ring 1.84 m away turned across the
    contact."""
    b = R.SceneBuilder(R.Capacity(walls=1, boxes=1, cylinders=0, planes=0, spheres=0, quads=0, textures=2))
    b.add_box((2.0, 0.0), (0.2, 0.5), z=(0.0, 1.0), texture=tx.noise(0.03, seed=4))
    b.add_wall((1.0, 0.1), (1.8, 0.1), z=(0.0, 1.0), texture=tx.noise(0.04, seed=2))
    return _turned(b.build(), 0.0, -0.3, math.atan2(0.4, 1.8), soft)


def test_a_wall_ending_at_a_box_is_continuous():
    """A ray hitting the box's face beside the wall's end sees the end as an edge (it
    touches the face's line). Measured with only a wall's line counting: the largest
    step 0.042 (hard edges 0.086), now 0.0028."""
    hard, soft = _beside_a_wall_end(False), _beside_a_wall_end(True)
    assert _step(hard) > 0.05
    assert _step(soft) < 0.01 and _d2(soft) < 0.005
