"""Global k-parameter image interpolation (I2A) on 2-D images: affine deformations
(translation, compression, shear, expansion, rotation) and a fast iterated translation.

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

import math

import jax
import jax.numpy as jnp
import numpy as np

from typing import Sequence
import dataclasses

from rendering.checks import check_image, check_int, check_positive, check_same_shape, safe_div

from . import filters
from ._kernels import LANCZOS_RADIUS, Estimate, _interp_axis, _lanczos_taps, _ridge_solve2, bilinear, ridge_solve, flag_non_finite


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

def warp_points(f0, defs, p, X, center):
    """``W(p) f0`` at points X (n, 2): the pattern moved by the affine field ``p``."""
    M, t = _affine(defs, p)
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    det = jnp.where(jnp.abs(det) < 1e-6, 1e-6, det)
    Minv = jnp.stack([jnp.stack([M[1, 1], -M[0, 1]]), jnp.stack([-M[1, 0], M[0, 0]])]) / det
    rel = X - center[None, :] - t[None, :]
    src = rel @ Minv.T + center[None, :]
    return bilinear(f0, src[:, 0], src[:, 1])

# ``_i2a_points`` unrolls up to this many iterations, beyond runs them as a loop (one
# compiled body; measured, one tuning step from an empty cache, diffnav bench step: locust,
# 8 iterations, compile 26.2 -> 15.5 s, the step 0.56 -> 0.57 s; surface, 5: 17.0 -> 11.3 s,
# cost 2.0 -> 1.45x. Looping 3 as well (2026-12-21, back to back, from empty caches):
# frontal's step compiled in 21.6-22.9 s against 27.2-36.7 s and cost 3.0-4.5x against
# 6.5-7.4x (its forward rollouts 10-20 % slower), peering's 14.4 s against 20.7 s, the
# step the same)
_UNROLL_MAX = 2

def _i2a_points(f0, fvals, X, psi, center, defs, steps, p0, iterations, max_update=None):
    """I2A at points X (n, 2) with weights psi (n,) about ``center`` (2,), starting at p0.

    ``max_update``: if given, each iteration moves every parameter by at most that many
    reference steps (the interpolation holds only near the references)."""
    k = len(defs)
    eye = jnp.eye(k, dtype=jnp.float32)

    def iteration(p, _):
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
        return p + steps * dp, safe_div(jnp.trace(A) / k, jnp.sum(w))

    if iterations <= _UNROLL_MAX:
        p = p0
        for _ in range(iterations):
            p, energy = iteration(p, None)
        return p, energy
    # many iterations: one compiled body in a loop (the last iteration's energy)
    p, energies = jax.lax.scan(iteration, p0, None, length=iterations)
    return p, energies[-1]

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

@flag_non_finite(2)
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
    iterations = check_int("iterations", iterations, minimum=1)
    levels = check_int("levels", levels, minimum=1)
    H, W = f0.shape
    need = 4 * 2 ** (levels - 1)  # the coarsest level's derivatives and warps need neighbours
    if H < need or W < need:
        raise ValueError(f"f0 and f of shape {(H, W)} are too small for i2a with levels={levels}: each side must "
                         f"be at least {need} px")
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

@flag_non_finite(2)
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
    iterations = check_int("iterations", iterations, minimum=1)
    check_positive("max_shift", max_shift)
    radius = check_int("radius", radius, minimum=1)
    stride = check_int("stride", stride, minimum=1)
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
