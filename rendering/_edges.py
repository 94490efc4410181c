"""Soft edges: the vertical edges of walls, boxes and cylinders as each ray's footprint covers them.

Private to ``raycast``; used by rings built with ``Ring(soft_edges=True)``.

A point-sampled ray switches from one surface to another the moment an edge crosses it (an
object's silhouette, a box's corner between faces filtered differently, the corner of two
walls with different textures), so a ring's image jumps as the camera moves, and so does
everything estimated from it; a pathwise gradient sees none of these jumps. Measured: the
egomotion task's loss by the rings' separation (16 robots, central differences over +-1 %)
was mostly jumps, and its gradient was off by 330 %.

With soft edges each ray finds, on either side, the vertical edge nearest to it in angle
that changes what it sees: an end of the wall it hits (a silhouette or a corner), a
silhouette, the visible corner or the texture's seam of the box or cylinder it hits, or
the silhouette of an object in front that it just misses (nearer than the ray's hit, or
in front of or touching the line of the surface it hits, its tangent on a cylinder: at a
concave contact, a box against a wall or a wall ending at a box, both depths are equal,
and a ray on the wall's side jumped by 0.12 as the box's corner crossed it, one on the
box's side by 0.042 as the wall's end did). The share of the ray's Gaussian footprint
(horizontal standard deviation ``sigma_h``) beyond an edge at angle ``a`` is
``1 - Phi(a / sigma_h)``, and what lies there is what a ray moved sideways just past the
edge sees (a cast from a shifted origin); that ray's own nearest edge on the same
side cuts off the next strip (two levels):

    I = (1 - c_l1 - c_r1) I_ray + (c_l1 - c_l2) I_l1 + c_l2 I_l2 + (same on the right)

At ``a = 0`` both sides of an edge give the mean of its two surfaces: the image is
continuous in the camera's pose and the scene's geometry, but for the share beyond a
third edge on one side. Depth and object ids stay those of the ray itself; tops and
bottoms of prisms stay hard (a level ring at the horizon sees their sides, not caps).

Cost (64 rings of 250 units x 4 rays in textured rooms, this 2-core CPU): 2.6 us a ray
against 0.32 us with hard edges (five casts and shadings, and the edge search); compile
23 s against 6 s. The surface's line for contacts: 20 % of the soft render, 5-14 % of its
forward-mode derivative (64 rings in the obstacle task's corridor, both versions in one
process: 40.6-42.1 against 33.4-35.4 ms, 92-103 against 88-90 ms; a wall's line alone
cost nothing measurable).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from ._cpu import _BIG
from ._prisms import _NEAR, _Hit, _Rays, _prism_table
from .scene import Scene

KINDS = ("walls", "boxes", "cylinders")


def _slope(s0, d0, s1, d1):
    """The depth's slope along the line through (s0, d0) and (s1, d1) (bounded where the
    line runs nearly along the ray)."""
    ds = s1 - s0
    ds = jnp.where(jnp.abs(ds) < 1e-6, jnp.where(ds < 0, -1e-6, 1e-6), ds)
    return (d1 - d0) / ds


def _edges(kind, q, o, dx, dy, nx, ny, rho):
    """The lateral extent (smin, smax) of each prism (..., K) along the rays' left normal,
    the depths along the rays of the points at smin and smax, an edge inside the extent
    where there is one (for boxes the offset of the nearest corner: the visible corner
    between two faces when it lies inside the extent; the texture's seam is at a corner;
    for cylinders that of the texture's seam where it faces the camera), and the slope of
    the surface's line (its depth by lateral offset) where a ray hitting the prism at the
    horizontal distance ``rho`` meets it."""
    lat = lambda x, y: nx * (x - o[0]) + ny * (y - o[1])  # noqa: E731
    dep = lambda x, y: dx * (x - o[0]) + dy * (y - o[1])  # noqa: E731
    if kind == "cylinders":
        mx, my, r = q
        sc, dc = lat(mx, my), dep(mx, my)
        # the texture's seam (u = r atan2 jumps at the point facing -x), where it faces the camera
        seam = jnp.where(o[0] < mx - r, lat(mx - r, my), _BIG)
        # the tangent at the hit (0, rho): normal (-sc, rho - dc)
        return sc - r, sc + r, dc, dc, seam, _slope(0.0, 0.0, rho - dc, sc)
    if kind == "walls":
        x0, y0 = q[0], q[1]
        x1, y1 = q[0] + q[2], q[1] + q[3]
        s0, s1, d0, d1 = lat(x0, y0), lat(x1, y1), dep(x0, y0), dep(x1, y1)
        lo = s0 < s1
        return (jnp.where(lo, s0, s1), jnp.where(lo, s1, s0), jnp.where(lo, d0, d1), jnp.where(lo, d1, d0), None,
                _slope(s0, d0, s1, d1))
    bx, by, cs, sn, hx, hy = q
    pts = []
    for a in (-1.0, 1.0):
        for b in (-1.0, 1.0):
            cx = bx + cs * (a * hx) - sn * (b * hy)
            cy = by + sn * (a * hx) + cs * (b * hy)
            pts.append((lat(cx, cy), dep(cx, cy), (cx - o[0]) ** 2 + (cy - o[1]) ** 2))
    smin, dmin, smax, dmax = pts[0][0], pts[0][1], pts[0][0], pts[0][1]
    sc, rc = pts[0][0], pts[0][2]
    for s, d, r2 in pts[1:]:
        dmin, smin = jnp.where(s < smin, d, dmin), jnp.minimum(s, smin)
        dmax, smax = jnp.where(s > smax, d, dmax), jnp.maximum(s, smax)
        near = r2 < rc
        sc, rc = jnp.where(near, s, sc), jnp.minimum(r2, rc)
    # the face the ray meets: of the faces across it, the one whose depth there is rho's
    face, miss = jnp.zeros_like(smin), jnp.full(smin.shape, _BIG)
    for i, j in ((0, 1), (2, 3), (0, 2), (1, 3)):
        (si, di, _), (sj, dj, _) = pts[i], pts[j]
        k = _slope(si, di, sj, dj)
        off = jnp.where((jnp.minimum(si, sj) <= 0) & (jnp.maximum(si, sj) >= 0), jnp.abs(di - si * k - rho), _BIG)
        face, miss = jnp.where(off < miss, k, face), jnp.minimum(off, miss)
    return smin, smax, dmin, dmax, sc, face


def nearest_edges(scene: Scene, o, ry: _Rays, hit: _Hit, sides=("left", "right"), mirror=1.0):
    """Per ray (R, C) from ``o`` (x and y scalars or per ray (R, C), z), on either side
    (left: ``s >= 0``, right: ``s < 0``), the edge nearest in angle (``|s|`` over its
    depth) that changes what the ray sees: ``((s_left, a_left), (s_right, a_right))``,
    ``s`` the signed lateral offset (m, along the ray's left normal; ``+-_BIG`` where there
    is none) and ``a = |s| / depth`` its angle from the ray (rad; ``_BIG`` where none);
    ``sides``: those of ``("left", "right")`` to find, in that order; ``mirror``: -1 for
    the rays' mirror images (lateral offsets negated: the left side of the mirrored rays is
    the right of the rays).

    The prisms of a kind as a last axis (R, C, K). (Measured, one prism at a time with
    every array (R, C) and a running minimum: 0.35 against 1.3 us a ray alone, but 5-10x
    slower once the shifted rays' searches consumed it: XLA copied the chains of selects
    into them.)"""
    best = {side: [jnp.full(hit.rho.shape, sgn * _BIG), jnp.full(hit.rho.shape, _BIG)]
            for side, sgn in (("left", 1.0), ("right", -1.0)) if side in sides}
    dx, dy = ry.c[..., None], ry.s[..., None]
    tau = ry.tau[..., None]
    rho1 = hit.rho[..., None]
    o = tuple(a[..., None] if jnp.ndim(a) == 2 else a for a in o[:2]) + (o[2],)  # per-ray origins
    d_hit = jnp.maximum(rho1, _NEAR)
    # the line of the surface the ray hits (its tangent on a cylinder), as a depth along
    # the ray by lateral offset: ``rho1 + slope * s`` (slope 0 on a miss)
    slope = jnp.zeros(rho1.shape)
    geometry = []
    for kind in KINDS:
        if not getattr(scene.capacity, kind):
            continue
        q, z, _, _, mask = _prism_table(scene, kind)
        K = mask.shape[0]
        smin, smax, dmin, dmax, inner_edge, face = _edges(kind, [a[None, None, :] for a in q], o, dx, dy,
                                                           -mirror * dy, mirror * dx, rho1)
        ids = scene.capacity.offsets()[kind] + jnp.arange(K, dtype=jnp.int32)
        mine = hit.oid[..., None] == ids[None, None, :]
        slope = slope + jnp.sum(jnp.where(mine, face, 0.0), -1, keepdims=True)
        geometry.append((z, mask, smin, smax, dmin, dmax, inner_edge, mine))
    for z, mask, smin, smax, dmin, dmax, inner_edge, mine in geometry:
        # a prism in front that the ray misses: its nearer end, nearer than the hit or in
        # front of (or touching) the line of the surface the ray hits, where a ray turned
        # to it would meet it first (a box against a wall: a concave corner, where both
        # depths are equal)
        right = smin > 0
        e_miss, d_miss = jnp.where(right, smin, smax), jnp.where(right, dmin, dmax)
        z_at = o[2] + d_miss * tau
        ahead = rho1 + jnp.maximum(slope * e_miss, 0.0) + 1e-5 * (1.0 + rho1)
        front = (~mine & (right | (smax < 0)) & mask[None, None, :] & (d_miss > _NEAR) & (d_miss < ahead)
                 & (z_at >= z[0][None, None, :]) & (z_at <= z[1][None, None, :]))
        d_front = jnp.maximum(d_miss, _NEAR)
        # the prism the ray hits: both ends of its extent, and an inner edge (a box's
        # visible corner, a cylinder's seam) on the side where it lies
        inner = None if inner_edge is None else (inner_edge > smin + 1e-6) & (inner_edge < smax - 1e-6)
        for side in sides:
            if side == "left":
                e_hit = smax if inner is None else jnp.where(inner & (inner_edge >= 0), inner_edge, smax)
                ok_hit, ok_front = mine & (smax >= 0), front & (e_miss >= 0)
            else:
                e_hit = smin if inner is None else jnp.where(inner & (inner_edge < 0), inner_edge, smin)
                ok_hit, ok_front = mine & (smin < 0), front & (e_miss < 0)
            cand = jnp.where(ok_hit, e_hit, jnp.where(ok_front, e_miss, 0.0))
            ang = jnp.where(ok_hit | ok_front, jnp.abs(cand) / jnp.where(ok_hit, d_hit, d_front), _BIG)
            k = jnp.argmin(ang, -1)
            s_k = jnp.take_along_axis(cand, k[..., None], -1)[..., 0]
            a_k = jnp.min(ang, -1)
            b = best[side]
            better = a_k < b[1]
            b[0], b[1] = jnp.where(better, s_k, b[0]), jnp.minimum(a_k, b[1])
    return tuple((best[side][0], best[side][1]) for side in sides)


def weights(ry: _Rays, s, angle):
    """``(share, shift)`` of an edge at lateral offset ``s`` (m) and ``angle`` (rad) from a
    ray: the share of the ray's footprint beyond it, ``1 - Phi(angle / sigma_h)``, and the
    lateral shift (m) of a ray just past it (0 where there is no edge)."""
    has = angle < _BIG
    a = jnp.where(has, angle, 0.0)
    beyond = jnp.where(has, 0.5 * (1.0 - jax.lax.erf(a / (jnp.sqrt(ry.sh2) * math.sqrt(2.0)))), 0.0)
    # the shift from ``s`` alone: made to depend on the angle too (the running minimum's
    # other output), XLA copied the whole search into the shifted ray's (1.2 against 0.35
    # us a ray)
    sign = jnp.where(s < 0, -1.0, 1.0)
    shift = jnp.where(jnp.abs(s) < _BIG, s + sign * (2e-5 + 1e-4 * jnp.abs(s)), 0.0)  # 20 um past (footprints: mm-cm)
    return beyond, shift


def soft_intensity(scene: Scene, o, ry: _Rays, hit: _Hit, cast_from, shade, *, levels: int = 2):
    """The intensity of every ray (R, C) with soft edges: ``levels`` edges a side, each
    seen by a ray shifted just past it. ``cast_from((x, y))``: the nearest hits of rays
    from per-ray origins; ``shade(hit)``: intensities of a stacked hit (V, R, C).

    The footprint is cut at the edges into strips; the strip beyond the k-th edge of a
    side (its share ``1 - Phi(angle_k / sigma_h)``, less the share beyond the next edge) is seen
    by the ray just past the k-th edge, whose own nearest edge on that side is the next
    one. Two levels: a box seen almost edge-on has its silhouette and its corner within a
    footprint (a thin grazing face), and the strip beyond both is the far face.

    The program holds one edge search and one shifted cast: both sides are one batch (the
    right side is the left one of the mirrored rays), both levels one ``scan``. (Measured,
    64 rings of 1000 rays: written out, four shifted casts and three searches, compile
    35 s and its gradient's 184 s.)
    """
    shape = hit.rho.shape
    signs = jnp.array([1.0, -1.0], jnp.float32)

    def search(sign, origin, cur):
        (s, a), = nearest_edges(scene, (origin[0], origin[1], o[2]), ry, cur, sides=("left",), mirror=sign)
        return sign * s, a

    def level(carry, _):
        origin, cur, shift0, a0, prev = carry
        s, a = jax.vmap(search)(signs, origin, cur)
        # the edge's offset and angle from the unshifted ray (the angles of successive
        # edges add up; exact as the first edge reaches the ray); none stays none
        s, a = jnp.where(jnp.abs(s) < _BIG, s + shift0, s), jnp.where(a < _BIG, a + a0, a)
        share, shift = jax.vmap(lambda s, a: weights(ry, s, a))(s, a)
        share = jnp.minimum(share, prev)
        origin = (o[0] - shift * ry.s[None], o[1] + shift * ry.c[None])
        cur = jax.vmap(cast_from)(origin)
        return (origin, cur, shift, jnp.where(a < _BIG, a, 0.0), share), (cur, share)

    two = lambda a: jnp.broadcast_to(a, (2,) + shape)  # noqa: E731
    zero = jnp.zeros((2,) + shape, jnp.float32)
    init = ((two(o[0]), two(o[1])), jax.tree_util.tree_map(two, hit), zero, zero, zero + 1.0)
    _, (hits, shares) = jax.lax.scan(level, init, None, length=levels)  # (levels, 2, R, C)
    flat = jax.tree_util.tree_map(lambda a: a.reshape((-1,) + a.shape[2:]), hits)
    vals = shade(jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), hit, flat))
    v0, vals = vals[0], vals[1:].reshape((levels, 2) + shape)
    beyond_next = jnp.concatenate([shares[1:], jnp.zeros_like(shares[:1])])
    return (1.0 - shares[0, 0] - shares[0, 1]) * v0 + jnp.sum((shares - beyond_next) * vals, (0, 1))
