"""Where tuning moves: unconstrained coordinates and the ranges they map onto.

``tune`` moves each tuned number ``x`` on the real line, ``z = to_unconstrained(x, r)``,
and maps it back with ``from_unconstrained(z, r)``, so that every step stays inside the
range ``r``: the declared range beside the field (``param(low=, high=)``: where the
number is valid), narrowed by the task's ``bounds`` (where its gradients were measured to
hold) and the caller's (``tuning_ranges``). ``search``'s random points are drawn from the
same ranges.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from .robot import params as P

__all__ = ["check_start", "from_unconstrained", "to_unconstrained", "tuning_ranges"]

_EDGE = 1e-4  # unconstrained values keep this fraction of a bounded range from its ends


def to_unconstrained(x, rng: P.Range):
    """``x`` inside ``rng`` to the real line: a logit between two bounds, a log above a
    lower bound (below an upper bound), the identity without bounds."""
    x = jnp.asarray(x, jnp.float32)
    if rng.low is not None and rng.high is not None:
        u = ((x - rng.low) / (rng.high - rng.low) - _EDGE) / (1 - 2 * _EDGE)
        u = jnp.clip(u, 1e-7, 1 - 1e-7)
        return jnp.log(u) - jnp.log1p(-u)
    if rng.low is not None:
        return jnp.log(jnp.maximum(x - rng.low, 1e-12))
    if rng.high is not None:
        return -jnp.log(jnp.maximum(rng.high - x, 1e-12))
    return x


def from_unconstrained(z, rng: P.Range):
    """The inverse of ``to_unconstrained``; open bounds are never reached."""
    if rng.low is not None and rng.high is not None:
        u = _EDGE + (1 - 2 * _EDGE) * jax.nn.sigmoid(z)
        return rng.low + (rng.high - rng.low) * u
    if rng.low is not None:
        return rng.low + jnp.exp(z)
    if rng.high is not None:
        return rng.high - jnp.exp(-z)
    return z


def tuning_ranges(task, names, ranges, bounds: Mapping | None = None, *, what: str = "tuned") -> dict:
    """name -> ``Range`` for each of ``names``: ``task.bounds`` (the useful ranges the
    task declares), updated by ``bounds`` (name -> (low, high)), each inside the declared
    range ``ranges[name]`` and closed; the declared range where neither bounds a name.
    ``bounds`` naming a parameter not among ``names`` is refused (``what``: the word for
    them in the error)."""
    user = {} if bounds is None else bounds
    if not isinstance(user, Mapping):
        raise ValueError(f"bounds must map parameter names to (low, high), got {bounds!r}")
    extra = [n for n in user if n not in names]
    if extra:
        raise ValueError(f"bounds: {extra[0]!r} is not among the {what} names {', '.join(names)}")
    merged = {n: b for n, b in getattr(task, "bounds", {}).items() if n in names}
    merged.update(user)
    out = {}
    for n in names:
        r = ranges[n]
        if n not in merged:
            out[n] = r
            continue
        try:
            lo, hi = (float(x) for x in merged[n])
        except (TypeError, ValueError):
            raise ValueError(f"bounds: {n} must be (low, high), got {merged[n]!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi and r.contains(np.asarray(lo))
                and r.contains(np.asarray(hi))):
            raise ValueError(f"bounds: {n} must be (low, high) with low < high, both in {r.describe()}, "
                             f"got {merged[n]!r}")
        out[n] = r._replace(low=lo, high=hi, low_open=False, high_open=False)
    return out


def check_start(flat, ranges, *, hint: str) -> None:
    """Refuse (``ValueError``) a start ``flat[name]`` outside ``ranges[name]`` (a
    ``tuning_ranges`` result), naming the number, its range and how to widen it
    (``hint``)."""
    for n, r in ranges.items():
        if not r.contains(np.asarray(flat[n])):
            raise ValueError(f"{n} = {float(np.asarray(flat[n])):g} starts outside its tuning range {r.describe()} "
                             f"({hint})")
