"""Ray geometry of the caster: hits, footprints, and the vertical prisms' intervals.

Private to ``raycast``. Rays are laid out (R, C); ``rho`` is the horizontal distance from
the camera. A hit's footprint is the covariance of the texture coordinates over the
ray's acceptance (textures are filtered by it). A prism's interval ``(rin, rout, ok)`` is
the horizontal range of a column inside its footprint; ``rin <= _NEAR`` with ``ok`` means
the camera stands inside the footprint (over or under a box or cylinder): no side faces
it, its caps may.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._cpu import _BIG, atan2, cos_sin
from .checks import safe_div, safe_sqrt
from .scene import Scene

_NEAR = 1e-4  # m: hits closer than this are ignored
_FOOT_MIN_COS = 0.05  # grazing incidence limit of the footprint computation

class _Hit(NamedTuple):
    rho: jax.Array  # (R, C) horizontal distance, _BIG on a miss
    oid: jax.Array  # (R, C) int32
    tex: jax.Array  # (R, C) int32
    u: jax.Array
    v: jax.Array
    cov: tuple  # 3 arrays (R, C): footprint covariance (uu, uv, vv) in texture m^2

class _Rays(NamedTuple):
    """Per-ray quantities shared by every kind's footprint (all broadcast to (R, C))."""

    c: jax.Array  # cos of the column azimuth (world frame)
    s: jax.Array
    tau: jax.Array  # tan of elevation
    inv: jax.Array  # 1 / sqrt(1 + tau^2)
    sh2: jax.Array  # footprint angular variances (rad^2)
    sv2: jax.Array

def _clamp_cos(nd):
    """Keep |cos incidence| >= _FOOT_MIN_COS (grazing rays get a bounded footprint)."""
    return jnp.where(jnp.abs(nd) < _FOOT_MIN_COS, jnp.where(nd < 0, -_FOOT_MIN_COS, _FOOT_MIN_COS), nd)

def _cov(rho, ry: _Rays, hu, hv, vu, vv):
    """Footprint covariance from the texture-coordinate Jacobian (per unit distance)."""
    t2 = (jnp.where(rho < _BIG, rho, 1.0) / ry.inv) ** 2
    return (t2 * (ry.sh2 * hu * hu + ry.sv2 * vu * vu),
            t2 * (ry.sh2 * hu * hv + ry.sv2 * vu * vv),
            t2 * (ry.sh2 * hv * hv + ry.sv2 * vv * vv))

def _foot_vertical(rho, ry: _Rays, nx, ny, ex, ey):
    """Vertical surface: normal (nx, ny, 0), u along (ex, ey, 0), v up."""
    D = nx * ry.c + ny * ry.s  # (n . d) / inv
    Dc = _clamp_cos(D * ry.inv) / ry.inv
    r = 1.0 / Dc
    P = -ry.s * nx + ry.c * ny  # e_h . n
    E = ex * ry.c + ey * ry.s
    G = -ry.s * ex + ry.c * ey  # e_h . e_u
    hu = G - P * E * r
    hv = -P * ry.tau * r
    vu = -ry.tau * ry.inv * E * (1.0 - D * r)
    vv = ry.inv * (1.0 + ry.tau * ry.tau * D * r)
    return _cov(rho, ry, hu, hv, vu, vv)

def _foot_horizontal(rho, ry: _Rays, nz):
    """Horizontal surface: normal (0, 0, nz), u along x, v along y."""
    ndc = _clamp_cos(nz * ry.tau * ry.inv)
    fu, fv = ry.c * ry.inv / ndc, ry.s * ry.inv / ndc
    vu = -ry.tau * ry.c * ry.inv - ry.inv * nz * fu
    vv = -ry.tau * ry.s * ry.inv - ry.inv * nz * fv
    return _cov(rho, ry, -ry.s, ry.c, vu, vv)

def _foot_general(rho, ry: _Rays, normal, eu, ev):
    zeros = jnp.zeros_like(rho)
    d = (ry.c * ry.inv, ry.s * ry.inv, ry.tau * ry.inv)
    e_h = (-ry.s, ry.c, zeros)
    e_v = (-ry.tau * d[0], -ry.tau * d[1], ry.inv + zeros)
    nd = _clamp_cos(_dot3(normal, d))
    fu, fv = _dot3(d, eu) / nd, _dot3(d, ev) / nd
    a_u = tuple(e - n * fu for e, n in zip(eu, normal))
    a_v = tuple(e - n * fv for e, n in zip(ev, normal))
    return _cov(rho, ry, _dot3(e_h, a_u), _dot3(e_h, a_v), _dot3(e_v, a_u), _dot3(e_v, a_v))

def _cross2(ax, ay, bx, by):
    return ax * by - ay * bx

def _wall_interval(q, cx, cy, dx, dy):
    p0x, p0y, ex, ey = q[0], q[1], q[2], q[3]
    wx, wy = p0x - cx, p0y - cy
    den = _cross2(dx, dy, ex, ey)
    inv = safe_div(1.0, den, saturate=True)
    rho = _cross2(wx, wy, ex, ey) * inv
    sfrac = _cross2(wx, wy, dx, dy) * inv
    ok = (jnp.abs(den) > 1e-9) & (rho > _NEAR) & (sfrac >= 0) & (sfrac <= 1)
    return rho, rho, ok

def _box_interval(q, cx, cy, dx, dy):
    bx, by, cs, sn, hx, hy = q[0], q[1], q[2], q[3], q[4], q[5]
    fx, fy = cx - bx, cy - by
    o_x, o_y = cs * fx + sn * fy, -sn * fx + cs * fy
    lx, ly = cs * dx + sn * dy, -sn * dx + cs * dy
    ix, iy = safe_div(1.0, lx, eps=1e-9, saturate=True), safe_div(1.0, ly, eps=1e-9, saturate=True)
    t1x, t2x = (-hx - o_x) * ix, (hx - o_x) * ix
    t1y, t2y = (-hy - o_y) * iy, (hy - o_y) * iy
    rin = jnp.maximum(jnp.minimum(t1x, t2x), jnp.minimum(t1y, t2y))
    rout = jnp.minimum(jnp.maximum(t1x, t2x), jnp.maximum(t1y, t2y))
    # rin <= 0 < rout: the camera stands inside the footprint (over or under the box): no
    # side in front of it, but its caps are (the consumers check rin > _NEAR for a side)
    return rin, rout, (rin < rout) & (rout > _NEAR)

def _cylinder_interval(q, cx, cy, dx, dy):
    mx, my, r = q[0], q[1], q[2]
    fx, fy = cx - mx, cy - my
    bb = dx * fx + dy * fy
    # disc = bb^2 - (|f|^2 - r^2), computed as r^2 - |f - bb d|^2 (the squared distance of the
    # ray's closest approach): the plain form cancels |f|^2 against bb^2 and loses (D / r)^2
    # in precision at grazing incidence (0.06 mm at 89 deg, 4 m; now float32's limit)
    lx, ly = fx - bb * dx, fy - bb * dy
    disc = r * r - (lx * lx + ly * ly)
    ok = disc > 0  # the camera inside the footprint (over or under the cylinder) is caught below
    sq = safe_sqrt(jnp.where(ok, disc, 0.0))
    rin, rout = -bb - sq, -bb + sq
    return rin, rout, ok & (rout > _NEAR)

def _wall_surface(q, px, py):
    ex, ey = q[2], q[3]
    L = jnp.sqrt(ex * ex + ey * ey)
    tx_, ty_ = ex / L, ey / L
    return (px - q[0]) * tx_ + (py - q[1]) * ty_, ty_, -tx_, tx_, ty_

def _box_surface(q, px, py):
    bx, by, cs, sn, hx, hy = q[0], q[1], q[2], q[3], q[4], q[5]
    rx, ry = px - bx, py - by
    lx, ly = cs * rx + sn * ry, -sn * rx + cs * ry
    xface = jnp.abs(lx) * hy > jnp.abs(ly) * hx
    u = jnp.where(xface, ly + hy, lx + hx)
    nlx = jnp.where(xface, jnp.where(lx < 0, -1.0, 1.0), 0.0)
    nly = jnp.where(xface, 0.0, jnp.where(ly < 0, -1.0, 1.0))
    tlx, tly = jnp.where(xface, 0.0, 1.0), jnp.where(xface, 1.0, 0.0)
    return u, cs * nlx - sn * nly, sn * nlx + cs * nly, cs * tlx - sn * tly, sn * tlx + cs * tly

def _cylinder_surface(q, px, py):
    r = q[2]
    nx, ny = (px - q[0]) / r, (py - q[1]) / r
    ok = nx * nx + ny * ny > 1e-12
    u = r * atan2(jnp.where(ok, ny, 0.0), jnp.where(ok, nx, 1.0))
    return u, nx, ny, -ny, nx

def _prism_table(scene: Scene, kind: str):
    """Parameter columns (n, K), z range (2, K), caps flag, textures, mask of one kind."""
    if kind == "walls":
        w = scene.walls
        e = w.p1 - w.p0
        return jnp.stack([w.p0[:, 0], w.p0[:, 1], e[:, 0], e[:, 1]]), w.z.T, False, w.tex, w.mask
    if kind == "boxes":
        b = scene.boxes
        q = jnp.stack([b.center[:, 0], b.center[:, 1], *cos_sin(b.yaw), b.half[:, 0], b.half[:, 1]])
        return q, b.z.T, True, b.tex, b.mask
    c = scene.cylinders
    return jnp.stack([c.center[:, 0], c.center[:, 1], c.radius]), c.z.T, True, c.tex, c.mask

_PRISMS = {"walls": (_wall_interval, _wall_surface), "boxes": (_box_interval, _box_surface),
           "cylinders": (_cylinder_interval, _cylinder_surface)}

def _dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]

def _pick3(cond, a, b):
    return tuple(jnp.where(cond, x, y) for x, y in zip(a, b))
