"""The generalised gradient scheme (Srinivasan 1990): image motion from windows' derivatives,
on rings (``gradient_ring``) and 2-D images (``gradient_flow``). Accurate for motions well
under the texture's shortest half period; I2A (``ring``, ``affine``) for larger ones.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from rendering.checks import check_image, check_int, check_positive, check_same_shape, safe_div

from ._kernels import Estimate, ridge_solve, flag_non_finite
from .ring import _ring_inputs


@flag_non_finite(2)
def gradient_ring(f0, f, *, window=None, energy_floor=0.0) -> Estimate:
    """Shift by the gradient scheme, ``u = -sum Psi f_t f_x / sum Psi f_x^2`` (units/frame).

    Spatial derivative by central differences of ``(f0 + f) / 2`` (circular). Accurate for
    shifts well under the texture's shortest half period; see ``i2a_ring`` for larger.
    ``energy_floor`` (intensity^2 per unit^2, may be traced): a prior of no motion worth a
    window of that texture energy, ``u = -sum Psi f_t f_x / (sum Psi f_x^2 + floor sum
    Psi)`` (as in ``i2a_ring_local``); 0 (default): none.
    """
    check_positive("energy_floor", energy_floor, allow_zero=True)
    f0, f, window = _ring_inputs(f0, f, window)
    m = 0.5 * (f0 + f)
    fx = 0.5 * (jnp.roll(m, -1) - jnp.roll(m, 1))
    ft = f - f0
    if window.ndim == 2:
        fx, ft = fx[None, :], ft[None, :]
    num = -jnp.sum(window * ft * fx, axis=-1)
    den = jnp.sum(window * fx * fx, axis=-1)
    mass = jnp.sum(window, axis=-1)
    return Estimate(safe_div(num, den + jnp.asarray(energy_floor, jnp.float32) * mass), safe_div(den, mass))

def _correlate_sep(img, kx, ky):
    """``out(c) = sum_t kx(tx) ky(ty) img(c + t)``, kernels (2r+1,), edges replicated."""
    r = (kx.shape[0] - 1) // 2
    H, W = img.shape
    p = jnp.pad(img, r, mode="edge")
    rows = sum(kx[i] * p[:, i:i + W] for i in range(2 * r + 1))
    return sum(ky[i] * rows[i:i + H, :] for i in range(2 * r + 1))

@flag_non_finite(2)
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
    stride = max(1, int(round(2 * sig_static))) if stride is None else check_int("stride", stride, minimum=1)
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
