"""Dense image motion: per-patch I2A (``flow_field``, k-parameter deformations;
``flow_translation``, fast integer-reference translation) and a 3x3 median for outliers.

2-D images are (H, W); ``x`` is the column (to the right), ``y`` the row (downwards), in
pixels. A motion field ``u(x, y)`` moves the pattern: ``f(x + u) = f0(x)``.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from typing import Callable, Sequence

from rendering.checks import check_image, check_int, check_same_shape, safe_div

from ._kernels import Estimate, _box_sums, _ridge_solve2, _tree_add, bilinear, flag_non_finite
from .affine import TX, TY, _defs, _i2a_points, _pyramid, _steps


# a patch's I2A moves at most this many reference steps an iteration: patches that straddle
# an occlusion edge or see little texture can otherwise jump by thousands of pixels
_PATCH_MAX_UPDATE = 2.0

@flag_non_finite(2)
def flow_field(f0, f, *, patch: int = 8, stride: int | None = None, deformations: Sequence = (TX, TY),
               steps=None, iterations: int = 2, levels: int = 1, coarse_median: bool = True,
               initial=None, region=None) -> Estimate:
    """Local motion in square patches of a 2-D image by I2A.

    Patches are ``patch`` px wide, ``stride`` px apart (default ``patch``); each uses a
    smooth (raised-cosine) window and warps the whole image, so motions larger than a
    patch are recovered with ``levels``. Each iteration moves a patch's parameters by at most
    two reference steps (a trust region: the interpolation holds only near the references),
    so a patch moves at most ``2 * iterations`` steps a level. ``coarse_median``: each
    coarse level's field is 3x3-median filtered (``median3x3``) before it is carried down,
    so that a patch a coarse level sent astray (fine texture blurred away there) starts
    the next level from its neighbours' motion (measured, the peering task's 4 worlds:
    the loss 6x lower at a 2 cm baseline, 65x at 3 cm, the worst median error 1.6-2.4 %
    as before; ``virtual_peering`` on the stereo photograph 5.0 -> 4.5 px at full size).
    ``initial``: a starting field (Py, Px, k), or anything broadcasting to it, in the
    finest level's units (default zero; the coarsest level starts from it scaled down),
    e.g. a motion predicted from a shorter baseline. ``region``: (top, bottom, left,
    right) px, static: only the patches of the grid lying wholly inside that rectangle
    are measured (they still read the image around them: with one level each is what
    the whole image's grid gives it; frontal ranging uses the central 4 of 12). Returns
    values (Py, Px, k) and confidence (Py, Px) of the grid (or of its patches in
    ``region``); patch centres are at ``patch_centers``.
    """
    f0 = check_image("f0", f0, ndim=(2,))
    f = check_image("f", f, ndim=(2,))
    check_same_shape(("f0", "f"), f0, f)
    patch = check_int("patch", patch, minimum=2)
    stride = patch if stride is None else check_int("stride", stride, minimum=1)
    H, W = f0.shape
    if patch > min(H, W):
        raise ValueError(f"patch ({patch}) must not exceed the image size {(H, W)}")
    defs = _defs(deformations)
    iterations = check_int("iterations", iterations, minimum=1)
    levels = check_int("levels", levels, minimum=1)
    if not isinstance(coarse_median, bool):
        raise ValueError(f"coarse_median must be a bool, got {coarse_median!r}")
    st = _steps(defs, steps, (patch, patch))
    oy, ox = patch_origins(H, W, patch, stride)
    if region is not None:
        oy, ox = _in_region(oy, ox, patch, region, (H, W))
    k = len(defs)
    scale = jnp.asarray([2.0 if d.translation else 1.0 for d in defs], jnp.float32)
    pyr = _pyramid(f0, f, levels)
    origins = jnp.asarray(np.stack(np.meshgrid(oy, ox, indexing="ij"), -1).reshape(-1, 2), jnp.float32)
    p = jnp.zeros((origins.shape[0], k), jnp.float32)
    if initial is not None:
        init = jnp.asarray(initial, jnp.float32)
        if init.ndim > 3 or not all(a in (1, b) for a, b in zip(init.shape[::-1], (k, len(ox), len(oy)))):
            raise ValueError(f"initial must broadcast to the field's shape {(len(oy), len(ox), k)}, got {init.shape}")
        p = jnp.broadcast_to(init, (len(oy), len(ox), k)).reshape(-1, k) / scale[None, :] ** (levels - 1)
    energy = jnp.zeros(origins.shape[0], jnp.float32)
    for lvl in range(levels - 1, -1, -1):
        a, b = pyr[lvl]
        # the window at the patch's centre; on coarse levels as many pixels wide as on
        # the finest (the image allowing), not a 2**lvl-th of it: a 2x2 window there could
        # not carry a large motion down (measured, a noise image shifted 12 / 16 px, 8 px
        # patches, 4 levels: 90 / 69 % of the patches within 0.1 px with the shrunk
        # window, 100 / 100 % with this one)
        part = max(2, patch >> lvl)
        sz = max(part, min(patch, *a.shape))
        g = jnp.arange(sz, dtype=jnp.float32)
        win1 = 0.5 - 0.5 * jnp.cos(2 * math.pi * (g + 0.5) / sz)
        psi = (win1[:, None] * win1[None, :]).reshape(-1)
        local = jnp.stack(jnp.meshgrid(g, g, indexing="xy"), -1).reshape(-1, 2)  # (x, y)

        def one(origin, p0, a=a, b=b, local=local, psi=psi, sz=sz, lvl=lvl, part=part):
            center = origin[::-1] / (2 ** lvl) + (part - 1) / 2  # (x, y) at this level
            X = local + (center - (sz - 1) / 2)[None, :]
            fv, _ = bilinear(b, X[:, 0], X[:, 1])
            return _i2a_points(a, fv, X, psi, center, defs, st, p0, iterations, max_update=_PATCH_MAX_UPDATE)

        p, energy = jax.vmap(one)(origins, p)
        if lvl:
            if coarse_median and len(oy) > 1 and len(ox) > 1:
                p = median3x3(p.reshape(len(oy), len(ox), k)).reshape(-1, k)
            p = p * scale[None, :]
    return Estimate(p.reshape(len(oy), len(ox), k), energy.reshape(len(oy), len(ox)))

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

@flag_non_finite(2)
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
    ``flow_field`` (``patch_centers``). On coarse levels each patch's window keeps
    ``patch`` px (the level's image allowing) about the patch's centre, so ``levels``
    carry large motions down: up to about 1.5 px on the coarsest level, 1.5 * 2**(levels-1)
    px in all (measured, 8 px patches, a photograph shifted 9 px: all patches within
    0.5 px with 4 levels, 56 % with 3; a noise image: 12 px with 4 levels).
    Returns values (Py, Px, 2) = (u, v) in pixels (the pattern moved right / down) and the
    texture energy (Py, Px) of each patch itself; a textureless patch gives a finite
    estimate (0, or its neighbours' median) with zero confidence.
    """
    f0 = check_image("f0", f0, ndim=(2,))
    f = check_image("f", f, ndim=(2,))
    check_same_shape(("f0", "f"), f0, f)
    patch = check_int("patch", patch, minimum=2)
    stride = patch if stride is None else check_int("stride", stride, minimum=1)
    levels = check_int("levels", levels, minimum=1)
    iterations = check_int("iterations", iterations, minimum=1)
    if post is not None and not callable(post):
        raise TypeError(f"post must be a function of the (Py, Px, 2) field (e.g. median3x3) or None, got {post!r}")
    H, W = f0.shape
    if patch > min(H, W):
        raise ValueError(f"patch ({patch}) must not exceed the image size {(H, W)}")
    if min(H, W) >> (levels - 1) < 8:  # a coarsest level of 5 x 7 px sent estimates astray
        raise ValueError(f"levels={levels} is too many for an image of shape {(H, W)}: the coarsest level "
                         f"must keep at least 8 px a side")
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
        # on coarse levels the window keeps the finest level's width (the image allowing),
        # centred on the patch, as in ``flow_field``: a patch >> lvl window could not carry
        # a large motion down
        sz = min(patch, h, w) if lvl else patch
        # the window's top-left at this level (2x2 block means: fine x is coarse
        # (x + 0.5) / 2 - 0.5), rounded: the patch's centre within half a pixel
        at = (lambda o: o) if not lvl else (  # noqa: E731
            lambda o: np.round((o + patch / 2) / 2**lvl - 0.5 - (sz - 1) / 2).astype(np.int64))
        wy_, wx_ = at(oy), at(ox)
        oyl, oxl = np.repeat(wy_, Px), np.tile(wx_, Py)
        inside = (wy_.min() >= 0 and wx_.min() >= 0 and wy_.max() + sz <= h and wx_.max() + sz <= w)
        fb = fmask = None
        ext = np.arange(-1, sz + 1)
        even = all(len(v) < 2 or np.all(np.diff(v) == v[1] - v[0]) for v in (wy_, wx_))
        for it in range(iterations):
            if p is None and even:
                # with more iterations to come, this one only picks the integer references:
                # every other pixel does (when the patch grid allows)
                sub = 2 if (iterations > 1 and sz % 2 == 0 and (wy_ % 2 == 0).all() and (wx_ % 2 == 0).all()) else 1
                p, energy = _translation_whole(a, b, wy_, wx_, sz, sub)
                continue
            if p is None:  # unevenly spaced windows (a stride not divisible by 2**lvl)
                p = jnp.zeros((2, Py * Px), jnp.float32)
            if fb is None:  # (sz, P, sz) patches of f, once per level
                if stride == patch and lvl == 0:  # patches tile the image: a reshape and a row permutation
                    fb = b[:Py * sz, :Px * sz].reshape(Py, sz, Px * sz).transpose(1, 0, 2).reshape(sz, Py * Px, sz)
                else:
                    rows = oyl + np.arange(sz)[:, None]
                    fb, fint = _gather_runs(b, jnp.asarray(rows), jnp.asarray(oxl))
                    if not inside:  # a coarse window may reach past the image: those pixels do not count
                        cols = oxl[None, :] + np.arange(sz)[:, None]
                        fmask = (((rows >= 0) & (rows < h)) & fint).astype(jnp.float32), \
                            jnp.asarray(((cols >= 0) & (cols < w)).T, jnp.float32)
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
            if fmask is not None:
                wy, wx = wy * fmask[0], wx * fmask[1]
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

def _in_region(oy, ox, patch, region, shape):
    """The origins of the patches wholly inside ``region`` (top, bottom, left, right) px."""
    try:
        top, bottom, left, right = (int(v) for v in region)
    except (TypeError, ValueError):
        raise ValueError(f"region must be 4 static ints (top, bottom, left, right) px, got {region!r}") from None
    oy, ox = oy[(oy >= top) & (oy + patch <= bottom)], ox[(ox >= left) & (ox + patch <= right)]
    if not (len(oy) and len(ox)):
        raise ValueError(f"region {tuple(region)} holds no whole patch of {patch} px of the image {shape}")
    return oy, ox

def patch_origins(H: int, W: int, patch: int, stride: int):
    """Top-left (row, column) of each patch of ``flow_field``: two int arrays."""
    return np.arange(0, H - patch + 1, stride), np.arange(0, W - patch + 1, stride)

def patch_centers(H: int, W: int, patch: int, stride: int | None = None):
    """Centres (x, y) in pixels of ``flow_field``'s patches: arrays (Px,), (Py,)."""
    oy, ox = patch_origins(H, W, patch, patch if stride is None else stride)
    return ox + (patch - 1) / 2, oy + (patch - 1) / 2
