"""The ray caster: ``render(scene, camera, pose, t)``.

Cameras are level, so each pixel column has one azimuth: vertical geometry (walls, boxes,
cylinders) is intersected in 2-D once per column, giving the entry and exit distances of
the column's vertical plane through each prism; every ray of the column then only
compares heights. Horizontal planes, spheres and quads are intersected per ray in 3-D.
The ray parameter everywhere is ``rho``, the horizontal distance from the camera; the
ray's Euclidean length is ``rho * sqrt(1 + tan_el^2)``.

Images are smooth functions of pose, camera and texture parameters away from occlusion
edges: the texture under each ray is filtered by the ray's footprint (see
``textures.py``). At an occlusion edge the hit object switches and the image jumps; use
``Ring(samples=...)`` to spread rays over the acceptance function there.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import textures as tx
from ._util import is_concrete, safe_div, safe_sqrt
from .cameras import Pinhole, RayGrid, Rig, Ring
from .scene import Scene

MAX_RANGE = 1000.0  # m: depth reported for rays that hit nothing
_BIG = 1e7
_NEAR = 1e-4  # m: hits closer than this are ignored
_FOOT_MIN_COS = 0.05  # grazing incidence limit of the footprint computation


class Render(NamedTuple):
    """What a camera sees.

    intensity: image (camera.image_shape), background value where nothing is hit.
    depth: Euclidean distance from the optical centre to the hit (m); ``MAX_RANGE`` on a miss.
    object_id: int32 id of the object hit (``Capacity.offsets``), -1 on a miss.
    """

    intensity: jax.Array
    depth: jax.Array
    object_id: jax.Array


def check_pose(pose) -> None:
    """Raise ``ValueError`` if a concrete ``pose`` is not a finite ``(x, y, yaw)``."""
    if not is_concrete(pose):
        return
    p = np.asarray(pose)
    if p.shape != (3,):
        raise ValueError(f"pose must have shape (3,) = (x, y, yaw), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"pose must be finite, got {p.tolist()}")


def render(scene: Scene, camera: Ring | Pinhole | Rig, pose, t=0.0) -> Render:
    """Render what ``camera`` sees from robot ``pose = (x, y, yaw)`` at time ``t`` (s).

    Works under ``jit``, ``vmap`` (over poses, scenes, cameras, times) and ``grad``.
    Output shapes are ``camera.image_shape``.
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"scene must be a rendering.Scene, got {type(scene).__name__}")
    if not isinstance(camera, (Ring, Pinhole, Rig)):
        raise ValueError(f"camera must be a Ring, Pinhole or Rig, got {type(camera).__name__}")
    check_pose(pose)
    if is_concrete(t) and not np.all(np.isfinite(np.asarray(t))):
        raise ValueError(f"t must be finite, got {t!r}")
    return _render(scene, camera, jnp.asarray(pose, jnp.float32), jnp.asarray(t, jnp.float32))


@jax.jit
def _render(scene, camera, pose, t) -> Render:
    if isinstance(camera, Rig):
        cam = camera.camera
        return jax.vmap(lambda m: _render_view(scene, cam, pose, m, t))(camera.mounts)
    return _render_view(scene, camera, pose, jnp.zeros(3, jnp.float32), t)


def _render_view(scene, cam, pose, mount, t) -> Render:
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    ox = pose[0] + c * mount[0] - s * mount[1]
    oy = pose[1] + s * mount[0] + c * mount[1]
    h = jnp.asarray(cam.height if isinstance(cam, Ring) else cam.mount_height, jnp.float32)
    grid = cam.grid()
    inten, depth, oid = cast(scene, grid, jnp.stack([ox, oy]), h, pose[2] + mount[2], t)
    return Render(cam.combine(inten), cam.combine(depth), cam.combine_ids(oid))


class _Hit(NamedTuple):
    rho: jax.Array  # (C, R) horizontal distance, _BIG on a miss
    oid: jax.Array  # (C, R) int32
    tex: jax.Array  # (C, R) int32
    u: jax.Array
    v: jax.Array
    normal: tuple  # 3 arrays (C, R): unit surface normal (either side)
    eu: tuple  # 3 arrays: unit direction of increasing u
    ev: tuple  # 3 arrays: unit direction of increasing v


def _cross2(ax, ay, bx, by):
    return ax * by - ay * bx


def _prisms(scene: Scene, c, d):
    """Per-column 2-D entry and exit distances through walls, boxes and cylinders.

    c: (2,) camera xy; d: (C, 2) unit column directions. Returns ``rin``, ``rout``, ``ok``
    (C, K) and per-prism (K, ...) attributes (kind 0 wall, 1 box, 2 cylinder, and a
    parameter row from which ``_prism_surface`` rebuilds the hit's frame), K = walls +
    boxes + cylinders. Only the cheap distance tests are done per (column, prism).
    """
    cap = scene.capacity
    off = cap.offsets()
    dx, dy = d[:, 0:1], d[:, 1:2]
    parts = []
    if cap.walls:
        w = scene.walls
        e = w.p1 - w.p0
        L = jnp.sqrt(jnp.sum(e * e, -1))
        ex, ey = e[None, :, 0], e[None, :, 1]
        wx, wy = w.p0[None, :, 0] - c[0], w.p0[None, :, 1] - c[1]
        den = _cross2(dx, dy, ex, ey)
        inv = safe_div(1.0, den)
        rho = _cross2(wx, wy, ex, ey) * inv
        sfrac = _cross2(wx, wy, dx, dy) * inv
        ok = w.mask[None] & (jnp.abs(den) > 1e-9) & (rho > _NEAR) & (sfrac >= 0) & (sfrac <= 1)
        ex, ey = ex[0], ey[0]
        prm = jnp.stack([w.p0[:, 0], w.p0[:, 1], ex / L, ey / L, L * 0, L * 0], -1)
        parts.append((rho, rho, ok, w.z, jnp.zeros(cap.walls, bool), w.tex,
                      off["walls"] + jnp.arange(cap.walls), jnp.zeros(cap.walls, jnp.int32), prm))
    if cap.boxes:
        b = scene.boxes
        cs, sn = jnp.cos(b.yaw)[None], jnp.sin(b.yaw)[None]
        fx, fy = c[0] - b.center[None, :, 0], c[1] - b.center[None, :, 1]
        o_x, o_y = cs * fx + sn * fy, -sn * fx + cs * fy
        lx, ly = cs * dx + sn * dy, -sn * dx + cs * dy
        hx, hy = b.half[None, :, 0], b.half[None, :, 1]
        ix, iy = safe_div(1.0, lx, eps=1e-9), safe_div(1.0, ly, eps=1e-9)
        t1x, t2x = (-hx - o_x) * ix, (hx - o_x) * ix
        t1y, t2y = (-hy - o_y) * iy, (hy - o_y) * iy
        rin = jnp.maximum(jnp.minimum(t1x, t2x), jnp.minimum(t1y, t2y))
        rout = jnp.minimum(jnp.maximum(t1x, t2x), jnp.maximum(t1y, t2y))
        ok = b.mask[None] & (rin < rout) & (rin > _NEAR)
        prm = jnp.stack([b.center[:, 0], b.center[:, 1], cs[0], sn[0], hx[0], hy[0]], -1)
        parts.append((rin, rout, ok, b.z, jnp.ones(cap.boxes, bool), b.tex,
                      off["boxes"] + jnp.arange(cap.boxes), jnp.ones(cap.boxes, jnp.int32), prm))
    if cap.cylinders:
        cy = scene.cylinders
        fx, fy = c[0] - cy.center[None, :, 0], c[1] - cy.center[None, :, 1]
        bb = dx * fx + dy * fy
        q = fx * fx + fy * fy - cy.radius[None] ** 2
        disc = bb * bb - q
        ok0 = cy.mask[None] & (q > 0) & (disc > 0)
        sq = safe_sqrt(jnp.where(ok0, disc, 0.0))
        rin, rout = -bb - sq, -bb + sq
        ok = ok0 & (rin > _NEAR)
        r = cy.radius
        prm = jnp.stack([cy.center[:, 0], cy.center[:, 1], r, r * 0, r * 0, r * 0], -1)
        parts.append((rin, rout, ok, cy.z, jnp.ones(cap.cylinders, bool), cy.tex,
                      off["cylinders"] + jnp.arange(cap.cylinders),
                      jnp.full(cap.cylinders, 2, jnp.int32), prm))
    if not parts:
        return None
    names = ("rin", "rout", "ok", "z", "caps", "tex", "oid", "kind", "prm")
    return {n: jnp.concatenate([p[i] for p in parts], axis=1 if i < 3 else 0)
            for i, n in enumerate(names)}


def _prism_surface(kind, prm, px, py):
    """Side-surface frame of the chosen prism at hit point ``(px, py)``: u, normal, tangent."""
    a0, a1, a2, a3, a4, a5 = (prm[..., i] for i in range(6))
    rx, ry = px - a0, py - a1
    # wall: a2, a3 = unit direction
    u_w = rx * a2 + ry * a3
    # box: a2, a3 = cos, sin of yaw; a4, a5 = half sizes
    lx, ly = a2 * rx + a3 * ry, -a3 * rx + a2 * ry
    xface = jnp.abs(lx) * safe_div(1.0, a4) > jnp.abs(ly) * safe_div(1.0, a5)
    u_b = jnp.where(xface, ly + a5, lx + a4)
    nlx = jnp.where(xface, jnp.where(lx < 0, -1.0, 1.0), 0.0)
    nly = jnp.where(xface, 0.0, jnp.where(ly < 0, -1.0, 1.0))
    tlx, tly = jnp.where(xface, 0.0, 1.0), jnp.where(xface, 1.0, 0.0)
    # cylinder: a2 = radius
    r = jnp.where(kind == 2, a2, 1.0)
    cnx, cny = rx / r, ry / r
    inside = (kind == 2) & (cnx * cnx + cny * cny > 1e-12)
    u_c = r * jnp.arctan2(jnp.where(inside, cny, 0.0), jnp.where(inside, cnx, 1.0))
    u = jnp.select([kind == 0, kind == 1], [u_w, u_b], u_c)
    nx = jnp.select([kind == 0, kind == 1], [a3, a2 * nlx - a3 * nly], cnx)
    ny = jnp.select([kind == 0, kind == 1], [-a2, a3 * nlx + a2 * nly], cny)
    ex = jnp.select([kind == 0, kind == 1], [a2, a2 * tlx - a3 * tly], -cny)
    ey = jnp.select([kind == 0, kind == 1], [a3, a3 * tlx + a2 * tly], cnx)
    return u, nx, ny, ex, ey


def _miss_hit(shape) -> _Hit:
    z = jnp.zeros(shape)
    v3 = (z, z, z)
    return _Hit(jnp.full(shape, _BIG), jnp.full(shape, -1, jnp.int32), jnp.zeros(shape, jnp.int32),
                z, z, v3, v3, v3)


def _horizontal_frame(up):
    """Frame of a horizontal surface; ``up`` (C, R) is +1 or -1 (the normal's z)."""
    zeros, ones = jnp.zeros_like(up), jnp.ones_like(up)
    return (zeros, zeros, up), (ones, zeros, zeros), (zeros, ones, zeros)


def _pick3(cond, a, b):
    return tuple(jnp.where(cond, x, y) for x, y in zip(a, b))


def _prism_hit(P, o, cosp, sinp, tau) -> _Hit:
    h = o[2]
    rin, rout = P["rin"][:, None, :], P["rout"][:, None, :]
    zlo, zhi = P["z"][None, None, :, 0], P["z"][None, None, :, 1]
    tt = tau[:, :, None]
    z_in = h + rin * tt
    side = P["ok"][:, None, :] & (z_in >= zlo) & (z_in <= zhi)
    zc = jnp.where(tt < 0, zhi, zlo)
    rc = safe_div(zc - h, tt, eps=1e-9)
    cap = (P["caps"][None, None] & P["ok"][:, None, :] & ~side & (jnp.abs(tt) > 1e-9)
           & (rc >= rin) & (rc <= rout) & (rc > _NEAR))
    rhit = jnp.where(side, rin, jnp.where(cap, rc, _BIG))
    k = jnp.argmin(rhit, axis=-1)  # (C, R)
    valid = jnp.min(rhit, axis=-1) < _BIG

    rin_k = jnp.take_along_axis(P["rin"], k, axis=1)  # (C, R)
    zlo_k, zhi_k = P["z"][:, 0][k], P["z"][:, 1][k]
    zin_k = h + rin_k * tau
    side_k = (zin_k >= zlo_k) & (zin_k <= zhi_k)
    rc_k = safe_div(jnp.where(tau < 0, zhi_k, zlo_k) - h, tau, eps=1e-9)
    rho = jnp.where(valid, jnp.where(side_k, rin_k, rc_k), _BIG)
    px, py = o[0] + rho * cosp[:, None], o[1] + rho * sinp[:, None]
    prm = jnp.stack([P["prm"][:, i][k] for i in range(P["prm"].shape[1])], -1)
    u_s, n2x, n2y, e2x, e2y = _prism_surface(P["kind"][k], prm, px, py)
    zeros, ones = jnp.zeros_like(rho), jnp.ones_like(rho)
    cn, ceu, cev = _horizontal_frame(jnp.where(tau < 0, 1.0, -1.0) + zeros)
    normal = _pick3(side_k, (n2x, n2y, zeros), cn)
    eu = _pick3(side_k, (e2x, e2y, zeros), ceu)
    ev = _pick3(side_k, (zeros, zeros, ones), cev)
    u = jnp.where(side_k, u_s, px)
    v = jnp.where(side_k, h + rho * tau, py)
    oid = jnp.where(valid, P["oid"][k], -1).astype(jnp.int32)
    return _Hit(rho, oid, P["tex"][k], u, v, normal, eu, ev)


def _plane_hit(scene, o, cosp, sinp, tau) -> _Hit:
    pl = scene.planes
    h = o[2]
    tt = tau[:, :, None]
    r = safe_div(pl.z[None, None] - h, tt, eps=1e-9)
    ok = pl.mask[None, None] & (jnp.abs(tt) > 1e-9) & (r > _NEAR)
    rr = jnp.where(ok, r, _BIG)
    k = jnp.argmin(rr, -1)
    valid = jnp.min(rr, -1) < _BIG
    rho = jnp.where(valid, safe_div(pl.z[k] - h, tau, eps=1e-9), _BIG)
    px, py = o[0] + rho * cosp[:, None], o[1] + rho * sinp[:, None]
    normal, eu, ev = _horizontal_frame(jnp.where(tau < 0, 1.0, -1.0) + jnp.zeros_like(rho))
    oid = jnp.where(valid, scene.capacity.offsets()["planes"] + k, -1).astype(jnp.int32)
    return _Hit(rho, oid, pl.tex[k], px, py, normal, eu, ev)


def _dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _sphere_hit(scene, o, D) -> _Hit:
    """D: ray direction per unit horizontal distance, 3 arrays (C, R)."""
    sp = scene.spheres
    f = tuple(o[i] - sp.center[None, None, :, i] for i in range(3))  # (1, 1, S) each
    Dx, Dy, Dz = (d[..., None] for d in D)
    a = Dx * Dx + Dy * Dy + Dz * Dz
    b = Dx * f[0] + Dy * f[1] + Dz * f[2]  # (C, R, S)
    q = f[0] ** 2 + f[1] ** 2 + f[2] ** 2 - sp.radius[None, None] ** 2
    disc = b * b - a * q
    ok = sp.mask[None, None] & (q > 0) & (disc > 0)
    r = (-b - safe_sqrt(jnp.where(ok, disc, 0.0))) / a
    ok = ok & (r > _NEAR)
    rr = jnp.where(ok, r, _BIG)
    k = jnp.argmin(rr, -1)
    valid = jnp.min(rr, -1) < _BIG
    rho = jnp.where(valid, jnp.take_along_axis(r, k[..., None], -1)[..., 0], _BIG)
    rad = sp.radius[k]
    n = tuple((o[i] + rho * D[i] - sp.center[:, i][k]) / rad for i in range(3))
    n = _pick3(valid, n, (jnp.ones_like(rho), jnp.zeros_like(rho), jnp.zeros_like(rho)))
    lon = jnp.arctan2(n[1], n[0])
    zeros = jnp.zeros_like(rho)
    eu = (-jnp.sin(lon), jnp.cos(lon), zeros)
    ev = (zeros, zeros, jnp.ones_like(rho))
    oid = jnp.where(valid, scene.capacity.offsets()["spheres"] + k, -1).astype(jnp.int32)
    return _Hit(rho, oid, sp.tex[k], rad * lon, o[2] + rho * D[2], n, eu, ev)


def _quad_hit(scene, o, D) -> _Hit:
    qd = scene.quads
    n = jnp.cross(qd.axis_u, qd.axis_v)  # (Q, 3)
    Dq = tuple(d[..., None] for d in D)
    col = lambda a: tuple(a[None, None, :, i] for i in range(3))  # noqa: E731
    nq, uq, vq = col(n), col(qd.axis_u), col(qd.axis_v)
    den = _dot3(Dq, nq)  # (C, R, Q)
    rel = tuple(o[i] - qd.center[None, None, :, i] for i in range(3))
    r = safe_div(-_dot3(nq, rel), den, eps=1e-9)
    lu = _dot3(rel, uq) + r * _dot3(Dq, uq)
    lv = _dot3(rel, vq) + r * _dot3(Dq, vq)
    ok = (qd.mask[None, None] & (jnp.abs(den) > 1e-9) & (r > _NEAR)
          & (jnp.abs(lu) <= qd.half[None, None, :, 0]) & (jnp.abs(lv) <= qd.half[None, None, :, 1]))
    rr = jnp.where(ok, r, _BIG)
    k = jnp.argmin(rr, -1)
    valid = jnp.min(rr, -1) < _BIG
    pick = lambda a: jnp.take_along_axis(a, k[..., None], -1)[..., 0]  # noqa: E731
    rho = jnp.where(valid, pick(r), _BIG)
    oid = jnp.where(valid, scene.capacity.offsets()["quads"] + k, -1).astype(jnp.int32)
    g3 = lambda v3: tuple(c[0, 0][k] for c in v3)  # noqa: E731
    return _Hit(rho, oid, qd.tex[k], pick(lu), pick(lv), g3(nq), g3(uq), g3(vq))


def _nearest(hits: list[_Hit]) -> _Hit:
    best = hits[0]
    for hh in hits[1:]:
        closer = hh.rho < best.rho
        best = jax.tree_util.tree_map(lambda a, b: jnp.where(closer, a, b), hh, best)
    return best


def cast(scene: Scene, grid: RayGrid, xy, height, heading, t):
    """Cast a camera's ray grid from ``(xy, height)`` facing ``heading`` (rad) at time ``t``.

    Returns intensity, depth (m) and object id, each (C, R).
    """
    cap = scene.capacity
    phi = heading + grid.azimuth
    cosp, sinp = jnp.cos(phi), jnp.sin(phi)
    tau = grid.tan_el
    o = (xy[0], xy[1], height)
    shape = tau.shape
    hits = []
    P = _prisms(scene, xy, jnp.stack([cosp, sinp], -1))
    if P is not None:
        hits.append(_prism_hit(P, o, cosp, sinp, tau))
    if cap.planes:
        hits.append(_plane_hit(scene, o, cosp, sinp, tau))
    if cap.spheres or cap.quads:
        D = (jnp.broadcast_to(cosp[:, None], shape), jnp.broadcast_to(sinp[:, None], shape), tau)
        if cap.spheres:
            hits.append(_sphere_hit(scene, o, D))
        if cap.quads:
            hits.append(_quad_hit(scene, o, D))
    hit = _nearest(hits) if hits else _miss_hit(shape)

    valid = hit.rho < _BIG
    inv_norm = jax.lax.rsqrt(1.0 + tau * tau)
    dist = jnp.where(valid, hit.rho, 1.0) / inv_norm
    # Footprint covariance in texture coordinates: a ray offset by angle (a_h, a_v) moves
    # the hit by dist * A (a_h e_h + a_v e_v), A = I - d n^T / (n.d); texture coordinate i
    # moves by dist * (A^T e_i) . (a_h e_h + a_v e_v).
    cx, sx = cosp[:, None] * inv_norm, sinp[:, None] * inv_norm
    d = (cx, sx, tau * inv_norm)
    zeros = jnp.zeros_like(tau)
    e_h = (-jnp.broadcast_to(sinp[:, None], shape), jnp.broadcast_to(cosp[:, None], shape), zeros)
    e_v = (-tau * cx, -tau * sx, inv_norm + zeros)
    nd = _dot3(hit.normal, d)
    nd = jnp.where(jnp.abs(nd) < _FOOT_MIN_COS, jnp.where(nd < 0, -_FOOT_MIN_COS, _FOOT_MIN_COS), nd)
    fu, fv = _dot3(d, hit.eu) / nd, _dot3(d, hit.ev) / nd
    a_u = tuple(e - n * fu for e, n in zip(hit.eu, hit.normal))
    a_v = tuple(e - n * fv for e, n in zip(hit.ev, hit.normal))
    hu, hv = _dot3(e_h, a_u), _dot3(e_h, a_v)
    vu, vv = _dot3(e_v, a_u), _dot3(e_v, a_v)
    sh2, sv2 = grid.sigma_h**2, grid.sigma_v**2
    t2 = dist * dist
    cov = (t2 * (sh2 * hu * hu + sv2 * vu * vu),
           t2 * (sh2 * hu * hv + sv2 * vu * vv),
           t2 * (sh2 * hv * hv + sv2 * vv * vv))
    table = tx.fourier_table(scene.textures, cap.components)
    u, v = jnp.where(valid, hit.u, 0.0), jnp.where(valid, hit.v, 0.0)
    inten = tx.shade(scene.textures, table, hit.tex, u, v, cov, t,
                     components=cap.components, has_images=cap.images > 0)
    inten = jnp.where(valid, inten, scene.background)
    depth = jnp.where(valid, dist, MAX_RANGE)
    return inten, depth, hit.oid
