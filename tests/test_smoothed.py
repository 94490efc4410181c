"""The smoothed loss's gradient estimate (``diffnav.smoothed``): its directions, exactness
on polynomials, a jump the pathwise gradient cannot see, jit and vmap, bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffnav.smoothed import Smoothed, directions, smoothed_value_and_grad


@pytest.mark.parametrize("pairs, dim", [(1, 1), (3, 1), (2, 2), (4, 2), (5, 3), (8, 8)])
def test_directions_are_orthogonal_frames_of_length_sqrt_dim(pairs, dim):
    e = np.asarray(directions(jax.random.PRNGKey(pairs * 10 + dim), pairs, dim), np.float64)
    assert e.shape == (pairs, dim)
    np.testing.assert_allclose(np.linalg.norm(e, axis=1), np.sqrt(dim), rtol=1e-5)
    for start in range(0, pairs, dim):  # each block orthogonal; a whole block sums to dim I
        b = e[start:start + dim]
        np.testing.assert_allclose(b @ b.T, dim * np.eye(len(b)), atol=1e-4)
        if len(b) == dim:
            np.testing.assert_allclose(b.T @ b, dim * np.eye(dim), atol=1e-4)


def _poly(z):  # linear and quadratic terms of a pytree: the antithetic pairs cancel the even ones
    a, b = z["a"], z["b"]
    return 3 * a + 2 * b[0] - b[1] + 0.5 * a ** 2 + 4 * a * b[1] - b[0] ** 2


@pytest.mark.parametrize("pairs", [3, 6])
def test_exact_on_a_quadratic_with_whole_frames(pairs):
    """With ``pairs`` a multiple of the 3 numbers, the estimate of a quadratic's gradient is
    exact (the antithetic difference is linear in the direction, and a frame sums to
    ``d I``); the value is the mean over the points, the quadratic's smoothed value."""
    z = {"a": jnp.float32(1.0), "b": jnp.asarray([0.5, -2.0], jnp.float32)}
    value, g = jax.jit(lambda z, k: smoothed_value_and_grad(_poly, z, k, sigma=0.1, pairs=pairs))(
        z, jax.random.PRNGKey(7))
    want = jax.grad(_poly)(z)
    for k in ("a", "b"):
        np.testing.assert_allclose(np.asarray(g[k]), np.asarray(want[k]), rtol=1e-4, atol=1e-4)
    # the mean over a sphere of radius sigma sqrt(3): f(z) plus sigma^2 times half the Hessian's trace
    np.testing.assert_allclose(float(value), float(_poly(z)) + 0.1 ** 2 * (0.5 - 1.0), rtol=1e-5)


def test_one_number_is_the_central_difference_and_sees_a_jump():
    """One number: the estimate is the central difference at +- sigma. A step function's
    pathwise gradient is 0 everywhere; the smoothed one sees the step within sigma of it."""
    step = lambda z: jnp.where(z > 0.3, 1.0, 0.0)  # noqa: E731
    run = jax.jit(jax.vmap(lambda z: smoothed_value_and_grad(step, z, jax.random.PRNGKey(0), sigma=0.1, pairs=1)[1]))
    zs = jnp.asarray([0.1, 0.25, 0.35, 0.5], jnp.float32)
    np.testing.assert_allclose(np.asarray(run(zs)), [0.0, 5.0, 5.0, 0.0], atol=1e-5)
    assert float(jax.grad(step)(0.3)) == 0.0
    f = lambda z: jnp.sin(3 * z)  # noqa: E731
    g = smoothed_value_and_grad(f, jnp.float32(0.4), jax.random.PRNGKey(1), sigma=0.05, pairs=3)[1]
    np.testing.assert_allclose(float(g), (np.sin(3 * 0.45) - np.sin(3 * 0.35)) / 0.1, rtol=1e-4)


def test_batched_over_keys_and_non_finite_losses_give_a_non_finite_gradient():
    z = {"a": jnp.float32(1.0), "b": jnp.asarray([0.5, -2.0], jnp.float32)}
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    _, g = jax.jit(jax.vmap(lambda k: smoothed_value_and_grad(_poly, z, k, sigma=0.1, pairs=2)))(keys)
    assert g["b"].shape == (4, 2) and np.all(np.isfinite(np.asarray(g["b"])))
    # two pairs of three numbers: unbiased, not exact; different keys, different directions
    assert len({float(x) for x in np.asarray(g["a"])}) == 4
    bad = lambda z: jnp.log(z["a"] - 1.05)  # NaN at a - 0.1 (a = 1)  # noqa: E731
    v, gb = smoothed_value_and_grad(bad, z, jax.random.PRNGKey(0), pairs=3, sigma=0.1)
    assert not np.isfinite(float(v)) and not np.all(np.isfinite(np.asarray(gb["a"])))


@pytest.mark.parametrize("kw, match", [
    (dict(sigma=0.0), "Smoothed.sigma must be a finite number > 0"),
    (dict(sigma=float("nan")), "Smoothed.sigma must be a finite number > 0"),
    (dict(pairs=0), "Smoothed.pairs must be an integer >= 1"),
    (dict(pairs=2.5), "Smoothed.pairs must be an integer >= 1"),
])
def test_bad_options_are_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        smoothed_value_and_grad(_poly, {"a": jnp.float32(1.0), "b": jnp.zeros(2)}, jax.random.PRNGKey(0), **kw)
    with pytest.raises(ValueError, match=match):
        Smoothed(**kw).check()
