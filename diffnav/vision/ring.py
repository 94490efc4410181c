"""Image motion on panoramic rings: I2A by FFT references (``i2a_ring``, coarse to fine)
and by local Lanczos references (``i2a_ring_local``), sector windows and ring shifts.

Rings are (N,) arrays over azimuth, unit ``i`` at ``2 pi i / N``; a ring *shift* ``s``
(units) means the pattern moved towards higher indices: ``f(i) = f0(i - s)``. Every
estimate comes with a confidence, the texture energy behind it (zero for a textureless
view, where the estimate is a finite 0, also in gradients).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero

from rendering.checks import check_image, check_int, check_positive, check_same_shape, safe_div

from . import filters
from ._kernels import LANCZOS_RADIUS, Estimate, _lanczos_taps, _sum_unrolled, _tap_corr, flag_non_finite


#: rings' variance below which a ring counts as blank (RMS contrast 0.1 %): keeps the
#: relative texture energy finite, and zero, on a featureless view
CONTRAST_FLOOR = 1e-6


def relative_texture(energy, f0, f) -> jax.Array:
    """Texture energy relative to the rings' contrast: ``energy / (var + CONTRAST_FLOOR)``.

    ``energy`` (...,): an estimate's confidence (mean squared derivative of the reference
    in the window, intensity^2 per unit^2); ``f0``, ``f`` (..., N): the two rings it came
    from, whose variance over the whole ring (averaged) normalises it. The result (per
    unit^2) does not change when the scene's contrast does: a photograph of RMS contrast
    0.035 and a procedural texture of 0.3 give the same value for the same pattern, so a
    gate on it passes weak but real texture and still shuts a blank side (measured on
    corridor walls: textured sides 7e-3 to 10 at any lateral position, blank sides 1e-12).
    """
    var = contrast_energy(f0, f)
    var = jnp.reshape(var, jnp.shape(var) + (1,) * (jnp.ndim(energy) - jnp.ndim(var)))
    return energy / var


def contrast_energy(f0, f) -> jax.Array:
    """The rings' contrast, ``relative_texture``'s normaliser: their mean variance plus
    ``CONTRAST_FLOOR`` (intensity^2), shape ``f0.shape[:-1]``. A relative texture energy
    times it is an absolute one (e.g. ``LateralSpeeds``' relative ``energy_floor`` as
    ``i2a_ring_local``'s)."""
    return 0.5 * (jnp.var(f0, axis=-1) + jnp.var(f, axis=-1)) + CONTRAST_FLOOR


def texture_gate(energy, f0, f, min_texture) -> jax.Array:
    """A smooth gate in [0, 1): ``r^2 / (r^2 + min_texture^2)`` of the relative texture
    energy ``r = relative_texture(energy, f0, f)``: near one where there is texture of any
    contrast, zero on a blank view (a side that gives no information)."""
    r = relative_texture(energy, f0, f)
    return r * r / (r * r + jnp.asarray(min_texture, jnp.float32) ** 2)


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

def ring_windows(n_units: int, centers, width: float, *, shape: str = "gaussian") -> np.ndarray:
    """Weights (len(centers), n_units) selecting sectors of a ring, as a concrete NumPy array
    (float32; usable inside ``jit``: ``i2a_ring_local`` reads a window's support statically).

    ``centers`` and ``width`` in radians (azimuth counter-clockwise from ahead);
    ``shape="gaussian"`` has standard deviation ``width / 2``; ``"box"`` is 1 within
    ``width / 2`` of the centre. For the lateral fields: ``centers=(pi/2, -pi/2)``.
    """
    n = check_int("n_units", n_units, minimum=1)
    check_positive("width", width)
    if shape not in ("gaussian", "box", "hann"):
        raise ValueError(f"shape must be 'gaussian', 'box' or 'hann', got {shape!r}")
    az = 2 * math.pi * np.arange(n) / n
    c = np.atleast_1d(np.asarray(centers, np.float64))
    d = np.angle(np.exp(1j * (az[None, :] - c[:, None])))
    if shape == "box":
        w = (np.abs(d) <= width / 2).astype(np.float32)
    elif shape == "hann":
        w = np.where(np.abs(d) < width / 2, np.cos(math.pi * d / width) ** 2, 0.0).astype(np.float32)
    else:
        w = np.exp(-0.5 * (d / (width / 2)) ** 2).astype(np.float32)
    return w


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

def _i2a_ring_step(F0, f, window, step, s0, n, floor=0.0):
    """One I2A step about the reference f0 shifted by s0 (one window). Returns (ds, energy).
    ``floor``: the prior of no motion, texture energy per unit^2 (``i2a_ring``'s
    ``energy_floor`` at this level's units).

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
    mass = jnp.sum(window, axis=-1)
    ds = 2 * step * safe_div(num, den + floor * mass * (2 * step) ** 2)
    return ds, safe_div(den, mass * (2 * step) ** 2)

@flag_non_finite(2)
def i2a_ring(f0, f, *, step=1.0, window=None, iterations: int = 1, levels: int = 1, energy_floor=0.0) -> Estimate:
    """Shift of ring ``f`` relative to ``f0`` by image interpolation (units of ring units).

    f0, f: (N,). ``step``: reference shift D (units, > 0). ``window``: (N,) weights or
    (n_windows, N) for sector estimates (see ``ring_windows``). Returns an ``Estimate``
    whose value has shape () or (n_windows,). With ``levels`` > 1 (N divisible by
    2**(levels-1)) the shift is first found on blurred half-resolution rings.
    ``energy_floor`` (intensity^2 per unit^2 of the full ring, () or (n_windows,), may be
    traced): a prior of no motion worth a window of that texture energy, as in
    ``i2a_ring_local`` (on a level of half resolution, 4x as much per coarse unit^2, the
    same texture's energy there); 0 (default): none.
    """
    f0, f, window = _ring_inputs(f0, f, window)
    check_positive("step", step)
    iterations = check_int("iterations", iterations, minimum=1)
    levels = check_int("levels", levels, minimum=1)
    check_positive("energy_floor", energy_floor, allow_zero=True)
    n = f0.shape[0]
    if n % (2 ** (levels - 1)):
        raise ValueError(f"levels={levels} needs a ring size divisible by {2 ** (levels - 1)}, got {n}")
    floor = jnp.asarray(energy_floor, jnp.float32)
    if window.ndim == 2:
        floor = jnp.broadcast_to(floor, window.shape[:1])
        return jax.vmap(lambda w, e: _i2a_ring(f0, f, w, step, iterations, levels, e))(window, floor)
    if floor.ndim:
        raise ValueError(f"energy_floor must be a scalar for a single window, got shape {floor.shape}")
    return _i2a_ring(f0, f, window, step, iterations, levels, floor)

def _i2a_ring(f0, f, window, step, iterations, levels, floor=0.0) -> Estimate:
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
            ds, energy = _i2a_ring_step(A, b, w, step, s, a.shape[-1], floor * 4.0 ** lvl)
            s = s + ds
        if lvl:
            s = 2 * s
    return Estimate(s, energy)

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

def _unit_taps(taps, r):
    """Lanczos taps normalised to sum to one: the raw kernel's sum ripples by ~1 % with the
    fractional shift, which leaked the ring's mean into I2A's residual (an estimate that
    changed by 2.5 % when the contrast about a mean of 0.5 fell ten-fold)."""
    k = _lanczos_taps(taps, r)
    return k / jnp.sum(k, axis=-1, keepdims=True)


#: ``i2a_ring_local``'s ``derivative`` options
DERIVATIVES = ("exact", "linearised")

LINEARISED_NOTE = """Measured 2026-12-25. Cost (``diffnav bench step``, 8 robots, an empty
cache, a quiet host, two runs): a tuning step of centring 3.10-3.12x its forward
rollouts, speed 3.14-3.34x, cruise 3.53-3.69x, against 4.40x, 4.34x and 4.74x with the
exact derivative that morning (in one process, alternated: cruise 3.4-3.9x against
4.9-5.1x). Accuracy (10 blurred random
rings a shift, the largest error of the derivative by the motion, whose value is about
1): 7e-4 at 0.5 units, 5e-3 at 1, 0.029 at 2 (median 6e-4), 0.21 at 3 (median 0.012),
over 1 at 4-5, where four iterations with a reference step of 1 have not converged.
Closed loops see 1.1-2.0 units a step (the median over the ring tasks; the obstacle's
90th percentile 3.0, the moving grating's largest 2.4 at the default speeds)."""


def _local_update(s, k0, theta, *, ww, taps, max_shift):
    """One I2A iteration of ``i2a_ring_local``: the new shifts (W,) and the texture energy
    at ``s``. ``theta``: the segments, the windows' ring values, the prior, the step and
    the windows' masses."""
    seg, fw, prior, step, mass = theta
    r = jnp.clip(s - k0, -max_shift - 0.5, max_shift + 0.5)[:, None]  # (W, 1) about k0
    k_ref = _unit_taps(taps, r)  # (W, T)
    k_d = _unit_taps(taps, r + step) - _unit_taps(taps, r - step)
    ref = _tap_corr(k_ref, seg)
    d = _tap_corr(k_d, seg)
    num = _sum_unrolled(ww * (fw - ref) * d)
    den = _sum_unrolled(ww * d * d)
    return s + 2 * step * safe_div(num, den + prior), safe_div(den, mass * (2 * step) ** 2)


def _iterated(update, iterations, init, k0, theta):
    def body(_, carry):
        return update(carry[0], k0, theta)

    return jax.lax.fori_loop(0, iterations, body, (init, jnp.zeros_like(init)))


def _iterated_linearised(update, iterations, init, k0, theta):
    """``_iterated``'s value; its derivative from the last iteration's Jacobian standing for
    every iteration's (see ``i2a_ring_local``'s ``derivative``). Exact through the last
    two or three iterations instead, it measured no closer to the exact derivative (0.5-2
    units of shift: the same errors to 1e-5): what is left comes from the first iteration,
    far from the solution."""

    @jax.custom_jvp
    def run(init, k0, theta):
        return _iterated(update, iterations, init, k0, theta)

    def run_jvp(primals, tangents):
        init, k0, theta = primals
        d_init, _, d_theta = tangents
        prev = _iterated(update, iterations - 1, init, k0, theta)[0] if iterations > 1 else init
        # only the inputs a tuned number reaches (a symbolic zero, e.g. an untuned step,
        # costs nothing)
        live = [i for i, t in enumerate(d_theta) if not isinstance(t, SymbolicZero)]

        def by_live(xs):
            th = list(theta)
            for i, x in zip(live, xs):
                th[i] = x
            return update(prev, k0, tuple(th))

        out, (b, db_energy) = jax.jvp(by_live, ([theta[i] for i in live],), ([d_theta[i] for i in live],))
        _, (a, da_energy) = jax.jvp(lambda x: update(x, k0, theta), (prev,), (jnp.ones_like(prev),))
        if isinstance(d_init, SymbolicZero):
            d_init = jnp.zeros_like(init)
        # d prev and d out by the recurrence d s_j = a d s_(j-1) + b from d s_0 = d initial
        power, geo = jnp.ones_like(a), jnp.zeros_like(a)
        for _ in range(iterations - 1):
            geo = geo + power
            power = power * a
        d_prev = power * d_init + geo * b
        return out, (a * d_prev + b, db_energy + da_energy * d_prev)

    run.defjvp(run_jvp, symbolic_zeros=True)

    return run(init, k0, theta)


@flag_non_finite(2)
def i2a_ring_local(f0, f, *, window, step=1.0, iterations: int = 4, initial=0.0, max_shift: float = 4.0,
                   energy_floor=0.0, derivative: str = "exact", guess=None) -> Estimate:
    """Sector shifts of ring ``f`` relative to ``f0`` by iterated I2A, computed locally.

    The same estimate as ``i2a_ring(f0, f, window=..., iterations=...)`` (shifts in ring
    units, ``f(i) = f0(i - s)``), but the shifted references are interpolated only over
    each window's support with a Lanczos kernel (radius ``LANCZOS_RADIUS``) instead of by
    FFTs of the whole ring: for sectors a few tens of units wide this is several times
    cheaper, which matters inside closed-loop rollouts.

    ``window``: concrete (N,) or (n_windows, N) weights whose non-zero entries are
    contiguous on the ring (``ring_windows(..., shape="box")``). ``initial``: () or
    (n_windows,) starting shift (e.g. a known rotation, any size); the returned value is
    the total shift. The reference is interpolated at most ``max_shift`` units (static)
    from ``initial`` (beyond, the estimate is not to be trusted: with ``max_shift`` 2, a
    shift of 3 read 3.9); a traced ``step`` is assumed to be at most 2 units. Accurate on rings
    low-pass filtered over a few units (``blur_ring`` sigma >= 1).

    ``guess``: None (default: ``initial``) or () or (n_windows,) shifts the iterations
    start from, e.g. the previous frame's estimate (a warm start), without realigning the
    reference: ``max_shift`` still counts from ``initial``, and a guess crossing a half
    unit switches no integer choice. Near the answer, the
    iterations converge in fewer steps, and the ``"linearised"`` derivative, exact at
    convergence, holds at larger shifts.

    ``energy_floor`` (intensity^2 per unit^2, () or (n_windows,), may be traced): a prior
    of no motion worth a window of that texture energy. Each iteration's update becomes
    ``num / (den + floor)`` instead of ``num / den``, so that in faint texture (energy
    well under the floor) the shift stays near ``initial`` and its derivative bounded,
    where ``num / den`` reads noise as motion with a derivative going as 1 / energy. 0
    (default): none.

    ``derivative``: ``"exact"`` (default) differentiates through every iteration;
    ``"linearised"`` through the last one only, its Jacobian standing for every
    iteration's: with ``a`` the last update's derivative by the shift and ``b`` its
    derivative by everything else, ``d s = a^n d initial + (1 + a + ... + a^(n-1)) b``
    (``n`` iterations). That is exact where the iterates have converged (``a`` near 0: the
    fixed point's derivative) and where they hardly move (faint texture under the
    ``energy_floor``: ``a`` near 1, the floor's bounded derivative), and costs one
    iteration's derivative instead of ``n``; between, it is off where the first
    iterations move far (shifts beyond 2-3 units with a reference step of 1), and by the
    ``step`` (whose exact derivative comes from the early iterations' bias):
    ``LINEARISED_NOTE``.
    """
    f0 = check_image("f0", f0, ndim=(1,))
    f = check_image("f", f, ndim=(1,))
    check_same_shape(("f0", "f"), f0, f)
    check_positive("step", step)
    iterations = check_int("iterations", iterations, minimum=1)
    check_positive("max_shift", max_shift)
    check_positive("energy_floor", energy_floor, allow_zero=True)
    if derivative not in DERIVATIVES:
        raise ValueError(f"derivative must be one of {', '.join(DERIVATIVES)}, got {derivative!r}")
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
    if guess is None:
        start_at = init
    else:
        if jnp.shape(guess) not in ((), (W,)):
            raise ValueError(f"guess must have shape () or ({W},) (one shift a window), got {jnp.shape(guess)}")
        start_at = jnp.broadcast_to(jnp.asarray(guess, jnp.float32), (W,))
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
    # a constant (NumPy): the linearised derivative's rule closes over it
    ww = np.stack([np.roll(w, -a)[:L] * (np.arange(L) < length) for w, (a, length) in zip(wins, supports)])
    ww = ww.astype(np.float32)
    mass = jnp.sum(jnp.asarray(ww), axis=-1)
    prior = jnp.broadcast_to(jnp.asarray(energy_floor, jnp.float32), (W,)) * mass * (2 * step) ** 2
    update = functools.partial(_local_update, ww=ww, taps=taps, max_shift=max_shift)
    # a loop, not unrolled: measured 2026-12-25 (one forward-mode tuning step of 8 robots)
    # cruise traced in 3.3 s and compiled in 10.7 s against 7.0 and 15.3 s unrolled, the
    # step 11 % slower (0.074 against 0.066 s) and 8 robots' forward rollout 23 %; obstacle
    # 8.1 and 21.3 s against 13.0 and 27.0 s, run time the same; centring's forward
    # rollouts of 256 and 1024 robots 0.576 / 2.52 s against 0.570 / 2.73 s unrolled
    theta = (seg, fw, prior, jnp.asarray(step, jnp.float32), mass)
    if derivative == "linearised":
        s, energy = _iterated_linearised(update, iterations, start_at, k0, theta)
    else:
        s, energy = _iterated(update, iterations, start_at, k0, theta)
    return Estimate(s[0], energy[0]) if single else Estimate(s, energy)
