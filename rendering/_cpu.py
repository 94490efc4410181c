"""The ray caster's XLA-on-CPU tricks, each with the measurement that justifies it.

Vectorised polynomial trigonometry (XLA's CPU ``cos``, ``sin`` and ``atan2`` are scalar
loops), select chains for small tables (its gathers run element by element and do not
fuse), and packed integer keys for arg-min searches (its float min-reductions go to a
library call that does not fuse). Used by ``raycast`` and ``textures``; geometry-free.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

# up to this many prisms the winner's distance is looked up (``_take_cols``), beyond it
# comes from a second min-reduction (measured faster for 16 and 32, slower for 4 and 8)
_TREE_MAX = 8
# the column search's reduction over more than 8 prisms is padded to a multiple of this
# (XLA's CPU reduction measured 2x slower over 16 prisms than over 32; 4 and 8 are fast)
_SEARCH_PAD = 32
_BIG = 1e7  # distance of "no hit"

SELECT_MAX = 16  # tables up to this many rows are indexed by a chain of selects (measured:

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


def _index_bits(K: int) -> int:
    """Low mantissa bits that hold an index among ``K``."""
    return max(1, (K - 1).bit_length())

def _packed(x):
    """Int32 keys of non-negative floats (..., K): each float's bit pattern (monotonic for
    x >= 0) with its index along the last axis in the low ``_index_bits(K)`` bits, so that the
    minimum key is the (near-)smallest value and carries its index. Values within a relative
    2**-(23 - bits) of each other may tie (the lower index wins)."""
    bits = _index_bits(x.shape[-1])
    key = jax.lax.bitcast_convert_type(jax.lax.stop_gradient(x), jnp.int32)
    return (key & ~((1 << bits) - 1)) | jax.lax.broadcasted_iota(jnp.int32, key.shape, key.ndim - 1)

def _argmin_last(x):
    """Index of the smallest of non-negative floats along the last axis, as one integer min
    of ``_packed`` keys, which XLA reduces much faster than a variadic argmin; callers
    recompute the winner's exact distance.
    """
    return jnp.min(_packed(jnp.maximum(x, 0.0)), axis=-1) & ((1 << _index_bits(x.shape[-1])) - 1)

def _pack_key(x):
    """``_packed(x)`` as float32 (for ``_stored``); ``x`` must be normal floats (> 1e-30)."""
    return jax.lax.bitcast_convert_type(_packed(x), jnp.float32)

_NONE = np.int32(0x7F800000)  # the bits of +inf: no hit

def _stored(x, one):
    """``x`` (float), computed once and stored: ``x / one`` with a traced ``one == 1``.

    XLA's CPU fusion copies cheap producers into every consumer, even one that reads them
    broadcast (a column's values read by each of its rows), but stores an expensive one
    (a division). Exact: dividing a float by one changes none of its bits.
    """
    return x / one

def _take_cols(table, k, one):
    """``table[c, k[r, c]]`` for a column-level ``table`` (C, K) and indices ``k`` (R, C): a
    tree of selects on the bits of ``k`` (K - 1 selects a ray; fuses, unlike a gather), read
    from a stored (K, C) copy (a ray's neighbours in its row read neighbouring addresses)."""
    tt = _stored(jnp.swapaxes(table, -1, -2), one)
    vals = [tt[i][None, :] for i in range(tt.shape[0])]
    level = 0
    while len(vals) > 1:
        bit = ((k >> level) & 1) == 1
        vals = [jnp.where(bit, vals[i + 1], vals[i]) if i + 1 < len(vals) else vals[i]
                for i in range(0, len(vals), 2)]
        level += 1
    return jnp.broadcast_to(vals[0], k.shape)

def _search_min(t3, lo, hi, key, val):
    """For each ray (R, C): among the prisms (C, K) whose bounds ``lo <= t3 <= hi`` contain
    the ray's slope ``t3`` (R, C, 1), the index ``k`` of the smallest positive ``val`` and that
    value, exact and differentiable (``_BIG`` and index 0 if none). ``key`` is
    ``_pack_key(val)``, stored; an integer min-reduction of the keys (positive floats order
    as their bits; XLA's float min goes to a library call that does not fuse) gives ``k``.
    """
    bits = _index_bits(key.shape[-1])
    pad = (-key.shape[-1]) % _SEARCH_PAD if key.shape[-1] > 8 else 0
    if pad:
        pw = [(0, 0)] * (key.ndim - 1) + [(0, pad)]
        lo, hi = jnp.pad(lo, pw, constant_values=_BIG), jnp.pad(hi, pw, constant_values=-_BIG)
        key = jnp.pad(key, pw, constant_values=1.0)
        val = jnp.pad(val, pw, constant_values=1.0)
    inside = (t3 >= lo[None]) & (t3 <= hi[None])
    ik = jax.lax.bitcast_convert_type(key, jnp.int32)
    ks = jnp.min(jnp.where(inside, ik[None], _NONE), axis=-1)
    hit = ks != _NONE
    k = jnp.where(hit, ks & ((1 << bits) - 1), 0)
    return k, _winner_value(inside, val, k, hit)

@jax.custom_jvp
def _winner_value(inside, val, k, hit):
    """``val[c, k]`` per ray (``_BIG`` where not ``hit``): up to ``_TREE_MAX`` prisms a select
    tree, beyond a second integer min-reduction (the smallest ``val`` inside is the winner's,
    exact). Derivative: the winner's."""
    if val.shape[-1] <= _TREE_MAX:
        return jnp.where(hit, _take_cols(val, k, 1.0), _BIG)
    iv = jax.lax.bitcast_convert_type(val, jnp.int32)
    vs = jnp.min(jnp.where(inside, iv[None], _NONE), axis=-1)
    return jnp.where(hit, jax.lax.bitcast_convert_type(vs, jnp.float32), _BIG)

@_winner_value.defjvp
def _winner_value_jvp(primals, tangents):
    _, _, k, hit = primals
    return _winner_value(*primals), jnp.where(hit, _take_cols(tangents[1], k, 1.0), 0.0)
