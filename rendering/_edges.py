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
the silhouette of an object in front that it just misses. With ``s`` an edge's lateral
offset from the ray (m) and ``w = d sigma_h`` the footprint's horizontal standard
deviation at the edge's depth ``d``, the share of the footprint beyond the edge is ``1 -
Phi(|s| / w)`` (a Gaussian over a half-plane), and what lies there is what a ray moved
sideways just past the edge sees (a cast from a shifted origin, one a side):

    I = (1 - c_l - c_r) I_ray + c_l I_left + c_r I_right

At ``s = 0`` both sides of an edge give the mean of its two surfaces: the image is
continuous in the camera's pose and the scene's geometry, but for the share of a
footprint beyond a second edge on the same side (jumps of ``1 - Phi`` of the edges'
separation over ``w``). Depth and object ids stay those of the ray itself; tops and
bottoms of prisms stay hard (a level ring at the horizon sees their sides, not caps).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from ._cpu import _BIG
from ._prisms import _NEAR, _Hit, _Rays, _prism_table
from .scene import Scene

KINDS = ("walls", "boxes", "cylinders")


def _edges(kind, q, o, dx, dy, nx, ny):
    """The lateral extent (smin, smax) of each prism (..., K) along the rays' left normal,
    the depths along the rays of the points at smin and smax, and an edge inside the
    extent where there is one: for boxes the offset of the nearest corner (the visible
    corner between two faces when it lies inside the extent; the texture's seam is at a
    corner), for cylinders that of the texture's seam where it faces the camera."""
    lat = lambda x, y: nx * (x - o[0]) + ny * (y - o[1])  # noqa: E731
    dep = lambda x, y: dx * (x - o[0]) + dy * (y - o[1])  # noqa: E731
    if kind == "cylinders":
        mx, my, r = q
        sc, dc = lat(mx, my), dep(mx, my)
        # the texture's seam (u = r atan2 jumps at the point facing -x), where it faces the camera
        seam = jnp.where(o[0] < mx - r, lat(mx - r, my), _BIG)
        return sc - r, sc + r, dc, dc, seam
    if kind == "walls":
        x0, y0 = q[0], q[1]
        x1, y1 = q[0] + q[2], q[1] + q[3]
        s0, s1, d0, d1 = lat(x0, y0), lat(x1, y1), dep(x0, y0), dep(x1, y1)
        lo = s0 < s1
        return (jnp.where(lo, s0, s1), jnp.where(lo, s1, s0), jnp.where(lo, d0, d1), jnp.where(lo, d1, d0), None)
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
    return smin, smax, dmin, dmax, sc


def nearest_edges(scene: Scene, o, ry: _Rays, hit: _Hit):
    """Per ray (R, C), on either side (left: ``s >= 0``, right: ``s < 0``), the edge nearest
    in angle (``|s|`` over its depth) that changes what the ray sees: ``((s_left,
    d_left), (s_right, d_right))``, ``s`` the signed lateral offset (m, along the ray's
    left normal; ``+-_BIG`` where there is none) and ``d`` its depth along the ray (m)."""
    best = {side: [jnp.full(hit.rho.shape, sgn * _BIG), jnp.ones_like(hit.rho), jnp.full(hit.rho.shape, _BIG)]
            for side, sgn in (("left", 1.0), ("right", -1.0))}
    dx, dy = ry.c[..., None], ry.s[..., None]
    tau = ry.tau[..., None]
    rho1 = hit.rho[..., None]
    for kind in KINDS:
        if not getattr(scene.capacity, kind):
            continue
        q, z, _, _, mask = _prism_table(scene, kind)
        K = mask.shape[0]
        q3 = [a[None, None, :] for a in q]
        smin, smax, dmin, dmax, inner_edge = _edges(kind, q3, o, dx, dy, -dy, dx)
        ids = scene.capacity.offsets()[kind] + jnp.arange(K, dtype=jnp.int32)
        mine = hit.oid[..., None] == ids[None, None, :]
        # a prism in front that the ray misses: its nearer end
        right = smin > 0
        e_miss, d_miss = jnp.where(right, smin, smax), jnp.where(right, dmin, dmax)
        z_at = o[2] + d_miss * tau
        front = (~mine & (right | (smax < 0)) & mask[None, None, :] & (d_miss > _NEAR) & (d_miss < rho1)
                 & (z_at >= z[0][None, None, :]) & (z_at <= z[1][None, None, :]))
        d_front = jnp.maximum(d_miss, _NEAR)
        d_hit = jnp.maximum(rho1, _NEAR)
        # the prism the ray hits: both ends of its extent, and an inner edge (a box's
        # visible corner, a cylinder's seam) on the side where it lies
        has_inner = inner_edge is not None
        inner = ((inner_edge > smin + 1e-6) & (inner_edge < smax - 1e-6)) if has_inner else None
        for side in ("left", "right"):
            if side == "left":
                e_hit = smax if not has_inner else jnp.where(inner & (inner_edge >= 0), inner_edge, smax)
                ok_hit, ok_front = mine & (smax >= 0), front & (e_miss >= 0)
            else:
                e_hit = smin if not has_inner else jnp.where(inner & (inner_edge < 0), inner_edge, smin)
                ok_hit, ok_front = mine & (smin < 0), front & (e_miss < 0)
            cand = jnp.where(ok_hit, e_hit, jnp.where(ok_front, e_miss, 0.0))
            dcand = jnp.where(ok_hit, d_hit, d_front)
            ang = jnp.where(ok_hit | ok_front, jnp.abs(cand) / dcand, _BIG)  # nearest in angle
            k = jnp.argmin(ang, -1)
            pick = lambda a: jnp.take_along_axis(a, k[..., None], -1)[..., 0]  # noqa: E731
            s_k, d_k, a_k = pick(cand), pick(dcand), pick(ang)
            b = best[side]
            better = a_k < b[2]
            b[0], b[1], b[2] = jnp.where(better, s_k, b[0]), jnp.where(better, d_k, b[1]), jnp.minimum(a_k, b[2])
    return (best["left"][0], best["left"][1]), (best["right"][0], best["right"][1])


def weights(ry: _Rays, edge):
    """``(weight, shift)`` of one side's edge ``(s, d)``: the share of the footprint beyond
    it, ``1 - Phi(|s| / w)``, and the lateral shift (m) of a ray just past it (0 where
    there is no edge)."""
    s, depth = edge
    has = jnp.abs(s) < _BIG
    w = jnp.maximum(jnp.where(has, depth, 1.0), _NEAR) * jnp.sqrt(ry.sh2)
    a = jnp.where(has, jnp.abs(s), 0.0)
    beyond = jnp.where(has, 0.5 * (1.0 - jax.lax.erf(a / (w * math.sqrt(2.0)))), 0.0)
    sign = jnp.where(s < 0, -1.0, 1.0)
    shift = jnp.where(has, s + sign * (1e-3 * w + 1e-6), 0.0)
    return beyond, shift
