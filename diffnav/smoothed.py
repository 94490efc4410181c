"""A gradient estimate of the smoothed loss, for losses whose pathwise gradient misleads.

Where a closed loop is chaotic or switches (a route round an obstacle taken or not, a
collision), the pathwise gradient of a rollout's loss follows the loss's micro-structure
or misses its jumps: the obstacle task's scatters 60x its trend, the clutter task's
misses the direction choice's switches. What a tuning step needs there is the slope of
the loss's trend: the gradient of the Gaussian-smoothed loss ``E_e[L(z + sigma e)]``,
which a zeroth-order estimate gives without differentiating the rollout at all
(Nesterov and Spokoiny 2017; for chaotic simulations, Metz et al. 2021, "Gradients are
not all you need"; Suh et al. 2022, "Do differentiable simulators give better policy
gradients?"):

    g = 1 / (2 sigma K) sum_k (L(z + sigma e_k) - L(z - sigma e_k)) e_k

over ``K = pairs`` antithetic pairs of directions ``e_k`` drawn from the key, each pair on
the same worlds and noise (common random numbers: the difference sees the parameters,
not the draw). The directions are random orthonormal frames of the ``d`` tuned numbers,
scaled to length ``sqrt(d)`` (orthogonal sampling, Choromanski et al. 2018): unbiased
for the loss smoothed over a sphere of radius ``sigma sqrt(d)``, and with ``K`` a
multiple of ``d`` exact for a linear trend (one number: the central difference at
``+- sigma``). ``z``: ``tune``'s unconstrained coordinates, where
``sigma`` 0.05 is a 5 % change of a log-scaled gain. Its cost: ``2 K`` forward rollouts of
the batch, one vmapped program, no tangents or tape.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.flatten_util
import jax.numpy as jnp

__all__ = ["Smoothed", "directions", "smoothed_value_and_grad"]


class Smoothed(NamedTuple):
    """``tune(gradient=Smoothed(sigma=..., pairs=...))``: the smoothed loss's gradient
    estimated from ``pairs`` antithetic pairs of forward rollouts at a distance ``sigma``
    (unconstrained coordinates: 0.05 is about 5 % of a log-scaled gain) instead of the
    pathwise gradient (``smoothed_value_and_grad``)."""

    sigma: float = 0.05
    pairs: int = 4

    def check(self) -> "Smoothed":
        if not (isinstance(self.sigma, (int, float)) and not isinstance(self.sigma, bool)
                and math.isfinite(self.sigma) and self.sigma > 0):
            raise ValueError(f"Smoothed.sigma must be a finite number > 0, got {self.sigma!r}")
        if isinstance(self.pairs, bool) or not isinstance(self.pairs, int) or self.pairs < 1:
            raise ValueError(f"Smoothed.pairs must be an integer >= 1, got {self.pairs!r}")
        return Smoothed(float(self.sigma), int(self.pairs))


def directions(key, pairs: int, dim: int) -> jax.Array:
    """(pairs, dim) directions: Gaussian draws made orthonormal in blocks of ``dim`` rows,
    scaled to length ``sqrt(dim)`` (so ``E[e e^T] = I``, and a whole block's
    ``sum e e^T = dim I``)."""
    g = jax.random.normal(key, (pairs, dim), jnp.float32)
    blocks = []
    for start in range(0, pairs, dim):
        b = g[start:start + dim]  # (m, dim), m <= dim
        q, r = jnp.linalg.qr(b.T)  # q: (dim, m) orthonormal columns
        q = q * jnp.where(jnp.diag(r) < 0, -1.0, 1.0)[None, :]  # a unique sign: q's columns follow b's rows
        blocks.append(q.T * math.sqrt(dim))
    return jnp.concatenate(blocks, axis=0)


def smoothed_value_and_grad(f, z, key, *, sigma: float = 0.05, pairs: int = 4):
    """``(mean loss over the 2 pairs points, estimated gradient of the smoothed loss)`` for
    a scalar ``f`` of a pytree ``z`` (``value_and_grad``'s shape of answer). ``f`` runs
    at the ``2 pairs`` points ``z +- sigma e_k`` in one ``vmap``; ``key`` draws the
    directions (module docstring). The value is the smoothed loss's estimate, not
    ``f(z)``. Non-finite losses give a non-finite gradient (``tune`` then skips the step)."""
    s = Smoothed(sigma, pairs).check()
    x, unravel = jax.flatten_util.ravel_pytree(z)
    e = directions(key, s.pairs, x.shape[0]).astype(x.dtype)
    points = jnp.concatenate([x[None, :] + s.sigma * e, x[None, :] - s.sigma * e], axis=0)
    losses = jax.vmap(lambda v: f(unravel(v)))(points)
    diff = losses[:s.pairs] - losses[s.pairs:]
    g = jnp.einsum("k,kd->d", diff, e) / (2 * s.sigma * s.pairs)
    return jnp.mean(losses), unravel(g)
