"""Small helpers shared inside ``rendering``: pytree dataclasses and input checks."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

TINY = 1e-12


def pytree_dataclass(cls=None, *, static: tuple[str, ...] = ()):
    """Make ``cls`` a frozen dataclass registered as a pytree.

    Fields named in ``static`` are metadata (shapes, structural choices: part of the
    compiled program); every other field is a traced leaf.
    """

    def wrap(c):
        c = dataclasses.dataclass(frozen=True)(c)
        names = [f.name for f in dataclasses.fields(c)]
        data = [n for n in names if n not in static]
        return jax.tree_util.register_dataclass(c, data_fields=data, meta_fields=list(static))

    return wrap if cls is None else wrap(cls)


def is_concrete(x: Any) -> bool:
    """True when ``x`` holds values we can inspect now (not a tracer)."""
    leaves = jax.tree_util.tree_leaves(x)
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in leaves)


def check_finite(name: str, value: Any) -> np.ndarray:
    """Return ``value`` as a float array; raise ``ValueError`` naming ``name`` if not finite."""
    arr = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def check_positive(name: str, value: Any, *, allow_zero: bool = False) -> float:
    """Return ``value`` as float; raise if it is not finite and > 0 (or >= 0)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    ok = math.isfinite(v) and (v >= 0 if allow_zero else v > 0)
    if not ok:
        rng = "a finite number >= 0" if allow_zero else "a finite number > 0"
        raise ValueError(f"{name} must be {rng}, got {value!r}")
    return v


def check_int(name: str, value: Any, *, minimum: int = 0) -> int:
    """Return ``value`` as int; raise if it is not an integer >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if int(value) < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def safe_div(num, den, *, eps: float = TINY):
    """``num / den`` with the double-``where`` guard: finite value and gradient at ``den ~ 0``.

    Where ``|den| < eps`` the result is ``num / (eps * sign(den))``.
    """
    small = jnp.abs(den) < eps
    sign = jnp.where(den < 0, -1.0, 1.0)
    den_safe = jnp.where(small, eps * sign, den)
    return num / den_safe


def safe_sqrt(x, *, eps: float = TINY):
    """``sqrt(max(x, 0))`` with a finite gradient at and below zero."""
    pos = x > eps
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


SELECT_MAX = 16  # tables up to this many rows are indexed by a chain of selects (measured:
# 16 is the crossover for the prisms' parameters; the nine per-ray texture numbers gain
# from selects up to 64 rows: 1.5x faster shading at 38 textures)


def take(table, idx, *, select_max: int = SELECT_MAX):
    """``table[idx]`` for a small ``table`` (n, ...) and integer ``idx`` (any shape).

    XLA on the CPU runs gathers element by element and does not fuse them with their
    consumers; for tables of up to ``select_max`` rows a chain of ``where`` selects is
    several times faster and fuses. Differentiable in ``table``.
    """
    n = table.shape[0]
    shape = idx.shape + table.shape[1:]
    if n > select_max:
        return table[idx]
    out = jnp.broadcast_to(table[0], shape)
    sel = idx.reshape(idx.shape + (1,) * (table.ndim - 1))
    for j in range(1, n):
        out = jnp.where(sel == j, table[j], out)
    return out


# cos(2 pi r) = sum_i c_i (r^2)^i on |r| <= 1/2: a Chebyshev (near-minimax) fit of degree 6
# in r^2; float32 error < 4e-7
_COS_CYCLE_COEFFS = (0.9999999890918198, -19.739204502528644, 64.93911753913494, -85.45014035493759, 60.16763469358119, -25.967605621445244, 6.528659108394831)


def cos_cycles(x):
    """``cos(2 pi x)`` (``x`` in cycles) by exact range reduction and a degree-12 polynomial.

    |error| < 4e-7 in float32 for any finite ``x``. XLA's CPU ``cos`` is not vectorised;
    this is several times faster and differentiable.
    """
    r = x - jnp.round(x)
    z = r * r
    acc = jnp.full_like(z, _COS_CYCLE_COEFFS[-1])
    for c in reversed(_COS_CYCLE_COEFFS[:-1]):
        acc = acc * z + c
    return acc


# 2 pi in three parts (Cody-Waite): n * _TWO_PI_A is exact in float32 for |n| < 2**15
_TWO_PI_A = 6.28125
_TWO_PI_B = float(np.float32(2 * math.pi - _TWO_PI_A))
_TWO_PI_C = 2 * math.pi - _TWO_PI_A - _TWO_PI_B


def cos_sin(x):
    """``(cos x, sin x)`` of angles ``x`` (rad) by ``cos_cycles``: vectorised; |error| < 1e-6
    up to |x| = 1e4 rad (exact range reduction by whole turns first).

    Use it for angles that feed per-ray work: XLA fuses an elementwise producer into each
    of its consumers, and its CPU ``cos``/``sin`` are scalar loops.
    """
    n = jnp.round(x * (1.0 / (2.0 * math.pi)))
    r = ((x - n * _TWO_PI_A) - n * _TWO_PI_B) - n * _TWO_PI_C
    c = r * (1.0 / (2.0 * math.pi))
    return cos_cycles(c), cos_cycles(c - 0.25)


# atan(a) = a * sum_i c_i (a^2)^i on 0 <= a <= 1: a weighted least-squares fit on Chebyshev
# nodes, degree 7 in a^2; float32 error < 2e-7 rad
_ATAN_COEFFS = (0.9999994368431476, -0.3333010667768914, 0.19948508985769234, -0.13915802260706203,
                0.09656256470489163, -0.056063176729476465, 0.021946611032880165, -0.0040733094645497405)


def atan2(y, x):
    """``arctan2(y, x)`` (rad, in [-pi, pi]) by octant reduction and a polynomial.

    |error| < 3e-7 rad in float32. XLA's CPU ``atan2`` is a scalar loop (several ns an
    element); this vectorises. ``atan2(0, 0) = 0`` with a zero gradient (no NaN);
    elsewhere the gradient is ``(x, -y) / (x^2 + y^2)`` up to rounding.
    """
    ax, ay = jnp.abs(x), jnp.abs(y)
    hi, lo = jnp.maximum(ax, ay), jnp.minimum(ax, ay)
    pos = hi > 0
    a = jnp.where(pos, lo / jnp.where(pos, hi, 1.0), 0.0)
    z = a * a
    acc = jnp.full_like(z, _ATAN_COEFFS[-1])
    for c in reversed(_ATAN_COEFFS[:-1]):
        acc = acc * z + c
    r = acc * a
    r = jnp.where(ay > ax, math.pi / 2 - r, r)
    r = jnp.where(x < 0, math.pi - r, r)
    return jnp.where(y < 0, -r, r)
