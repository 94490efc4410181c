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

Coarse to fine (``levels``, default 2): the pair is matched at half size, then at full
size only in a band of a few disparities about each pixel's coarse one (per-pixel
census costs, aggregated along the rows with each path's band re-indexed as it moves),
which passes over a volume a thirteenth of the full one's.

Measured (``diffnav bench stereo``; the motorcycle pair at full size, 64 disparities):
``levels=1`` 0.80 px mean error and 4.2 % of pixels off by more than 2 px over the 90 %
it matches, 231 ms; ``levels=2`` 0.92 px, 5.0 % over 86 %, 28-34 ms; SGBM 1.09 px, 6.2 %
over 87 %, 39-63 ms (its own threads).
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


def _census_size(size):
    h, w = size
    if h % 2 == 0 or w % 2 == 0 or h * w - 1 > 31 or h < 1 or w < 1:
        raise ValueError(f"census size must be odd rows and columns with at most 31 neighbours, got {size!r}")
    return h, w


def census(img, size=(5, 5)):
    """Census signatures (H, W) int32 of an image (H, W): one bit per neighbour of an
    odd ``size`` (rows, columns) window, set where it is darker than the centre (edge
    pixels repeat the border). At most 31 neighbours."""
    h, w = _census_size(size)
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
    full-size volume.) The volume is computed in two halves of its disparities inside a
    loop of two, which XLA cannot fuse into the volume's readers: fused, the box sums were
    recomputed by each (the aggregation at half size: 21.7 -> 9.6 ms, the same costs)."""
    H, W = cl.shape
    c = -(-D // 2)
    crp = jnp.pad(cr, ((0, 0), (2 * c - 1, 0)))

    def part(h):  # disparities h c ... h c + c - 1
        vol = jnp.stack([jax.lax.population_count(cl ^ jax.lax.dynamic_slice_in_dim(crp, 2 * c - 1 - (h * c + d), W, 1))
                         .astype(jnp.int16) for d in range(c)], 1)
        return _box(vol, window // 2)

    v = jax.lax.map(part, jnp.arange(2))
    vol = jnp.concatenate([v[0], v[1]], 1)[:, :D]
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


def _band_costs(cl, cr, base, B, D):
    """Per-pixel census costs (H, B, W) int16 of the disparities ``base + k`` (``base``
    (H, W) int32, ``k < B``); disparities outside ``[0, D)`` or whose right pixel falls
    outside the image cost more than any match (32)."""
    H, W = cl.shape
    x = jnp.arange(W)[None, :]
    out = []
    for k in range(B):
        d = base + k
        xr = x - d
        ok = (xr >= 0) & (d >= 0) & (d < D)
        c = jax.lax.population_count(cl ^ jnp.take_along_axis(cr, jnp.clip(xr, 0, W - 1), 1)).astype(jnp.int16)
        out.append(jnp.where(ok, c, jnp.int16(32)))
    return jnp.stack(out, 1)


_BIG = 16000  # int16: "no such disparity in this pixel's band"


def _band_paths(vol, base, p1, p2, *, reach: int = 1):
    """The costs of ``vol`` (N, B, M) aggregated along the first axis in both directions
    (as ``_paths``, summed) for per-pixel bands of disparities ``base + k`` (``base``
    (N, M)): the previous pixel's costs are first re-indexed to the present
    pixel's band (an offset of its base by up to ``reach``; a larger jump of the band keeps
    only the ``p2`` transition)."""
    N, B, M = vol.shape

    def line(prev, bprev, c, bcur):
        m = jnp.min(prev, 1, keepdims=True)
        delta = (bcur - bprev)[:, None, :]
        al = jnp.full_like(prev, _BIG)
        for s in range(-reach, reach + 1):  # al[k] = prev[k + s] where the base moved by s
            if s >= 0:
                sh = jnp.concatenate([prev[:, s:], jnp.full_like(prev[:, :s], _BIG)], 1)
            else:
                sh = jnp.concatenate([jnp.full_like(prev[:, :-s], _BIG), prev[:, :s]], 1)
            al = jnp.where(delta == s, sh, al)
        big = jnp.full_like(al[:, :1], _BIG)
        lower = jnp.concatenate([big, al[:, :-1]], 1)
        upper = jnp.concatenate([al[:, 1:], big], 1)
        best = jnp.minimum(jnp.minimum(al, jnp.minimum(lower, upper) + p1), m + p2)
        return c + best - m

    def body(i, carry):
        acc, prev, bprev = carry
        j = N - 1 - i
        c, bc = jnp.stack([vol[i], vol[j]]), jnp.stack([base[i], base[j]])
        out = line(prev, bprev, c, bc)
        return acc.at[i].add(out[0]).at[j].add(out[1]), out, bc

    c0, b0 = jnp.stack([vol[0], vol[N - 1]]), jnp.stack([base[0], base[N - 1]])
    acc = jnp.zeros_like(vol).at[0].add(c0[0]).at[N - 1].add(c0[1])
    return jax.lax.fori_loop(1, N, body, (acc, c0, b0))[0]


def _census_pair(left, right, size):
    # inside a loop of two, so that XLA computes the signatures once: fused into the
    # gathers and slices that read them, they were recomputed per read (the band's costs
    # at full size: 37 -> 1.7 ms; the full volume's 335 -> 296 ms)
    c = jax.lax.map(lambda im: census(im, size), jnp.stack([left, right]))
    return c[0], c[1]


def _refine(left, right, coarse, conf, *, max_disparity, radius, census_size, p1, p2):
    """The disparity (H, W) of a pair from ``coarse`` (the half-size pair's, (H // 2, W // 2)):
    per-pixel census costs in a band of ``2 radius + 1`` disparities about twice the
    coarse one, aggregated along the rows (both directions). Confidence: the coarse one's where the
    best disparity lies inside the band (a minimum at its edge may lie beyond it) and the
    band lies inside the right image."""
    H, W = left.shape
    grow = lambda a: jnp.pad(jnp.repeat(jnp.repeat(a, 2, 0), 2, 1), ((0, H - 2 * a.shape[0]), (0, W - 2 * a.shape[1])),  # noqa: E731
                             mode="edge")
    B = 2 * radius + 1
    base = jnp.round(2.0 * grow(coarse)).astype(jnp.int32) - radius
    cl, cr = _census_pair(left, right, census_size)
    vol = _band_costs(cl, cr, base, B, max_disparity)
    # along the rows only (left to right and back): the coarse level's four paths carry the
    # smoothness across rows (measured, the motorcycle pair: 0.924 px, 5.0 % bad-2px, 86 %
    # matched in 26 ms, against 0.936 px, 5.1 %, 87 % in 35 ms with all four here)
    S = _band_paths(jnp.transpose(vol, (2, 1, 0)), base.T, p1, p2)
    S = jnp.transpose(S, (2, 1, 0))
    k = jnp.argmin(S, 1)
    disp = base.astype(jnp.float32) + _subpixel(S, k)
    # trusted: where the coarse level was, the band's minimum lies inside it, and the whole
    # band has right pixels (at the left border only small disparities do, and the least
    # cost among them says nothing)
    ok = (grow(conf) > 0) & (k > 0) & (k < B - 1) & (jnp.arange(W)[None, :] >= base + B - 1)
    return disp, ok


def _half(img):
    """Area average over 2 x 2 pixels (an odd last row or column dropped)."""
    H, W = img.shape
    return img[: H // 2 * 2, : W // 2 * 2].reshape(H // 2, 2, W // 2, 2).mean((1, 3))


def _levels_of(shape, max_disparity, levels, census_size):
    if isinstance(levels, bool) or not isinstance(levels, int) or levels < 1:
        raise ValueError(f"levels must be an integer >= 1, got {levels!r}")
    H, W = shape
    s = 2 ** (levels - 1)
    small = max(census_size) + 4
    if H // s < small or W // s < small or -(-max_disparity // s) < 2:
        raise ValueError(f"levels={levels} is too many for {H} x {W} px images and max_disparity={max_disparity}: the "
                         f"coarsest level needs at least {small} px a side and 2 disparities")
    return levels


def _matched(left, right, *, max_disparity, levels, radius, census_size, window, p1, p2, uniqueness, consistency):
    """The disparity (not median filtered) and its confidence (bool) of ``levels`` levels."""
    if levels > 1:
        coarse = disparity(_half(left), _half(right), max_disparity=-(-max_disparity // 2), census_size=census_size,
                           window=window, p1=p1, p2=p2, uniqueness=uniqueness, consistency=consistency,
                           levels=levels - 1, radius=radius)
        # per-pixel costs: the penalties per census bit of one pixel (p1 and p2 are per box)
        q1 = jnp.maximum(jnp.round(jnp.asarray(p1, jnp.float32) / window**2), 1.0).astype(jnp.int16)
        q2 = jnp.maximum(jnp.round(jnp.minimum(jnp.asarray(p2, jnp.float32), 4000.0) / window**2), 1.0).astype(jnp.int16)
        return _refine(left, right, coarse.disparity, coarse.confidence, max_disparity=max_disparity, radius=radius,
                       census_size=census_size, p1=q1, p2=jnp.maximum(q2, q1))
    cl, cr = _census_pair(left, right, census_size)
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
    return disp, unique & consistent & inside


@flag_non_finite(2)
def disparity(left, right, *, max_disparity: int = 64, census_size=(5, 5), window: int = 5, p1=None, p2=None,
              uniqueness: float = 0.05, consistency: float = 1.0, median: bool = True, levels: int = 2,
              radius: int = 2) -> Disparity:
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
    ``levels`` (static): 1 matches every disparity at full size (the cost volume above);
    ``L > 1`` matches the pair at half size (``L - 1`` levels, ``max_disparity`` halved),
    then at full size only the ``2 radius + 1`` disparities about twice the half-size one
    for each pixel, from per-pixel census costs aggregated along the rows (``window`` and the uniqueness and
    left-right checks act on the coarsest level; the penalties there per box, here per
    pixel: ``p1 / window**2``, ``p2 / window**2``). Confidence at a finer level: the
    coarser one's where the best disparity lies inside the band.

    Measured (the motorcycle pair, full size, 741 x 500 px, 64 disparities; ``diffnav
    bench stereo``): ``levels=1`` 0.80 px, 4.2 % of pixels off by more than 2 px, 231 ms;
    ``levels=2`` (default) 0.92 px, 5.0 %, 28-34 ms; SGBM 1.09 px, 6.2 %, 39-63 ms.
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
    if isinstance(radius, bool) or not isinstance(radius, int) or not 1 <= radius <= 8:
        raise ValueError(f"radius must be an integer in [1, 8] disparities, got {radius!r}")
    ch, cw = _census_size(census_size)
    if left.shape[0] < ch or left.shape[1] < cw:
        raise ValueError(f"left and right ({left.shape[0]} x {left.shape[1]} px) are smaller than the census window "
                         f"{census_size}")
    levels = _levels_of(left.shape, max_disparity, levels, census_size)
    p1 = float(window * window) if p1 is None else p1
    p2 = 8.0 * window * window if p2 is None else p2
    disp, ok = _matched(left, right, max_disparity=max_disparity, levels=levels, radius=radius, census_size=census_size,
                        window=window, p1=p1, p2=p2, uniqueness=uniqueness, consistency=consistency)
    if median:
        disp = median3x3(disp)
    return Disparity(disp, ok.astype(jnp.float32))
