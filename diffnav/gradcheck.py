"""Gradient checks over a sweep: a task's loss gradient against central finite differences.

``sweep(task, "centring.gain", values)`` evaluates, at every value of one parameter (the
others at their defaults), the pathwise gradient of the task's batch loss and the central
finite difference of the same loss with steps of ``rel_step`` of the value, on one fixed
batch of worlds. A gradient right at one value and wrong at the next is the failure this
catches; a check at a single point cannot.

Where the loss is nearly flat, a closed loop's loss carries micro-structure (wiggles of
a fraction of a per cent of the loss over a fraction of a per cent of the parameter) that
the pathwise gradient follows and a 1 % central difference averages away: the central
difference is exactly the mean of the derivative over ``[v - h, v + h]``. ``samples=K``
compares it with the pathwise gradient averaged over the midpoints of K equal parts of
that interval: the gradient of the loss smoothed over the interval. Measured (cruise, 32 robots, centring
gain 5, where the loss changes by 0.1 % for a 1 % step): the point gradient over 21 gains
within +-5 % has a mean of -4.47e-5 and a standard deviation of 3.3e-5; a quadratic fit
of the loss over the same gains has a slope of -4.45e-5: the point gradient is unbiased
but noisy, and its mean over a neighbourhood is the trend's slope.
"""

from __future__ import annotations

import functools
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .robot import params as P

__all__ = ["SweepPoint", "sweep"]


class SweepPoint(NamedTuple):
    """One point of a sweep: the parameter's ``value``, the ``loss``, its ``gradient`` (with
    ``samples > 1``: the mean over the central difference's interval), the central finite
    difference ``fd``, their ``error`` (relative to ``max(|fd|, floor)``) and the ``point``
    gradient at the value."""

    value: float
    loss: float
    gradient: float
    fd: float
    error: float
    point: float  # the pathwise gradient at ``value`` itself (``gradient`` when samples=1)


@functools.partial(jax.jit, static_argnames=("task", "setup", "name"))
def _value_and_grad(x, base, scenes, info, starts, key, *, task, setup, name):
    from tasks.base import Worlds

    def f(v):
        return task.loss(task.simulate(setup, P.replace(base, {name: v}), Worlds(scenes, info), starts, key))

    # one number: forward mode (a jvp) costs about one more forward pass and keeps no tape
    # (egomotion through the ray caster: 0.015 s against 0.61 s by reverse mode)
    return jax.jvp(f, (x,), (jnp.ones_like(x),))


def sweep(task, name: str, values: Sequence[float], *, rel_step: float = 0.01, robots: int | None = None,
          horizon: int | None = None, seed: int = 0, floor: float = 0.0, params=None, quick: bool = True,
          samples: int = 1) -> list[SweepPoint]:
    """The gradient of ``task``'s loss with respect to the parameter ``name`` against central
    finite differences (steps ``rel_step * |value|``) at each of ``values``, on one batch of
    ``robots`` worlds (seeded). ``floor``: the absolute floor of the relative error's
    denominator (a loss flat in the parameter). ``samples``: the number of points the
    gradient is averaged over within the central difference's interval (1: the gradient at
    the value alone)."""
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise ValueError(f"samples must be an integer >= 1, got {samples!r}")
    setup, default = task.setup(quick=quick, horizon=horizon)
    base = P.as_arrays(default if params is None else params)
    if name not in P.flatten(base):
        raise ValueError(f"unknown parameter {name!r}; known: {', '.join(P.flatten(base))}")
    rng = P.ranges(base)[name]
    n = robots or (task.n_quick if quick else task.n_default)
    key = jax.random.PRNGKey(seed)
    w, s = task.batch(key, n, setup)
    run = functools.partial(_value_and_grad, base=base, scenes=w.scenes, info=w.info, starts=s, key=key, task=task,
                            setup=setup, name=name)
    out = []
    for v in values:
        v = float(v)
        if not rng.contains(np.asarray(v)):
            raise ValueError(f"{name} = {v} is outside its range {rng.describe()}")
        h = rel_step * max(abs(v), 1e-6)
        hi, lo = np.float32(v + h), np.float32(v - h)  # the steps as float32 represents them
        loss, g0 = run(jnp.float32(v))
        lp, _ = run(jnp.asarray(hi))
        lm, _ = run(jnp.asarray(lo))
        fd = (float(lp) - float(lm)) / float(hi - lo)
        g = float(g0)
        if samples > 1:  # midpoints of K equal parts of [lo, hi]
            mids = float(lo) + (np.arange(samples) + 0.5) * (float(hi) - float(lo)) / samples
            g = float(np.mean([float(run(jnp.float32(m))[1]) for m in mids]))
        err = abs(g - fd) / max(abs(fd), floor, 1e-30)
        out.append(SweepPoint(v, float(loss), g, fd, err, float(g0)))
    return out
