"""Egomotion from panoramic image interpolation (Section 5, eqs. 4-6; Chahl & Srinivasan 1996).

Two level rings a known ``separation`` L apart on the fore-aft axis record ``f0`` (rear)
and ``f1`` (front) at the start. After the robot moves forward by ``a L`` and turns by
``r`` (rad, counter-clockwise, as the robot's yaw) the rear ring records ``f``. Then

    f ~ f0 + a (f1 - f0) + (r / (2 D)) (R(+D) f0 - R(-D) f0)

where ``R(q) f0`` is ``f0`` rotated in software as the robot turning by ``q`` would see
it (``f0(theta + q)``). Least squares over the ring gives ``(a, r)`` in one step, with no
knowledge of the scene's structure. ``iterations`` > 1 rotates the references by the
current rotation estimate and solves again (the rotation range grows beyond ``D``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rendering.checks import check_image, check_int, check_positive, check_same_shape, safe_div

from ._kernels import ridge_solve, flag_non_finite
from .ring import i2a_ring, ring_windows, shift_ring


class Egomotion(NamedTuple):
    """Distance travelled (m, forward positive), rotation (rad, CCW), confidence."""

    distance: jax.Array
    rotation: jax.Array
    confidence: jax.Array


def rotate_ring(f, angle) -> jax.Array:
    """The ring ``f`` (N,) as seen after the robot turns by ``angle`` rad counter-clockwise."""
    n = f.shape[-1]
    return shift_ring(f, -jnp.asarray(angle, jnp.float32) * n / (2 * math.pi))


def warp_ring(f, shift) -> jax.Array:
    """``out[i] = f(i - shift[i])``: a ring moved by a per-unit shift field (periodic cubic)."""
    n = f.shape[-1]
    x = jnp.arange(n, dtype=jnp.float32) - shift
    i0 = jnp.floor(x)
    t = x - i0
    i0 = i0.astype(jnp.int32)
    p = [f[jnp.mod(i0 + k, n)] for k in (-1, 0, 1, 2)]
    # Catmull-Rom
    return 0.5 * ((2 * p[1]) + (-p[0] + p[2]) * t + (2 * p[0] - 5 * p[1] + 4 * p[2] - p[3]) * t * t
                  + (-p[0] + 3 * p[1] - 3 * p[2] + p[3]) * t * t * t)


def ring_flow(f0, f1, *, width: float = 16.0, iterations: int = 3, levels: int = 2) -> jax.Array:
    """Per-unit shift field (N,) from ring ``f0`` to ``f1`` by I2A in Gaussian windows
    (standard deviation ``width / 2`` units) centred on every unit."""
    n = f0.shape[-1]
    win = ring_windows(n, 2 * math.pi * np.arange(n) / n, width * 2 * math.pi / n)
    return i2a_ring(f0, f1, window=win, iterations=iterations, levels=levels).value


def coarse_rotation(f0, f) -> jax.Array:
    """Rotation (rad, CCW) maximising the circular correlation of ``f`` with ``f0``, to
    about a tenth of a unit (parabolic peak). Its derivative is the parabola's (zero where
    the best whole-unit shift changes).
    """
    n = f0.shape[-1]
    a, b = f0 - jnp.mean(f0), f - jnp.mean(f)
    corr = jnp.fft.irfft(jnp.conj(jnp.fft.rfft(a)) * jnp.fft.rfft(b), n=n)  # corr[k] ~ f0 moved by k
    return _peak_rotation(corr)


def _peak_rotation(score) -> jax.Array:
    """The rotation (rad, CCW) of the best whole-unit shift k of a circular ``score`` (N,)
    (``score[k]``: the pattern moved by +k units), refined by a parabola through its
    neighbours."""
    n = score.shape[-1]
    k = jnp.argmax(score)
    c0, cm, cp = score[k], score[(k - 1) % n], score[(k + 1) % n]
    den = cm - 2 * c0 + cp
    frac = jnp.where(jnp.abs(den) > 1e-12, 0.5 * (cm - cp) / jnp.where(jnp.abs(den) > 1e-12, den, 1.0), 0.0)
    shift = jnp.mod(k + jnp.clip(frac, -0.5, 0.5) + n / 2, n) - n / 2  # units, pattern moved +shift
    return -shift * (2 * math.pi / n)


def coarse_motion(f0, f1, f) -> jax.Array:
    """Rotation (rad, CCW) that best explains ``f`` as the references turned and moved:
    for every whole-unit turn k, the least-squares translation ``a_k`` of the model
    ``f = R(k) f0 + a (R(k) f1 - R(k) f0)`` and its residual, all k at once by two FFT
    correlations (turning both references keeps their inner products); the smallest
    residual, refined by a parabola. ``coarse_rotation`` (the correlation of ``f`` with
    ``f0`` alone) reads a near object's parallax as rotation: measured, 0.15-0.23 m from a
    large cylinder 3 deg turns read 10-14 deg. Used to start the interpolation; its
    derivative (the parabola's, between changes of the best whole-unit turn) flows on:
    two interpolation iterations do not forget their start, and with the start's
    derivative cut the path-integration task's gradient by the ring's blur was 21 % off
    a central difference at blur 0.5 and 4.8 % at 1 (6 robots); with it 0.2 and 0.1 %."""
    n = f0.shape[-1]
    a0, a1, b = (x - jnp.mean(x) for x in (f0, f1, f))
    d = a1 - a0
    fb = jnp.fft.rfft(b)
    corr = lambda u: jnp.fft.irfft(jnp.conj(jnp.fft.rfft(u)) * fb, n=n)  # noqa: E731  [k]: <f, u moved by k>
    c0, cd = corr(a0), corr(d)
    dd = jnp.sum(d * d)
    proj = cd - jnp.sum(a0 * d)  # <f - R(k) f0, R(k) d>
    explained = 2 * c0 + proj * proj / jnp.where(dd > 1e-12, dd, 1.0) * (dd > 1e-12)
    # residual_k = |f|^2 + |f0|^2 - explained_k: the largest explained part wins
    return _peak_rotation(explained)


@flag_non_finite(3)
def egomotion(f0, f1, f, *, separation, rotation_step=math.radians(2.0), window=None,
              iterations: int = 2, refine: int = 0) -> Egomotion:
    """One egomotion step from rear/front reference rings ``f0``, ``f1`` and current ``f``.

    f0, f1, f: (N,) rings (low-pass filtered, e.g. by the ring's acceptance function).
    ``separation``: distance between the rings (m). ``rotation_step``: software rotation
    of the references (rad, > 0). Returns distance ``a * separation``, rotation, and the
    texture energy behind the estimate (0 for a textureless view: the estimate is 0).
    ``refine`` > 0 adds that many Gauss-Newton steps on the exact model ``f = R(r) W(a s)
    f0`` (``s`` the flow from ``f0`` to ``f1``), removing the interpolation bias between
    the rings: use it when steps are not close to 0 or ``separation``.

    Accuracy (rendered textured room, rings 4 cm apart with a 2-unit acceptance and a
    1-unit blur, turns 0-10 deg): within 2 % of the distance and 0.1 deg of the rotation
    for steps of 0.75 to 1 separation; shorter steps are biased (about -10 % at half a
    separation, -20 % at a quarter), as the paper warns: the interpolation is accurate
    only when the references bracket the position closely. Odometry should, like the
    paper's robot, take steps of about one separation and renew its references.
    """
    f0 = check_image("f0", f0, ndim=(1,))
    f1 = check_image("f1", f1, ndim=(1,))
    f = check_image("f", f, ndim=(1,))
    check_same_shape(("f0", "f1", "f"), f0, f1, f)
    check_positive("separation", separation)
    check_positive("rotation_step", rotation_step)
    iterations = check_int("iterations", iterations, minimum=1)
    w = jnp.ones_like(f0) if window is None else jnp.asarray(window, f0.dtype)
    if w.shape != f0.shape:
        raise ValueError(f"window must have shape {f0.shape}, got {w.shape}")
    D = jnp.asarray(rotation_step, jnp.float32)
    r = coarse_motion(f0, f1, f)
    a = jnp.zeros((), jnp.float32)
    A = jnp.zeros((2, 2), jnp.float32)
    for _ in range(iterations):
        g0, g1 = rotate_ring(f0, r), rotate_ring(f1, r)
        dt = g1 - g0
        dr = (rotate_ring(f0, r + D) - rotate_ring(f0, r - D)) / (2 * D)
        # model: f - g0 = a dt + dq dr, with g0 the reference already turned by r
        B = jnp.stack([dt, dr], -1)  # (N, 2)
        A = jnp.einsum("n,ni,nj->ij", w, B, B)
        rhs = jnp.einsum("n,n,ni->i", w, f - g0, B)
        sol = ridge_solve(A, rhs)
        a, r = sol[0], r + sol[1]
    if refine:
        # Gauss-Newton on the non-linear model f = R(r) W(a s) f0, with s the flow f0 -> f1:
        # removes the bias of the linear interpolation between the two rings.
        sflow = ring_flow(f0, f1)
        eps = 0.05
        for _ in range(refine):
            ref = rotate_ring(warp_ring(f0, a * sflow), r)
            da = (rotate_ring(warp_ring(f0, (a + eps) * sflow), r)
                  - rotate_ring(warp_ring(f0, (a - eps) * sflow), r)) / (2 * eps)
            dr = (rotate_ring(warp_ring(f0, a * sflow), r + D) - rotate_ring(warp_ring(f0, a * sflow), r - D)) / (2 * D)
            B = jnp.stack([da, dr], -1)
            A = jnp.einsum("n,ni,nj->ij", w, B, B)
            sol = ridge_solve(A, jnp.einsum("n,n,ni->i", w, f - ref, B))
            a, r = a + sol[0], r + sol[1]
    conf = safe_div(A[0, 0], jnp.sum(w))
    return Egomotion(a * jnp.asarray(separation, jnp.float32), r, conf)
