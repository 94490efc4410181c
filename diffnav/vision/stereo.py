"""Disparities of tens of pixels: census matching with semi-global aggregation.

A point at column ``x`` of the left image appears at ``x - d`` in the right one
(``d >= 0`` px, larger for nearer points): the paraxial pair of virtual peering
(``rendering.paraxial_pair``, left view first) or a rectified stereo photograph. I2A
(``peering_range``) is exact for motions up to about a pixel and, coarse to fine, for a
few; photographs seen with a long baseline move by tens (issue 15: up to 60 px, where
the local estimate was 8.8 px off on average). This module matches instead of
interpolating:

- cost: the Hamming distance between census signatures (each pixel's ``census`` window
  compared with its centre, a bit each) of the left pixel and the right pixel ``d`` to
  its left, for every ``d`` in ``[0, max_disparity)``, summed over a ``window`` box;
- aggregation along four scanlines (left, right, up, down; Hirschmueller's semi-global
  matching): ``L(p, d) = C(p, d) + min(L(q, d), L(q, d +- 1) + p1, min_k L(q, k) + p2)
  - min_k L(q, k)`` with ``q`` the previous pixel of the line; the four summed;
- the best disparity of each pixel refined to a fraction of a pixel by a parabola
  through its neighbours' costs;
- confidence 0 where the match is not unique (the best cost within ``uniqueness`` of the
  best outside its neighbours), where the right image's own best match does not lead back
  within ``consistency`` px (occlusions: the left-right check), and at disparities with no
  right pixel (the left border).

Shapes: images (H, W), float; the result (H, W). Costs are int16 (H, D, W), disparities
along the middle axis: every pass over the volume is bound by memory traffic here (an
addition over the full-size motorcycle's 500 x 64 x 741 volume: 89 ms in float32, 46 in
int16). The result is not differentiable (census signatures are discrete: ``grad``
gives zeros); ``peering_range``'s I2A is the differentiable estimate of small motions.

Measured (``diffnav bench stereo``; the motorcycle pair at full size): 0.80 px mean error
and 4.2 % of pixels off by more than 2 px over the 90 % it matches, against SGBM's 1.09
px and 6.2 % over 87 %; 0.9 s against SGBM's 0.07-0.14 s.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from rendering.checks import check_image, safe_div

from ._kernels import flag_non_finite
from .dense import median3x3


class Disparity(NamedTuple):
    """Disparity (px, left image's columns; ``x_right = x_left - disparity``) and its
    confidence (0 or 1: unique and left-right consistent), each (H, W)."""

    disparity: jax.Array
    confidence: jax.Array


def census(img, size=(5, 5)):
    """Census signatures (H, W) int32 of an image (H, W): one bit per neighbour of an
    odd ``size`` (rows, columns) window, set where it is darker than the centre (edge
    pixels repeat the border). At most 31 neighbours."""
    h, w = size
    if h % 2 == 0 or w % 2 == 0 or h * w - 1 > 31 or h < 1 or w < 1:
        raise ValueError(f"census size must be odd rows and columns with at most 31 neighbours, got {size!r}")
    H, W = img.shape
    ry, rx = h // 2, w // 2
    pad = jnp.pad(img, ((ry, ry), (rx, rx)), mode="edge")
    sig = jnp.zeros((H, W), jnp.int32)
    bit = 0
    for dy in range(h):
        for dx in range(w):
            if dy == ry and dx == rx:
                continue
            sig = sig | ((pad[dy:dy + H, dx:dx + W] < img).astype(jnp.int32) << bit)
            bit += 1
    return sig


def _box(vol, r):
    """Sum over a (2r+1) square box of the first and last axes of (N, D, M) (zero
    padding), by shifted adds (a cumulative sum over the volume ran 25x slower here)."""
    if r == 0:
        return vol
    N, _, M = vol.shape
    p = jnp.pad(vol, ((r, r), (0, 0), (0, 0)))
    vol = sum(p[i:i + N] for i in range(2 * r + 1))
    p = jnp.pad(vol, ((0, 0), (0, 0), (r, r)))
    return sum(p[..., j:j + M] for j in range(2 * r + 1))


def _costs(cl, cr, D, window):
    """The census costs (H, D, W) int16 of signatures (H, W), summed over a ``window``
    box: the right pixel of disparity ``d`` is ``d`` columns to the left; where it falls
    outside the image the cost is above any match's. (int16 halves the memory traffic,
    which bounds every pass over the volume here: 46 against 89 ms an addition over the
    full-size volume.)"""
    H, W = cl.shape
    crp = jnp.pad(cr, ((0, 0), (D - 1, 0)))
    vol = jnp.stack([jax.lax.population_count(cl ^ crp[:, D - 1 - d:D - 1 - d + W]).astype(jnp.int16)
                     for d in range(D)], 1)
    vol = _box(vol, window // 2)
    x = jnp.arange(W)[None, None, :]
    d = jnp.arange(D)[None, :, None]
    return jnp.where(x >= d, vol, jnp.int16(32 * window * window))


def _paths(vol, acc, p1, p2):
    """Adds to ``acc`` (N, D, M) the costs of ``vol`` (N, D, M) aggregated along the first
    axis in both directions, both in one loop (each step the forward line at ``i`` and
    the backward one at ``N - 1 - i``), written in place."""
    N = vol.shape[0]

    def line(prev, c):
        m = jnp.min(prev, 1, keepdims=True)
        big = jnp.full_like(prev[:, :1], jnp.iinfo(jnp.int16).max // 2)
        lower = jnp.concatenate([big, prev[:, :-1]], 1)
        upper = jnp.concatenate([prev[:, 1:], big], 1)
        best = jnp.minimum(jnp.minimum(prev, jnp.minimum(lower, upper) + p1), m + p2)
        return c + best - m

    def body(i, carry):
        acc, prev = carry
        j = N - 1 - i
        c = jnp.stack([vol[i], vol[j]])
        out = line(prev, c)
        acc = acc.at[i].add(out[0]).at[j].add(out[1])
        return acc, out

    c0 = jnp.stack([vol[0], vol[N - 1]])
    acc = acc.at[0].add(c0[0]).at[N - 1].add(c0[1])
    acc, _ = jax.lax.fori_loop(1, N, body, (acc, c0))
    return acc


def aggregate(cl, cr, *, max_disparity: int, window: int, p1, p2):
    """The census costs of signatures ``cl``, ``cr`` (H, W), aggregated semi-globally along
    rows and columns, both directions each: the four paths' sum (H, D, W) int16.
    ``p1``, ``p2`` are rounded to whole cost units."""
    vol = _costs(cl, cr, max_disparity, window)  # (H, D, W)
    p1 = jnp.asarray(jnp.round(p1), jnp.int16)
    p2 = jnp.maximum(jnp.asarray(jnp.round(jnp.minimum(p2, 4000.0)), jnp.int16), p1)  # 4 paths stay in int16
    cols = jnp.transpose(vol, (2, 1, 0))  # (W, D, H): lines along the image's rows
    acc = jnp.transpose(_paths(cols, jnp.zeros_like(cols), p1, p2), (2, 1, 0))
    return _paths(vol, acc, p1, p2)


def _subpixel(S, d):
    """The parabola's minimum through the costs (H, D, W) at ``d - 1, d, d + 1`` (H, W)."""
    D = S.shape[1]
    g = lambda k: jnp.take_along_axis(S, jnp.clip(k, 0, D - 1)[:, None], 1)[:, 0]  # noqa: E731
    c0, cm, cp = (g(k).astype(jnp.float32) for k in (d, d - 1, d + 1))
    inner = (d > 0) & (d < D - 1)
    den = cm - 2.0 * c0 + cp
    ok = inner & (den > 0)
    off = jnp.clip(safe_div(0.5 * (cm - cp), jnp.where(ok, den, 1.0)), -0.5, 0.5)
    return d.astype(jnp.float32) + jnp.where(ok, off, 0.0)


def _right_view(S):
    """The right image's costs (H, D, W): ``S_r[y, d, x] = S[y, d, x + d]``."""
    H, D, W = S.shape
    pad = jnp.pad(S, ((0, 0), (0, 0), (0, D)), constant_values=jnp.iinfo(S.dtype).max)
    return jnp.stack([pad[:, d, d:d + W] for d in range(D)], 1)


@flag_non_finite(2)
def disparity(left, right, *, max_disparity: int = 64, census_size=(5, 5), window: int = 5, p1=None, p2=None,
              uniqueness: float = 0.05, consistency: float = 1.0, median: bool = True) -> Disparity:
    """The disparity map of a rectified pair, left image first (each (H, W)).

    ``max_disparity``: disparities searched, ``[0, max_disparity)`` px (static);
    ``census_size``: the census window (rows, columns; odd, at most 31 neighbours);
    ``window``: the odd box (px, 1 to 9) the costs are summed over; ``p1``, ``p2``: penalties of a
    disparity change of one pixel and of more along a scanline (in units of one census
    bit summed over the box; default ``window**2`` and ``8 window**2``; may be traced;
    rounded to whole units, ``p2`` at most 4000);
    ``uniqueness``: the relative margin the best cost must keep from the best one more
    than a pixel away; ``consistency``: the largest left-right disagreement (px) kept;
    ``median``: a 3x3 median of the result.
    """
    left = check_image("left", left, ndim=(2,))
    right = check_image("right", right, ndim=(2,))
    if left.shape != right.shape:
        raise ValueError(f"left and right must have the same shape, got {left.shape} and {right.shape}")
    if not isinstance(max_disparity, int) or not 2 <= max_disparity <= left.shape[1]:
        raise ValueError(f"max_disparity must be an integer in [2, {left.shape[1]}] (the image width), "
                         f"got {max_disparity!r}")
    if not isinstance(window, int) or not 1 <= window <= 9 or window % 2 == 0:
        # the four paths' sum stays in int16: 4 (32 window^2 + p2) < 2^15 with p2 <= 4000
        raise ValueError(f"window must be an odd integer in [1, 9] px, got {window!r}")
    if not 0.0 <= uniqueness < 1.0:
        raise ValueError(f"uniqueness must be in [0, 1), got {uniqueness!r}")
    if not consistency >= 0.0:
        raise ValueError(f"consistency must be >= 0 px, got {consistency!r}")
    p1 = float(window * window) if p1 is None else p1
    p2 = 8.0 * window * window if p2 is None else p2
    cl, cr = census(left, census_size), census(right, census_size)
    S = aggregate(cl, cr, max_disparity=max_disparity, window=window, p1=p1, p2=p2)  # (H, D, W)
    d = jnp.argmin(S, 1)
    disp = _subpixel(S, d)
    best = jnp.min(S, 1)
    k = jnp.arange(max_disparity)[None, :, None]
    second = jnp.min(jnp.where(jnp.abs(k - d[:, None]) > 1, S, jnp.iinfo(S.dtype).max), 1)
    unique = second.astype(jnp.float32) * (1.0 - uniqueness) > best.astype(jnp.float32)
    # the left-right check: the right pixel the match lands on, and its own best match
    Sr = _right_view(S)
    dr = _subpixel(Sr, jnp.argmin(Sr, 1))
    W = d.shape[1]
    xr = jnp.clip(jnp.round(jnp.arange(W)[None, :] - disp).astype(jnp.int32), 0, W - 1)
    back = jnp.take_along_axis(dr, xr, 1)
    consistent = jnp.abs(back - disp) <= consistency
    inside = jnp.arange(W)[None, :] >= d
    if median:
        disp = median3x3(disp)
    conf = (unique & consistent & inside).astype(jnp.float32)
    return Disparity(disp, conf)
