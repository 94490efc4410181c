"""Image motion: image interpolation (I2A) and the generalised gradient scheme.

Pure functions on image arrays; all work under ``jit``, ``vmap`` and ``grad``.

Conventions
-----------
- Rings are (N,) arrays over azimuth, unit ``i`` at ``2 pi i / N``; a ring *shift* ``s``
  (units) means the pattern moved towards higher indices: ``f(i) = f0(i - s)``.
- 2-D images are (H, W); ``x`` is the column (to the right), ``y`` the row (downwards),
  both in pixels. A motion field ``u(x, y)`` moves the pattern: ``f(x + u) = f0(x)``.
- Every estimate comes with a ``confidence``: the texture energy behind it (the mean
  diagonal of the normal equations, per unit window weight). It is zero for a textureless
  or fully masked view, where the estimate is a finite 0 (never NaN, also in gradients).

I2A (Srinivasan 1994): for each deformation ``k`` with reference amount ``P_k``, let
``d_k = W(+P_k) f0 - W(-P_k) f0`` where ``W(p)`` moves the pattern by ``p`` of that
deformation. The amounts ``p`` solve ``sum_j [sum Psi d_k d_j] p_j / P_j = 2 sum Psi
(f - f0) d_k``. One step is exact when the motion equals ``P`` and biased between;
``iterations > 1`` re-warps the reference by the estimate and solves for the remainder,
and ``levels > 1`` goes coarse to fine, so motions of many pixels are recovered.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from . import filters
from ._checks import (check_image, check_positive, check_positive_int, check_same_shape,
                      ridge_solve, safe_div)


class Estimate(NamedTuple):
    """An estimate and the texture energy behind it (0: no information)."""

    value: jax.Array
    confidence: jax.Array


# --------------------------------------------------------------------------- rings (1-D)

def shift_ring(f, s) -> jax.Array:
    """Circularly shift ring ``f`` (..., N) by ``s`` units (fractional; band-limited, by FFT).

    ``out[i] = f(i - s)``: the pattern moves towards higher indices. ``s`` broadcasts
    against ``f.shape[:-1]``.
    """
    n = f.shape[-1]
    s = jnp.asarray(s, jnp.float32)[..., None]
    k = jnp.fft.rfftfreq(n).astype(jnp.float32).reshape((1,) * (s.ndim - 1) + (-1,))
    F = jnp.fft.rfft(f, axis=-1)
    ph = jnp.exp(-2j * math.pi * k * s)
    if n % 2 == 0:  # keep the Nyquist term real so that the result is real and smooth in s
        ph = ph.at[..., -1].set(jnp.cos(math.pi * s[..., 0]))
    shape = jnp.broadcast_shapes(F.shape, ph.shape)
    out = jnp.broadcast_to(F, shape) * jnp.broadcast_to(ph, shape)
    return jnp.fft.irfft(out, n=n, axis=-1).astype(f.dtype)


def ring_windows(n_units: int, centers, width: float, *, shape: str = "gaussian") -> jax.Array:
    """Weights (len(centers), n_units) selecting sectors of a ring.

    ``centers`` and ``width`` in radians (azimuth counter-clockwise from ahead);
    ``shape="gaussian"`` has standard deviation ``width / 2``; ``"box"`` is 1 within
    ``width / 2`` of the centre. For the lateral fields: ``centers=(pi/2, -pi/2)``.
    """
    n = check_positive_int("n_units", n_units)
    check_positive("width", width)
    if shape not in ("gaussian", "box"):
        raise ValueError(f"shape must be 'gaussian' or 'box', got {shape!r}")
    az = 2 * math.pi * np.arange(n) / n
    c = np.atleast_1d(np.asarray(centers, np.float64))
    d = np.angle(np.exp(1j * (az[None, :] - c[:, None])))
    if shape == "box":
        w = (np.abs(d) <= width / 2).astype(np.float32)
    else:
        w = np.exp(-0.5 * (d / (width / 2)) ** 2).astype(np.float32)
    return jnp.asarray(w)


def _ring_inputs(f0, f, window):
    f0 = check_image("f0", f0, ndim=(1,))
    f = check_image("f", f, ndim=(1,))
    check_same_shape(("f0", "f"), f0, f)
    n = f0.shape[0]
    if window is None:
        window = jnp.ones((n,), f0.dtype)
    window = jnp.asarray(window, f0.dtype)
    if window.ndim not in (1, 2) or window.shape[-1] != n:
        raise ValueError(f"window must have shape ({n},) or (n_windows, {n}), got {window.shape}")
    return f0, f, window


def _i2a_ring_step(F0, f, window, step, s0, n):
    """One I2A step about the reference f0 shifted by s0 (one window). Returns (ds, energy).

    ``F0`` is ``rfft(f0)``: the reference and its two shifted copies are made in the Fourier
    domain, ``d = W(+D) ref - W(-D) ref = irfft(F0 e^{-i k s0} (-2 i sin(2 pi k D)))``.
    """
    k = jnp.fft.rfftfreq(n).astype(jnp.float32)
    e = jnp.exp(-2j * math.pi * k * s0)
    sd = -2j * jnp.sin(2 * math.pi * k * step)
    if n % 2 == 0:  # real Nyquist terms, as in shift_ring
        e = e.at[-1].set(jnp.cos(math.pi * s0))
        sd = sd.at[-1].set(0.0)
    ref = jnp.fft.irfft(F0 * e, n=n)
    d = jnp.fft.irfft(F0 * e * sd, n=n)
    num = jnp.sum(window * (f - ref) * d, axis=-1)
    den = jnp.sum(window * d * d, axis=-1)
    ds = 2 * step * safe_div(num, den)
    mass = jnp.sum(window, axis=-1)
    return ds, safe_div(den, mass * (2 * step) ** 2)


def i2a_ring(f0, f, *, step=1.0, window=None, iterations: int = 1, levels: int = 1) -> Estimate:
    """Shift of ring ``f`` relative to ``f0`` by image interpolation (units of ring units).

    f0, f: (N,). ``step``: reference shift D (units, > 0). ``window``: (N,) weights or
    (n_windows, N) for sector estimates (see ``ring_windows``). Returns an ``Estimate``
    whose value has shape () or (n_windows,). With ``levels`` > 1 (N divisible by
    2**(levels-1)) the shift is first found on blurred half-resolution rings.
    """
    f0, f, window = _ring_inputs(f0, f, window)
    check_positive("step", step)
    iterations = check_positive_int("iterations", iterations)
    levels = check_positive_int("levels", levels)
    n = f0.shape[0]
    if n % (2 ** (levels - 1)):
        raise ValueError(f"levels={levels} needs a ring size divisible by {2 ** (levels - 1)}, got {n}")
    if window.ndim == 2:
        return jax.vmap(lambda w: _i2a_ring(f0, f, w, step, iterations, levels))(window)
    return _i2a_ring(f0, f, window, step, iterations, levels)


def _i2a_ring(f0, f, window, step, iterations, levels) -> Estimate:
    pyr = [(f0, f, window)]
    for _ in range(levels - 1):
        a, b, w = pyr[-1]
        pyr.append((filters.downsample_ring(a), filters.downsample_ring(b), w[..., ::2] + w[..., 1::2]))
    s = jnp.zeros((), f0.dtype)
    energy = s
    for lvl in range(levels - 1, -1, -1):
        a, b, w = pyr[lvl]
        A = jnp.fft.rfft(a)
        for _ in range(iterations):
            ds, energy = _i2a_ring_step(A, b, w, step, s, a.shape[-1])
            s = s + ds
        if lvl:
            s = 2 * s
    return Estimate(s, energy)


def gradient_ring(f0, f, *, window=None) -> Estimate:
    """Shift by the gradient scheme, ``u = -sum Psi f_t f_x / sum Psi f_x^2`` (units/frame).

    Spatial derivative by central differences of ``(f0 + f) / 2`` (circular). Accurate for
    shifts well under the texture's shortest half period; see ``i2a_ring`` for larger.
    """
    f0, f, window = _ring_inputs(f0, f, window)
    m = 0.5 * (f0 + f)
    fx = 0.5 * (jnp.roll(m, -1) - jnp.roll(m, 1))
    ft = f - f0
    if window.ndim == 2:
        fx, ft = fx[None, :], ft[None, :]
    num = -jnp.sum(window * ft * fx, axis=-1)
    den = jnp.sum(window * fx * fx, axis=-1)
    return Estimate(safe_div(num, den), safe_div(den, jnp.sum(window, axis=-1)))


LANCZOS_RADIUS = 6


def _support(window, n):
    """Static (start, length) of the circularly contiguous support of a concrete window."""
    w = np.asarray(window) != 0
    if not w.any():
        raise ValueError("window must have at least one non-zero weight")
    if w.all():
        return 0, n
    start = int(np.flatnonzero(w & ~np.roll(w, 1))[0])
    length = int(w.sum())
    if not np.roll(w, -start)[:length].all():
        raise ValueError("i2a_ring_local needs windows whose non-zero weights are contiguous on the ring")
    return start, length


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


def i2a_ring_local(f0, f, *, window, step=1.0, iterations: int = 4, initial=0.0, max_shift: float = 4.0) -> Estimate:
    """Sector shifts of ring ``f`` relative to ``f0`` by iterated I2A, computed locally.

    The same estimate as ``i2a_ring(f0, f, window=..., iterations=...)`` (shifts in ring
    units, ``f(i) = f0(i - s)``), but the shifted references are interpolated only over
    each window's support with a Lanczos kernel (radius ``LANCZOS_RADIUS``) instead of by
    FFTs of the whole ring: for sectors a few tens of units wide this is several times
    cheaper, which matters inside closed-loop rollouts.

    ``window``: concrete (N,) or (n_windows, N) weights whose non-zero entries are
    contiguous on the ring (``ring_windows(..., shape="box")``). ``initial``: () or
    (n_windows,) starting shift (e.g. a known rotation, any size); the returned value is
    the total shift. The estimate may move at most ``max_shift`` units (static) away from
    ``initial``; a traced ``step`` is assumed to be at most 2 units. Accurate on rings
    low-pass filtered over a few units (``blur_ring`` sigma >= 1).
    """
    f0 = check_image("f0", f0, ndim=(1,))
    f = check_image("f", f, ndim=(1,))
    check_same_shape(("f0", "f"), f0, f)
    check_positive("step", step)
    iterations = check_positive_int("iterations", iterations)
    check_positive("max_shift", max_shift)
    n = f0.shape[0]
    try:
        wins = np.asarray(window, np.float32)
    except (TypeError, jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
        raise ValueError("i2a_ring_local needs a concrete window (its support is static)") from None
    single = wins.ndim == 1
    wins = np.atleast_2d(wins)
    if wins.ndim != 2 or wins.shape[-1] != n:
        raise ValueError(f"window must have shape ({n},) or (n_windows, {n}), got {wins.shape}")
    W = wins.shape[0]
    init = jnp.broadcast_to(jnp.asarray(initial, jnp.float32), (W,))
    # taps must reach |s - k0| + step + the kernel's radius (k0: initial rounded)
    step_bound = 2.0 if isinstance(step, jax.core.Tracer) else float(step)
    M = int(math.ceil(max_shift + 0.5 + step_bound)) + LANCZOS_RADIUS
    taps = np.arange(-M, M + 1)
    supports = [_support(w, n) for w in wins]
    L = max(length for _, length in supports)
    if L + 2 * M > 2 * n:
        raise ValueError(f"max_shift {max_shift} is too large for windows of {L} units on a ring of {n}")
    # the integer part of the initial shift realigns the reference (one contiguous slice per
    # window); the rest is interpolated: seg[w, j] = f0[(a_w - M - k0_w + j) mod n]
    k0 = jnp.round(jax.lax.stop_gradient(init)).astype(jnp.int32)
    start = jnp.mod(jnp.asarray([a for a, _ in supports], jnp.int32) - M - k0, n)
    f0x, fx = jnp.concatenate([f0, f0, f0[:L + 2 * M]]), jnp.concatenate([f, f[:L]])
    seg = jnp.stack([jax.lax.dynamic_slice_in_dim(f0x, start[w], L + 2 * M) for w in range(W)])
    # _tap_corr(k, seg)[w, i] = sum_j k[w, j] f0(a_w + i - taps[j] - k0_w)
    fw = jnp.stack([fx[a:a + L] for a, _ in supports])
    ww = jnp.asarray(np.stack([np.roll(w, -a)[:L] * (np.arange(L) < length) for w, (a, length) in zip(wins, supports)]))
    mass = jnp.sum(ww, axis=-1)
    s = init
    energy = jnp.zeros_like(s)
    for _ in range(iterations):
        r = jnp.clip(s - k0, -max_shift - 0.5, max_shift + 0.5)[:, None]  # (W, 1) about k0
        k_ref = _lanczos_taps(taps, r)  # (W, T)
        k_d = _lanczos_taps(taps, r + step) - _lanczos_taps(taps, r - step)
        ref = _tap_corr(k_ref, seg)
        d = _tap_corr(k_d, seg)
        num = _sum_unrolled(ww * (fw - ref) * d)
        den = _sum_unrolled(ww * d * d)
        s = s + 2 * step * safe_div(num, den)
        energy = safe_div(den, mass * (2 * step) ** 2)
    return Estimate(s[0], energy[0]) if single else Estimate(s, energy)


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


@_tap_corr.defjvp
def _tap_corr_jvp(primals, tangents):
    k, seg = primals
    dk, dseg = tangents
    hi = jax.lax.Precision.HIGHEST
    d_k = jnp.einsum("wj,jwl->wl", dk, _tap_rows(seg, k.shape[-1]), precision=hi)
    # sum_j k[w, j] dseg[w, i + T - 1 - j]: a convolution with the taps reversed, one group
    # a window
    W = k.shape[0]
    d_seg = jax.lax.conv_general_dilated(dseg[None], k[:, None, ::-1], (1,), "VALID",
                                         dimension_numbers=("NCH", "OIH", "NCH"),
                                         feature_group_count=W, precision=hi)[0]
    return _tap_corr(k, seg), d_k + d_seg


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


# --------------------------------------------------------------------------- 2-D images

@dataclasses.dataclass(frozen=True)
class Deformation:
    """An affine motion field, ``u(x) = p * (L @ (x - c) + t)`` for amount ``p``.

    ``L`` (2x2) and ``t`` (2,) act on ``(x, y)`` pixel offsets from the window centre
    ``c``. ``translation`` deformations scale with image resolution (pixels), linear ones
    do not. ``default_step`` is the reference amount used when ``steps`` is not given:
    1 px, or for linear fields a displacement of 1 px at ``1 / default_step`` px out.
    """

    name: str
    L: tuple[tuple[float, float], tuple[float, float]]
    t: tuple[float, float]

    @property
    def translation(self) -> bool:
        return self.L == ((0.0, 0.0), (0.0, 0.0))


TX = Deformation("tx", ((0.0, 0.0), (0.0, 0.0)), (1.0, 0.0))
TY = Deformation("ty", ((0.0, 0.0), (0.0, 0.0)), (0.0, 1.0))
COMPRESSION = Deformation("compression", ((1.0, 0.0), (0.0, 0.0)), (0.0, 0.0))  # du/dx
SHEAR = Deformation("shear", ((0.0, 1.0), (0.0, 0.0)), (0.0, 0.0))  # du/dy
EXPANSION = Deformation("expansion", ((1.0, 0.0), (0.0, 1.0)), (0.0, 0.0))  # divergence
ROTATION = Deformation("rotation", ((0.0, -1.0), (1.0, 0.0)), (0.0, 0.0))  # rad, clockwise on screen (y down)
DEFORMATIONS = {d.name: d for d in (TX, TY, COMPRESSION, SHEAR, EXPANSION, ROTATION)}


def _defs(deformations) -> tuple[Deformation, ...]:
    out = []
    for d in deformations:
        if isinstance(d, str):
            if d not in DEFORMATIONS:
                raise ValueError(f"unknown deformation {d!r}; allowed: {sorted(DEFORMATIONS)}")
            d = DEFORMATIONS[d]
        if not isinstance(d, Deformation):
            raise ValueError(f"deformations must be Deformation objects or names, got {d!r}")
        out.append(d)
    if not out:
        raise ValueError("deformations must name at least one deformation")
    return tuple(out)


def _affine(defs, p):
    """Linear part M = I + sum p_k L_k (2x2) and translation t = sum p_k t_k (2,)."""
    L = jnp.asarray([d.L for d in defs], jnp.float32)  # (k, 2, 2)
    T = jnp.asarray([d.t for d in defs], jnp.float32)  # (k, 2)
    M = jnp.eye(2, dtype=jnp.float32) + jnp.einsum("k,kij->ij", p, L)
    return M, jnp.einsum("k,ki->i", p, T)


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


def warp_points(f0, defs, p, X, center):
    """``W(p) f0`` at points X (n, 2): the pattern moved by the affine field ``p``."""
    M, t = _affine(defs, p)
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    det = jnp.where(jnp.abs(det) < 1e-6, 1e-6, det)
    Minv = jnp.stack([jnp.stack([M[1, 1], -M[0, 1]]), jnp.stack([-M[1, 0], M[0, 0]])]) / det
    rel = X - center[None, :] - t[None, :]
    src = rel @ Minv.T + center[None, :]
    return bilinear(f0, src[:, 0], src[:, 1])


def _i2a_points(f0, fvals, X, psi, center, defs, steps, p0, iterations, max_update=None):
    """I2A at points X (n, 2) with weights psi (n,) about ``center`` (2,), starting at p0.

    ``max_update``: if given, each iteration moves every parameter by at most that many
    reference steps (the interpolation holds only near the references)."""
    k = len(defs)
    eye = jnp.eye(k, dtype=jnp.float32)
    p = p0
    energy = jnp.zeros((), jnp.float32)
    for _ in range(iterations):
        ref, ok0 = warp_points(f0, defs, p, X, center)
        ds, oks = [], ok0
        for j in range(k):
            plus, okp = warp_points(f0, defs, p + steps[j] * eye[j], X, center)
            minus, okm = warp_points(f0, defs, p - steps[j] * eye[j], X, center)
            ds.append(plus - minus)
            oks = oks & okp & okm
        D = jnp.stack(ds, -1)  # (n, k)
        w = psi * oks
        A = jnp.einsum("n,ni,nj->ij", w, D, D)
        b = 2 * jnp.einsum("n,n,ni->i", w, fvals - ref, D)
        dp = ridge_solve(A, b)
        if max_update is not None:
            dp = jnp.clip(dp, -max_update, max_update)
        p = p + steps * dp
        mass = jnp.sum(w)
        energy = safe_div(jnp.trace(A) / k, mass)
    return p, energy


def _steps(defs, steps, shape):
    if steps is None:
        half = max(shape) / 2.0
        return jnp.asarray([1.0 if d.translation else 1.0 / half for d in defs], jnp.float32)
    s = jnp.asarray(steps, jnp.float32).reshape(-1)
    if s.shape[0] != len(defs):
        raise ValueError(f"steps must have one entry per deformation ({len(defs)}), got {s.shape[0]}")
    check_positive("steps", steps)
    return s


def _grid(H, W):
    yy, xx = jnp.meshgrid(jnp.arange(H, dtype=jnp.float32), jnp.arange(W, dtype=jnp.float32), indexing="ij")
    return jnp.stack([xx.reshape(-1), yy.reshape(-1)], -1)


def _pyramid(f0, f, levels):
    pyr = [(f0, f)]
    for _ in range(levels - 1):
        a, b = pyr[-1]
        if min(a.shape) < 8:
            raise ValueError(f"levels={levels} is too many for an image of shape {f0.shape}")
        pyr.append((filters.downsample_image(a), filters.downsample_image(b)))
    return pyr


def i2a(f0, f, *, deformations: Sequence = (TX, TY), steps=None, window=None, iterations: int = 1,
        levels: int = 1) -> Estimate:
    """Global k-parameter image interpolation between 2-D images ``f0`` and ``f`` (H, W).

    ``deformations``: ``Deformation`` objects or names (``tx``, ``ty``, ``compression``,
    ``shear``, ``expansion``, ``rotation``) about the image centre. ``steps``: reference
    amounts (defaults per ``Deformation``). ``window``: (H, W) weights (default: uniform).
    Points whose warped references fall outside the image get no weight. Returns the
    amounts (k,) in the order given (translations in pixels) and the texture energy.
    """
    f0 = check_image("f0", f0, ndim=(2,))
    f = check_image("f", f, ndim=(2,))
    check_same_shape(("f0", "f"), f0, f)
    defs = _defs(deformations)
    iterations = check_positive_int("iterations", iterations)
    levels = check_positive_int("levels", levels)
    H, W = f0.shape
    st = _steps(defs, steps, (H, W))
    if window is not None:
        window = jnp.asarray(window, jnp.float32)
        if window.shape != (H, W):
            raise ValueError(f"window must have the image's shape {(H, W)}, got {window.shape}")
    scale = jnp.asarray([2.0 if d.translation else 1.0 for d in defs], jnp.float32)
    p = jnp.zeros(len(defs), jnp.float32)
    energy = jnp.zeros((), jnp.float32)
    pyr = _pyramid(f0, f, levels)
    for lvl in range(levels - 1, -1, -1):
        a, b = pyr[lvl]
        h, w = a.shape
        X = _grid(h, w)
        psi = jnp.ones(h * w) if window is None else _resize_window(window, lvl).reshape(-1)
        center = jnp.asarray([(w - 1) / 2, (h - 1) / 2], jnp.float32)
        p, energy = _i2a_points(a, b.reshape(-1), X, psi, center, defs, st, p, iterations)
        if lvl:
            p = p * scale
    return Estimate(p, energy)


def _resize_window(window, lvl):
    for _ in range(lvl):
        window = window[::2, ::2]
    return window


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


def _interp_axis(img, taps, k, axis, start, count, stride):
    """``out[j] = sum_m k[m] img[start + stride * j - taps[m]]`` along ``axis`` (static slices)."""
    out = None
    for j, m in enumerate(taps):
        lo = start - int(m)
        sl = jax.lax.slice_in_dim(img, lo, lo + stride * (count - 1) + 1, stride, axis=axis)
        term = k[j] * sl
        out = term if out is None else out + term
    return out


def i2a_translation(f0, f, *, window=None, iterations: int = 2, max_shift: float = 2.0,
                    radius: int = LANCZOS_RADIUS, stride: int = 1) -> Estimate:
    """Global translation (tx, ty) between 2-D images ``f0`` and ``f`` (H, W) by iterated I2A.

    The first iteration is plain I2A with a reference step of 1 px (the references are
    ``f0`` shifted by whole pixels: no interpolation). Each further iteration warps ``f0``
    by the estimate with a separable Lanczos filter (``radius`` taps each side) of static
    slices, no per-pixel gathers and no bilinear bias, and solves for the remainder with
    the references' limit for a vanishing step (the warped image's exact derivatives):
    Gauss-Newton, so two iterations reach ~1e-3 px on smooth textures.

    The sums run over every ``stride``-th pixel in each direction (static; 1: all), which
    divides the cost by about ``stride**2`` for the same model. Translations may reach
    ``max_shift`` px (static); pixels within ``ceil(max_shift) + radius + 1`` of the border
    carry no weight. ``window``: optional (H, W) weights. Returns ``(tx, ty)`` in pixels
    (the pattern moved right / down) and the texture energy (0 for a textureless view,
    where the estimate is a finite 0, also in gradients).
    """
    f0 = check_image("f0", f0, ndim=(2,))
    f = check_image("f", f, ndim=(2,))
    check_same_shape(("f0", "f"), f0, f)
    iterations = check_positive_int("iterations", iterations)
    check_positive("max_shift", max_shift)
    radius = check_positive_int("radius", radius)
    stride = check_positive_int("stride", stride)
    H, W = f0.shape
    M = int(math.ceil(max_shift)) + radius
    if min(H, W) <= 2 * M + 4:
        raise ValueError(f"images of shape {(H, W)} are too small for max_shift={max_shift} and radius={radius} "
                         f"(need more than {2 * M + 4} px each way)")
    # sample grid: x = M + 1 + stride * j < W - M - 1 (likewise y)
    x0 = y0 = M + 1
    nx, ny = (W - 2 * M - 3) // stride + 1, (H - 2 * M - 3) // stride + 1

    def grid(img, dy=0, dx=0):
        return jax.lax.slice(img, (y0 + dy, x0 + dx), (y0 + dy + stride * (ny - 1) + 1, x0 + dx + stride * (nx - 1) + 1),
                             (stride, stride))

    if window is not None:
        window = jnp.asarray(window, jnp.float32)
        if window.shape != (H, W):
            raise ValueError(f"window must have the image's shape {(H, W)}, got {window.shape}")
        wc = grid(window)
    else:
        wc = None
    taps = np.arange(-M, M + 1)
    fc = grid(f)
    mass = jnp.sum(wc) if wc is not None else float(nx * ny)
    p = jnp.zeros(2, jnp.float32)
    energy = jnp.zeros((), jnp.float32)
    for it in range(iterations):
        if it == 0:  # p = 0: plain I2A, the references are f0 shifted by one pixel
            r = grid(f0)
            dx = grid(f0, 0, -1) - grid(f0, 0, 1)  # W(p + e_x) - W(p - e_x)
            dy = grid(f0, -1, 0) - grid(f0, 1, 0)
        else:
            # refinement about p: the warped reference and its exact derivatives (the limit
            # of I2A's reference differences for a vanishing step, scaled to a 1 px step:
            # d = 2 dW/dp), by separable Lanczos filters and their derivatives
            pc = jnp.clip(p, -max_shift, max_shift)
            def kfun(q):  # Lanczos weights normalised to unit sum (no DC gain error)
                k = _lanczos_taps(taps, q.reshape(1, 1), radius)[0]
                return k / jnp.sum(k)

            kx, dkx = jax.jvp(kfun, (pc[0],), (jnp.ones(()),))
            ky, dky = jax.jvp(kfun, (pc[1],), (jnp.ones(()),))
            # vertical pass first: it reads only the sampled rows' neighbourhoods, whole rows
            # at a time (contiguous); the horizontal pass then runs on ny rows only
            cols = f0[:, x0 - M:x0 + stride * (nx - 1) + M + 1]  # the columns the taps reach
            gy = _interp_axis(cols, taps, ky, 0, y0, ny, stride)
            gdy = _interp_axis(cols, taps, dky, 0, y0, ny, stride)
            r = _interp_axis(gy, taps, kx, 1, M, nx, stride)
            dx = 2 * _interp_axis(gy, taps, dkx, 1, M, nx, stride)
            dy = 2 * _interp_axis(gdy, taps, kx, 1, M, nx, stride)
        e = fc - r
        dxw, dyw = (dx, dy) if wc is None else (wc * dx, wc * dy)
        S = jnp.sum(jnp.stack([dxw * dx, dxw * dy, dyw * dy, dxw * e, dyw * e]), axis=(-2, -1))
        delta, diag = _ridge_solve2(S[0], S[1], S[2], 2 * S[3], 2 * S[4])
        p = p + delta
        energy = safe_div(diag, mass)
    return Estimate(p, energy)


# a patch's I2A moves at most this many reference steps an iteration: patches that straddle
# an occlusion edge or see little texture can otherwise jump by thousands of pixels
_PATCH_MAX_UPDATE = 2.0


def flow_field(f0, f, *, patch: int = 8, stride: int | None = None, deformations: Sequence = (TX, TY),
               steps=None, iterations: int = 2, levels: int = 1) -> Estimate:
    """Local motion in square patches of a 2-D image by I2A.

    Patches are ``patch`` px wide, ``stride`` px apart (default ``patch``); each uses a
    smooth (raised-cosine) window and warps the whole image, so motions larger than a
    patch are recovered with ``levels``. Each iteration moves a patch's parameters by at most
    two reference steps (a trust region: the interpolation holds only near the references),
    so a patch moves at most ``2 * iterations`` steps a level. Returns values (Py, Px, k) and
    confidence (Py, Px); patch centres are at ``patch_centers``.
    """
    f0 = check_image("f0", f0, ndim=(2,))
    f = check_image("f", f, ndim=(2,))
    check_same_shape(("f0", "f"), f0, f)
    patch = check_positive_int("patch", patch, minimum=2)
    stride = patch if stride is None else check_positive_int("stride", stride)
    H, W = f0.shape
    if patch > min(H, W):
        raise ValueError(f"patch ({patch}) must not exceed the image size {(H, W)}")
    defs = _defs(deformations)
    iterations = check_positive_int("iterations", iterations)
    levels = check_positive_int("levels", levels)
    st = _steps(defs, steps, (patch, patch))
    oy, ox = patch_origins(H, W, patch, stride)
    k = len(defs)
    scale = jnp.asarray([2.0 if d.translation else 1.0 for d in defs], jnp.float32)
    pyr = _pyramid(f0, f, levels)
    origins = jnp.asarray(np.stack(np.meshgrid(oy, ox, indexing="ij"), -1).reshape(-1, 2), jnp.float32)
    p = jnp.zeros((origins.shape[0], k), jnp.float32)
    energy = jnp.zeros(origins.shape[0], jnp.float32)
    for lvl in range(levels - 1, -1, -1):
        a, b = pyr[lvl]
        sz = max(2, patch >> lvl)
        g = jnp.arange(sz, dtype=jnp.float32)
        win1 = 0.5 - 0.5 * jnp.cos(2 * math.pi * (g + 0.5) / sz)
        psi = (win1[:, None] * win1[None, :]).reshape(-1)
        local = jnp.stack(jnp.meshgrid(g, g, indexing="xy"), -1).reshape(-1, 2)  # (x, y)

        def one(origin, p0, a=a, b=b, local=local, psi=psi, sz=sz, lvl=lvl):
            o = origin[::-1] / (2 ** lvl)  # (x, y) of the patch's top-left at this level
            X = local + o[None, :]
            fv, _ = bilinear(b, X[:, 0], X[:, 1])
            center = o + (sz - 1) / 2
            return _i2a_points(a, fv, X, psi, center, defs, st, p0, iterations, max_update=_PATCH_MAX_UPDATE)

        p, energy = jax.vmap(one)(origins, p)
        if lvl:
            p = p * scale[None, :]
    return Estimate(p.reshape(len(oy), len(ox), k), energy.reshape(len(oy), len(ox)))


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


def median3x3(field):
    """3x3 median of a field (Py, Px, ...) over its first two axes, edges replicated.

    Removes isolated outliers of a patch flow field (a patch straddling an occlusion edge
    or seeing almost no texture) while keeping motion boundaries; differentiable almost
    everywhere (the gradient flows to the element that is the median).
    """
    field = jnp.asarray(field)
    if field.ndim < 2:
        raise ValueError(f"field must have at least 2 axes (Py, Px, ...), got shape {field.shape}")
    Py, Px = field.shape[:2]
    # the trailing axes folded into the columns (a free reshape): a neighbour in x is C
    # columns away, and the exchange network runs vectorised along the rows, no transpose
    C = int(np.prod(field.shape[2:], dtype=int))
    g = field.reshape(Py, Px * C)
    pad = jnp.concatenate([g[:1], g, g[-1:]], 0)
    pad = jnp.concatenate([pad[:, :C], pad, pad[:, -C:]], 1)
    # sort each vertical triple once; the median of the 3x3 is then the median of the
    # largest low, the median of the middles and the smallest high of three columns
    lo, mid, hi = _sort3(pad[:-2], pad[1:-1], pad[2:])  # (Py, (Px + 2) C)
    col = lambda a, j: a[:, j * C:j * C + Px * C]  # noqa: E731
    big_lo = _max(_max(col(lo, 0), col(lo, 1)), col(lo, 2))
    small_hi = _min(_min(col(hi, 0), col(hi, 1)), col(hi, 2))
    med = _median3(big_lo, _median3(col(mid, 0), col(mid, 1), col(mid, 2)), small_hi)
    return med.reshape(field.shape)


# compare-and-select exchanges: XLA's NaN-aware min/max cost several times more here
def _min(a, b):
    return jnp.where(a < b, a, b)


def _max(a, b):
    return jnp.where(a < b, b, a)


def _sort3(a, b, c):
    a, b = _min(a, b), _max(a, b)
    b, c = _min(b, c), _max(b, c)
    a, b = _min(a, b), _max(a, b)
    return a, b, c


def _median3(a, b, c):
    return _max(_min(a, b), _min(_max(a, b), c))


def flow_translation(f0, f, *, patch: int = 8, stride: int | None = None, levels: int = 1,
                     iterations: int = 2, post: Callable | None = median3x3) -> Estimate:
    """Local translation in square patches of a 2-D image by integer-reference I2A.

    A fast alternative to ``flow_field`` for translation fields: on each pyramid level
    (coarsest first) and iteration, each patch's reference is ``f0`` moved by the current
    estimate rounded to whole pixels, and plain I2A with a 1 px reference step (references
    one more pixel either way) solves for the remainder, which is then under a pixel, where
    plain I2A is accurate. No interpolation. The first iteration (zero estimate) works on
    whole-image products summed over patches by strided slices, on every other row and
    column when more iterations follow and the patch grid is even (it only chooses the
    integer references then: measured, the final error is unchanged); later iterations
    gather each patch's neighbourhood as runs of the flattened image (a window row whose
    run would start before the image's first pixel or end after its last, at two corners,
    is left out). ``post`` is applied to the field: ``median3x3`` (default: isolated outliers at
    occlusion edges and textureless patches replaced by their neighbours' median; on the
    rendered benchmark scene it lowers the mean error from 0.20 to 0.17 px), another
    function of a (Py, Px, 2) field, or None. Patches and centres are those of
    ``flow_field`` (``patch_centers``); ``patch`` and ``stride`` must be divisible by
    ``2**(levels-1)``. Motions up to about 1.5 px per iteration (more with ``levels=2``).
    Returns values (Py, Px, 2) = (u, v) in pixels (the pattern moved right / down) and the
    texture energy (Py, Px) of each patch itself; a textureless patch gives a finite
    estimate (0, or its neighbours' median) with zero confidence.
    """
    f0 = check_image("f0", f0, ndim=(2,))
    f = check_image("f", f, ndim=(2,))
    check_same_shape(("f0", "f"), f0, f)
    patch = check_positive_int("patch", patch, minimum=2)
    stride = patch if stride is None else check_positive_int("stride", stride)
    levels = check_positive_int("levels", levels)
    iterations = check_positive_int("iterations", iterations)
    if post is not None and not callable(post):
        raise TypeError(f"post must be a function of the (Py, Px, 2) field (e.g. median3x3) or None, got {post!r}")
    H, W = f0.shape
    if patch > min(H, W):
        raise ValueError(f"patch ({patch}) must not exceed the image size {(H, W)}")
    q = 2 ** (levels - 1)
    if patch % q or stride % q or patch // q < 2:
        raise ValueError(f"patch ({patch}) and stride ({stride}) must be divisible by 2**(levels-1) = {q}, "
                         f"with patches of at least 2 px on the coarsest level")
    oy, ox = patch_origins(H, W, patch, stride)
    Py, Px = len(oy), len(ox)
    pyr = [(f0, f)]
    for _ in range(levels - 1):
        a, b = pyr[-1]
        h2, w2 = a.shape[0] // 2 * 2, a.shape[1] // 2 * 2  # 2x2 block means
        pyr.append(tuple(x[:h2, :w2].reshape(h2 // 2, 2, w2 // 2, 2).mean(axis=(1, 3)) for x in (a, b)))
    # patches flattened on the trailing axis (P = Py * Px): every per-patch operation is
    # then vectorised over P
    oyf, oxf = np.repeat(oy, Px), np.tile(ox, Py)
    p = None  # (2, P) = (u, v) at the current level
    for lvl in range(levels - 1, -1, -1):
        a, b = pyr[lvl]
        h, w = a.shape
        sz = patch >> lvl
        oyl, oxl = oyf >> lvl, oxf >> lvl
        fb = None
        ext = np.arange(-1, sz + 1)
        for it in range(iterations):
            if p is None:
                # with more iterations to come, this one only picks the integer references:
                # every other pixel does (when the patch grid allows)
                sub = 2 if (iterations > 1 and sz % 2 == 0 and ((oy >> lvl) % 2 == 0).all()
                            and ((ox >> lvl) % 2 == 0).all()) else 1
                p, energy = _translation_whole(a, b, oy >> lvl, ox >> lvl, sz, sub)
                continue
            if fb is None:  # (sz, P, sz) patches of f, once per level
                if stride == patch:  # patches tile the image: a reshape and a row permutation
                    fb = b[:Py * sz, :Px * sz].reshape(Py, sz, Px * sz).transpose(1, 0, 2).reshape(sz, Py * Px, sz)
                else:
                    fb = _gather_runs(b, jnp.asarray(oyl + np.arange(sz)[:, None]), jnp.asarray(oxl))[0]
            k = jnp.round(jax.lax.stop_gradient(p)).astype(jnp.int32)
            ry = ext[:, None] + oyl[None, :] - k[1][None, :]  # (sz+2, P) rows of f0
            rx = ext[:, None] + oxl[None, :] - k[0][None, :]
            # windows as (row, patch, column): columns minor, no transpose anywhere
            N, intact = _gather_runs(a, ry, rx[0])  # (sz+2, P, sz+2)
            oky = ((ry >= 0) & (ry < h) & intact).astype(jnp.float32)
            okx = ((rx >= 0) & (rx < w)).astype(jnp.float32)
            # a pixel counts where it and its four neighbours are inside f0: separable weights
            wy = oky[:-2] * oky[1:-1] * oky[2:]  # (sz, P) per window row
            wx = (okx[:-2] * okx[1:-1] * okx[2:]).T  # (P, sz) per window column
            dx = N[1:-1, :, :-2] - N[1:-1, :, 2:]  # W(k + e_x) f0 - W(k - e_x) f0
            dy = N[:-2, :, 1:-1] - N[2:, :, 1:-1]
            e = fb - N[1:-1, :, 1:-1]
            # sums over a window's rows first (row weights inside, vectorised along its
            # columns), then over its columns by a small dot each (a dot is not fused with
            # its producer, which keeps the row sums vectorised; measured: as fast as one
            # stacked sum on one frame and 5 % faster batched, 2x faster than reducing
            # inside the products' loop)
            q = (dx * dx, dx * dy, dy * dy, dx * e, dy * e)
            ones = jnp.ones((sz,), jnp.float32)
            a11, a12, a22, b1, b2 = (jnp.dot(_tree_add([wy[i][:, None] * x[i] for i in range(sz)]) * wx, ones) for x in q)
            m = jnp.sum(wy, 0) * jnp.sum(wx, 1)
            delta, diag = _ridge_solve2(a11, a12, a22, 2 * b1, 2 * b2)
            p = k.astype(jnp.float32) + jnp.clip(delta, -1.5, 1.5).T
            energy = safe_div(diag, m)
        if lvl:
            p = 2 * p
    value = p.T.reshape(Py, Px, 2)
    if post is not None:
        value = post(value)
    return Estimate(value, energy.reshape(Py, Px))


def _gather_runs(a, ry, x0):
    """``out[i, p, j] = a[ry[i, p], x0[p] + j]``, (n, P, n) for ``ry`` (n, P), and where
    that run is intact: one gather of contiguous runs of the flattened image (several
    times faster here than an index per element, and no padded copy of the image).

    A run with columns outside the image reads the neighbouring row's pixels there (the
    caller masks those columns); rows outside the image are clamped (masked too). A run
    that would start before the image's first pixel or end after its last (the corners)
    is shifted, and reported as not intact (False) in the second result (n, P).
    """
    h, w = a.shape
    n = ry.shape[0]
    start = jnp.clip(ry, 0, h - 1) * w + x0[None, :]
    lo = jnp.clip(start, 0, h * w - n)
    dnums = jax.lax.GatherDimensionNumbers(offset_dims=(2,), collapsed_slice_dims=(), start_index_map=(0,))
    g = jax.lax.gather(a.reshape(-1), lo[..., None], dnums, slice_sizes=(n,), mode="clip")
    return g, lo == start


def _translation_whole(a, b, oy, ox, sz, step=1):
    """First integer-reference I2A iteration (zero estimate) of ``flow_translation``:
    products over the image's interior (where all four neighbours exist), summed over each
    patch by strided slices (no gather, no padded copy). ``step=2`` uses every other row
    and column only (a quarter of the work: enough when the estimate only chooses the next
    iteration's integer reference; needs even origins and patch size). Returns the
    estimate (2, P) and the texture energy (P,) per sample."""
    s_ = slice(None, None, step)
    dx = (a[1:-1, :-2] - a[1:-1, 2:])[s_, s_]  # sample (r, c) is pixel (1 + step r, 1 + step c)
    dy = (a[:-2, 1:-1] - a[2:, 1:-1])[s_, s_]
    e = (b[1:-1, 1:-1] - a[1:-1, 1:-1])[s_, s_]
    # first sample of each patch (pixels o .. o + sz - 1), and samples per patch
    fy, fx = -((1 - oy) // step), -((1 - ox) // step)
    n = -(-sz // step)
    # rows of each patch by strided slices (contiguous, vectorised), then its columns
    rows = jnp.stack([_box_sums(x, fy, n, 0) for x in (dx * dx, dx * dy, dy * dy, dx * e, dy * e)])
    a11, a12, a22, b1, b2 = _box_sums(rows, fx, n, 2).reshape(5, -1)
    delta, diag = _ridge_solve2(a11, a12, a22, 2 * b1, 2 * b2)
    cnt = lambda f, L: np.clip(f + n, 0, L) - np.clip(f, 0, L)  # noqa: E731
    mass = (cnt(fy, dx.shape[0])[:, None] * cnt(fx, dx.shape[1])[None, :]).reshape(-1).astype(np.float32)
    return jnp.clip(delta, -1.5, 1.5).T, safe_div(diag, jnp.asarray(mass))


def patch_origins(H: int, W: int, patch: int, stride: int):
    """Top-left (row, column) of each patch of ``flow_field``: two int arrays."""
    return np.arange(0, H - patch + 1, stride), np.arange(0, W - patch + 1, stride)


def patch_centers(H: int, W: int, patch: int, stride: int | None = None):
    """Centres (x, y) in pixels of ``flow_field``'s patches: arrays (Px,), (Py,)."""
    oy, ox = patch_origins(H, W, patch, patch if stride is None else stride)
    return ox + (patch - 1) / 2, oy + (patch - 1) / 2


def _correlate_sep(img, kx, ky):
    """``out(c) = sum_t kx(tx) ky(ty) img(c + t)``, kernels (2r+1,), edges replicated."""
    r = (kx.shape[0] - 1) // 2
    H, W = img.shape
    p = jnp.pad(img, r, mode="edge")
    rows = sum(kx[i] * p[:, i:i + W] for i in range(2 * r + 1))
    return sum(ky[i] * rows[i:i + H, :] for i in range(2 * r + 1))


def gradient_flow(f0, f, *, sigma=1.5, stride: int | None = None, local: bool = False) -> Estimate:
    """Translation (u, v) px/frame by the generalised gradient scheme (Srinivasan 1990).

    Windows that vanish at their edges, ``w1 = G``, ``w2 = G x / s``, ``w3 = G y / s``
    (Gaussian ``G`` of width ``sigma`` px), are placed on a grid ``stride`` px apart
    (default ``2 * sigma``) away from the borders. For each window ``F_i = sum w_i f``,
    ``Gx_i = sum (dw_i/dx) f`` and ``Gy_i = sum (dw_i/dy) f``; translation gives
    ``F_i(f) - F_i(f0) = u Gx_i + v Gy_i`` (integration by parts), so only the windows'
    derivatives are needed, never the image's. ``local=False`` solves one least-squares
    system over every window (global motion, value (2,)); ``local=True`` solves each
    grid position's three equations (value (Gy, Gx, 2), confidence (Gy, Gx)). Accurate for
    motions under about ``sigma / 2`` px; use ``i2a`` for larger.
    """
    f0 = check_image("f0", f0, ndim=(2,))
    f = check_image("f", f, ndim=(2,))
    check_same_shape(("f0", "f"), f0, f)
    check_positive("sigma", sigma)
    try:
        sig_static = float(sigma)
    except (TypeError, jax.errors.ConcretizationTypeError):
        raise ValueError("gradient_flow needs a concrete sigma (it sets the window layout)") from None
    r = max(1, int(math.ceil(3 * sig_static)))
    stride = max(1, int(round(2 * sig_static))) if stride is None else check_positive_int("stride", stride)
    H, W = f0.shape
    if H <= 2 * r or W <= 2 * r:
        raise ValueError(f"sigma={sig_static} needs an image larger than {2 * r + 1} px, got {(H, W)}")
    s = jnp.asarray(sigma, jnp.float32)
    t = jnp.arange(-r, r + 1, dtype=jnp.float32)
    g = jnp.exp(-0.5 * (t / s) ** 2)
    g = g / jnp.sum(g)
    dg = -t / (s * s) * g
    tg = t * g / s
    dtg = (g + t * dg) / s
    m = 0.5 * (f0 + f)
    df = f - f0
    ys, xs = np.arange(r, H - r, stride), np.arange(r, W - r, stride)
    pick = lambda a: a[ys][:, xs]  # noqa: E731
    # (window kernel x, y), (d/dx kernel x, y), (d/dy kernel x, y)
    wins = [((g, g), (dg, g), (g, dg)), ((tg, g), (dtg, g), (tg, dg)), ((g, tg), (dg, tg), (g, dtg))]
    dF = jnp.stack([pick(_correlate_sep(df, *w)) for w, _, _ in wins], -1)  # (Gy, Gx, 3)
    Gx = jnp.stack([pick(_correlate_sep(m, *wx)) for _, wx, _ in wins], -1)
    Gy = jnp.stack([pick(_correlate_sep(m, *wy)) for _, _, wy in wins], -1)
    Gm = jnp.stack([Gx, Gy], -1)  # (Gy, Gx, 3, 2)
    if local:
        A = jnp.einsum("abik,abil->abkl", Gm, Gm)
        bvec = jnp.einsum("abik,abi->abk", Gm, dF)
        return Estimate(ridge_solve(A, bvec), jnp.trace(A, axis1=-2, axis2=-1) / 2 * s * s)
    A = jnp.einsum("abik,abil->kl", Gm, Gm)
    bvec = jnp.einsum("abik,abi->k", Gm, dF)
    n = dF.shape[0] * dF.shape[1]
    return Estimate(ridge_solve(A, bvec), jnp.trace(A) / 2 / n * s * s)
