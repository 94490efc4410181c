"""Non-finite input: inside compiled code no error can be raised, so a non-finite image
gives a zero estimate with zero confidence (the flag), and a non-finite pose or command
stops the robot, flagged ``failed``, never NaN spreading through signals or gradients."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffnav as dn
import rendering as R
from diffnav import robot as rb

_rng = np.random.default_rng(0)
RING = dn.blur_ring(jnp.asarray(_rng.random(250), jnp.float32), 2.0)
IMG = dn.blur_image(jnp.asarray(_rng.random((32, 40)), jnp.float32), 1.5)
WIN = dn.ring_windows(250, (math.pi / 2, -math.pi / 2), 0.5, shape="box")

RINGS = {
    "i2a_ring": lambda a, b: dn.i2a_ring(a, b, iterations=3),
    "i2a_ring_local": lambda a, b: dn.i2a_ring_local(a, b, window=WIN),
    "gradient_ring": lambda a, b: dn.gradient_ring(a, b),
    "egomotion": lambda a, b: dn.egomotion.egomotion(a, dn.shift_ring(a, 1.0), b, separation=0.04),
}
IMAGES = {
    "i2a": lambda a, b: dn.i2a(a, b),
    "i2a_translation": lambda a, b: dn.i2a_translation(a, b),
    "flow_translation": lambda a, b: dn.flow_translation(a, b),
    "flow_field": lambda a, b: dn.flow_field(a, b),
    "gradient_flow": lambda a, b: dn.gradient_flow(a, b),
    "peering_range": lambda a, b: dn.peering_range(a, b, baseline=0.01, focal=50.0),
    "virtual_peering": lambda a, b: dn.virtual_peering(jnp.stack([b, a]), baseline=0.01, focal=50.0),
    "surface_orientation": lambda a, b: dn.surface_orientation(a, b, baseline=0.01, focal=50.0),
    "disparity": lambda a, b: dn.vision.disparity(a, b, max_disparity=2 if a.shape[1] < 8 else 8),
    "virtual_peering_census": lambda a, b: dn.virtual_peering(jnp.stack([a, b]), baseline=0.01, focal=50.0,
                                                             method="census", max_disparity=8),
}
CASES = [(n, f, RING) for n, f in RINGS.items()] + [(n, f, IMG) for n, f in IMAGES.items()]


def _finite(tree):
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(tree))


def _broken(img, bad):
    return jnp.roll(img, 1, axis=-1).reshape(-1).at[7].set(bad).reshape(img.shape)


@pytest.mark.parametrize(("name", "fn", "img"), CASES, ids=[c[0] for c in CASES])
def test_a_non_finite_pixel_gives_a_flagged_zero_estimate(name, fn, img):
    both = jax.jit(lambda a, b, c: (fn(a, b), fn(a, c)))
    good, out = both(img, jnp.roll(img, 1, axis=-1), _broken(img, float("nan")))
    assert _finite(good) and float(jnp.max(good.confidence)) > 0
    assert _finite(out), name
    assert float(jnp.max(jnp.abs(out.confidence))) == 0.0


@pytest.mark.slow  # a gradient's compilation for each of 14 methods
@pytest.mark.parametrize(("name", "fn", "img"), CASES, ids=[c[0] for c in CASES])
def test_an_infinite_pixel_too_and_no_nan_gradient(name, fn, img):
    out = jax.jit(fn)(img, _broken(img, float("inf")))
    assert _finite(out) and float(jnp.max(jnp.abs(out.confidence))) == 0.0
    broken = _broken(img, float("nan"))
    g = jax.jit(jax.grad(lambda a: sum(jnp.sum(x) for x in jax.tree.leaves(fn(a, broken)))))(img)
    assert _finite(g), name


def test_a_non_finite_start_or_command_stops_the_robot_flagged():
    scene = R.worlds.corridor(8.0, 0.6, capacity=R.Capacity.only(walls=2, planes=1))
    robot = rb.corridor_robot(horizon=15)
    p = robot.default_params()
    run = jax.jit(rb.rollout)
    _, s = run(robot, p, scene, jax.random.PRNGKey(0), jnp.array([jnp.nan, 0.0, 0.0]))
    assert bool(s.failed[0]) and _finite(s) and float(jnp.max(s.travelled)) == 0.0
    _, s = run(robot, p, scene, jax.random.PRNGKey(0), jnp.array([0.3, 0.05, 0.0]))
    assert not bool(s.failed[-1]) and float(s.travelled[-1]) > 0.1
    f = jax.jit(lambda gain: rb.rollout(robot, p.replace(centring=p.centring.replace(gain=gain)), scene,
                                        jax.random.PRNGKey(0), jnp.array([0.3, 0.05, 0.0]))[1])
    s = f(jnp.float32(jnp.nan))
    assert bool(s.failed[-1]) and _finite(s)
    # outside jit, a concrete non-finite start is refused before compiling
    with pytest.raises(ValueError, match="pose"):
        rb.rollout(robot, p, scene, jax.random.PRNGKey(0), jnp.array([jnp.nan, 0.0, 0.0]))


@pytest.mark.parametrize("name", ["i2a", "i2a_translation", "flow_translation", "flow_field", "gradient_flow",
                                  "peering_range", "surface_orientation", "disparity"])
def test_images_smaller_than_the_method_needs_are_refused_before_compiling(name):
    tiny = jnp.asarray(_rng.random((3, 2)), jnp.float32)
    with pytest.raises(ValueError, match="small|exceed|larger"):
        IMAGES[name](tiny, tiny)
