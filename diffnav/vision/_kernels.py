"""Kernels shared by the image-motion algorithms: Lanczos taps, unrolled sums with cheap
derivatives, box sums, small linear solves and bilinear sampling.

Private: the public algorithms are in ``ring``, ``affine``, ``dense`` and ``gradient``.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero

from typing import NamedTuple

from rendering.checks import safe_div


class Estimate(NamedTuple):
    """An estimate and the texture energy behind it (0: no information)."""

    value: jax.Array
    confidence: jax.Array

def flag_non_finite(n_images: int):
    """Decorate an estimator whose first ``n_images`` positional arguments are images and
    which returns a NamedTuple with a ``confidence``: if any pixel of them is not finite,
    the estimate is computed on the images with those pixels zeroed and returned as zeros
    with zero confidence (the flag), never NaN; on finite images it is unchanged (inside
    ``jit`` an error cannot be raised, so this is the contract).

    Called eagerly (no argument a tracer), the estimator runs compiled: one program per
    image shape and set of options, the options static as they are when called eagerly
    (see ``_eager``). Inside ``jit``, ``vmap`` or ``grad`` it is traced as written."""
    import functools

    def deco(fn):
        @functools.wraps(fn)
        def flagged(*args, **kwargs):
            imgs = [jnp.asarray(a) if not hasattr(a, "dtype") else a for a in args[:n_images]]
            if not all(jnp.issubdtype(a.dtype, jnp.floating) for a in imgs):
                return fn(*args, **kwargs)  # the estimator's own check names the argument
            ok = jnp.all(jnp.stack([jnp.all(jnp.isfinite(a)) for a in imgs]))
            clean = [jnp.where(jnp.isfinite(a), a, 0.0) for a in imgs]
            out = fn(*clean, *args[n_images:], **kwargs)
            return type(out)(**{k: (v * ok if k == "confidence" else jnp.where(ok, v, jnp.zeros_like(v)))
                                for k, v in out._asdict().items()})

        compiled = jax.jit(lambda imgs, static: flagged(*imgs, *static.args, **static.kwargs), static_argnums=1)
        seen: dict = {}  # the options' shape (numbers as their type) -> the option values compiled for

        @functools.wraps(fn)
        def wrapped(*args, **kwargs):
            if len(args) < n_images or not _eager(args, kwargs):
                return flagged(*args, **kwargs)
            imgs = [a if isinstance(a, jax.Array) else jax.device_put(np.asarray(a)) for a in args[:n_images]]
            if not all(a.dtype.kind == "f" for a in imgs):
                return flagged(*args, **kwargs)  # the estimator's own check names the argument
            static = _Static(args[n_images:], kwargs)
            values = seen.setdefault((tuple((a.shape, a.dtype.str) for a in imgs), static.shape), set())
            if static not in values:
                if len(values) >= EAGER_PROGRAMS:  # a sweep of numbers: op by op, not a program each
                    return flagged(*args, **kwargs)
                values.add(static)
            return compiled(tuple(imgs), static)

        wrapped._compiled = compiled  # its programs: ``_compiled._cache_size()`` (tests)

        return wrapped

    return deco


def _eager(args, kwargs) -> bool:
    """No argument is a tracer: the call is not inside a transformation."""
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves((args, kwargs)))


EAGER_PROGRAMS = 4  # compiled programs per estimator and image shape that differ only in numbers' values


class _Static:
    """An eager call's options as one static ``jit`` argument: equal when every option is
    (arrays by dtype, shape and bytes, sequences item by item), so repeated calls with the
    same options reuse one compiled program and the estimator sees them as given (a
    number as a Python number: its checks and static paths hold). ``shape``: the same key
    with numbers and small arrays as their type and shape."""

    __slots__ = ("args", "kwargs", "_key", "shape")

    def __init__(self, args, kwargs):
        self.args, self.kwargs = args, kwargs
        self._key = (_key(args), _key(sorted(kwargs.items())))
        self.shape = (_key(args, values=False), _key(sorted(kwargs.items()), values=False))

    def __eq__(self, other):
        return isinstance(other, _Static) and self._key == other._key

    def __hash__(self):
        return hash(self._key)


def _key(x, values: bool = True):
    if isinstance(x, (np.ndarray, jax.Array, np.generic)):
        a = np.asarray(x)
        return ("array", a.dtype.str, a.shape, a.tobytes() if values else None)
    if isinstance(x, (list, tuple)):
        return (type(x).__name__, tuple(_key(v, values) for v in x))
    if isinstance(x, dict):
        return ("dict", tuple((k, _key(v, values)) for k, v in sorted(x.items())))
    if isinstance(x, float) and not values:
        return ("float",)
    if isinstance(x, float) and x != x:
        return ("nan",)  # NaN != NaN: the option's own check refuses it
    try:
        hash(x)
    except TypeError:
        return ("id", id(x))  # unhashable and unknown: never equal to another call's
    return (type(x).__name__, x)


LANCZOS_RADIUS = 6

def _lanczos_taps(m: np.ndarray, s, a: int = LANCZOS_RADIUS):
    """The Lanczos kernel ``L(x) = sinc(x) sinc(x / a)`` (0 for ``|x| >= a``) at ``x = m - s``: (W, T)
    for static integer taps ``m`` (T,) and shifts ``s`` (W, 1); C1, with finite gradients.

    By angle addition only four sines/cosines of ``s`` are needed, not two per tap.
    """
    m = np.asarray(m, np.float64)
    sin_ps = jnp.sin(math.pi * s)
    sa, ca = jnp.sin(math.pi * s / a), jnp.cos(math.pi * s / a)
    sign = jnp.asarray(-((-1.0) ** m), jnp.float32)[None, :]  # sin(pi (m - s)) = -(-1)^m sin(pi s)
    smt = jnp.asarray(np.sin(math.pi * m / a), jnp.float32)[None, :]
    cmt = jnp.asarray(np.cos(math.pi * m / a), jnp.float32)[None, :]
    x = jnp.asarray(m, jnp.float32)[None, :] - s
    small = jnp.abs(x) < 1e-3
    xs = jnp.where(small, 1.0, x)
    k = a * (sign * sin_ps) * (smt * ca - cmt * sa) / (math.pi**2 * xs * xs)
    k = jnp.where(small, 1.0 - (math.pi * x) ** 2 * (1.0 + 1.0 / a**2) / 6.0, k)
    return jnp.where(jnp.abs(x) < a, k, 0.0)

def _tap_rows(seg, T: int):
    """The rows (T, W, L) that ``_tap_corr`` weighs: ``rows[j, w, i] = seg[w, i + T - 1 - j]``."""
    L = seg.shape[-1] - (T - 1)
    return jnp.stack([seg[:, T - 1 - j:T - 1 - j + L] for j in range(T)])

@jax.custom_jvp
def _tap_corr(k, seg):
    """``out[w, i] = sum_j k[w, j] seg[w, i + T - 1 - j]`` for taps ``k`` (W, T) and segments
    ``seg`` (W, L + T - 1), unrolled: one elementwise fusion (tiny dots and their layout
    copies cost more on the CPU). Its derivative is a contraction and a grouped 1-D
    convolution (transposed: the same), not the unrolled chain's slices, whose transposes
    (a pad each) took XLA seconds to compile in a rollout's gradient."""
    rows = _tap_rows(seg, k.shape[-1])
    return sum(k[:, j:j + 1] * rows[j] for j in range(rows.shape[0]))

def _tap_corr_jvp(primals, tangents):
    # symbolic zeros: a tangent of the taps alone (the local I2A's derivative by the shift)
    # or of the segments alone costs one term, not a convolution or contraction of zeros
    k, seg = primals
    dk, dseg = tangents
    hi = jax.lax.Precision.HIGHEST
    out = _tap_corr(k, seg)
    terms = []
    if not isinstance(dk, SymbolicZero):
        terms.append(jnp.einsum("wj,jwl->wl", dk, _tap_rows(seg, k.shape[-1]), precision=hi))
    if not isinstance(dseg, SymbolicZero):
        # sum_j k[w, j] dseg[w, i + T - 1 - j]: a convolution with the taps reversed, one
        # group a window
        W = k.shape[0]
        terms.append(jax.lax.conv_general_dilated(dseg[None], k[:, None, ::-1], (1,), "VALID",
                                                  dimension_numbers=("NCH", "OIH", "NCH"),
                                                  feature_group_count=W, precision=hi)[0])
    return out, sum(terms[1:], terms[0]) if terms else jnp.zeros_like(out)


_tap_corr.defjvp(_tap_corr_jvp, symbolic_zeros=True)

@jax.custom_jvp
def _sum_unrolled(x):
    """Sum over the (short, static) last axis as a chain of adds: fuses with its producer,
    where a reduction of a few tens of elements per robot goes to a slow library call.
    Its derivative is a plain sum (transposed: a broadcast), not the chain's slices, whose
    transposes (a pad each) took XLA seconds to compile in a rollout's gradient."""
    out = x[..., 0]
    for i in range(1, x.shape[-1]):
        out = out + x[..., i]
    return out

@_sum_unrolled.defjvp
def _sum_unrolled_jvp(primals, tangents):
    return _sum_unrolled(primals[0]), jnp.sum(tangents[0], axis=-1)

def _tree_add(terms):
    """Sum of a list of arrays as a balanced tree of adds (one fused loop, short chains)."""
    while len(terms) > 1:
        terms = [terms[i] + terms[i + 1] if i + 1 < len(terms) else terms[i] for i in range(0, len(terms), 2)]
    return terms[0]

def _box_sums(q, first, size, axis):
    """``out[a] = sum_{i < size} q[first[a] + i]`` along ``axis`` over the indices inside
    ``q``, for evenly spaced ``first`` (static). Strided static slices, grouped by the
    outputs they cover; only the small partial sums at the ends are padded (no gather, no
    reduction, no padded image)."""
    L, n = q.shape[axis], len(first)
    st = int(first[1] - first[0]) if n > 1 else 1
    groups: dict = {}
    for i in range(size):
        r = np.asarray(first) + i
        ok = np.flatnonzero((r >= 0) & (r < L))
        if ok.size:
            lo, hi = int(ok[0]), int(ok[-1]) + 1
            groups.setdefault((lo, hi), []).append(
                jax.lax.slice_in_dim(q, int(r[lo]), int(r[lo]) + st * (hi - lo - 1) + 1, st, axis=axis))
    out = None
    for (lo, hi), terms in groups.items():
        t = _tree_add(terms)
        if (lo, hi) != (0, n):
            pad = [(0, 0)] * q.ndim
            pad[axis] = (lo, n - hi)
            t = jnp.pad(t, pad)
        out = t if out is None else out + t
    if out is None:
        shape = list(q.shape)
        shape[axis] = n
        out = jnp.zeros(shape, q.dtype)
    return out

def _ridge_solve2(a11, a12, a22, b1, b2):
    """Closed-form ``ridge_solve`` for the symmetric 2x2 normal equations of a translation.

    Returns the solution (..., 2) and the mean diagonal ``(a11 + a22) / 2`` (texture energy
    before the ridge). Finite zeros for a zero system, also in gradients.
    """
    lam = 1e-6 * (a11 + a22) / 2 + 1e-20  # the ridge of ridge_solve
    c11, c22 = a11 + lam, a22 + lam
    det = c11 * c22 - a12 * a12
    x = jnp.stack([safe_div(c22 * b1 - a12 * b2, det), safe_div(c11 * b2 - a12 * b1, det)], -1)
    return x, (a11 + a22) / 2


def ridge_solve(A, b, rel: float = 1e-6):
    """Solve ``A x = b`` (..., k, k) with a ridge ``rel * trace(A) / k + tiny`` on the diagonal.

    Finite (zero) solution and gradients for a singular or zero ``A``.
    """
    k = A.shape[-1]
    tr = jnp.trace(A, axis1=-2, axis2=-1)[..., None, None]
    lam = rel * tr / k + 1e-20
    eye = jnp.broadcast_to(jnp.eye(k, dtype=A.dtype), A.shape)
    return jnp.linalg.solve(A + lam * eye, b[..., None])[..., 0]


def bilinear(img, x, y):
    """Sample ``img`` (H, W) at float pixel coordinates; returns (values, inside mask)."""
    H, W = img.shape
    inside = (x >= 0) & (x <= W - 1) & (y >= 0) & (y <= H - 1)
    xc, yc = jnp.clip(x, 0, W - 1), jnp.clip(y, 0, H - 1)
    x0 = jnp.clip(jnp.floor(xc), 0, W - 2).astype(jnp.int32)
    y0 = jnp.clip(jnp.floor(yc), 0, H - 2).astype(jnp.int32)
    fx, fy = xc - x0, yc - y0
    a, b = img[y0, x0], img[y0, x0 + 1]
    c, d = img[y0 + 1, x0], img[y0 + 1, x0 + 1]
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy, inside

def _interp_axis(img, taps, k, axis, start, count, stride):
    """``out[j] = sum_m k[m] img[start + stride * j - taps[m]]`` along ``axis`` (static slices)."""
    out = None
    for j, m in enumerate(taps):
        lo = start - int(m)
        sl = jax.lax.slice_in_dim(img, lo, lo + stride * (count - 1) + 1, stride, axis=axis)
        term = k[j] * sl
        out = term if out is None else out + term
    return out
