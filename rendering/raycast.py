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
    pose = jnp.asarray(pose, jnp.float32)
    t = jnp.asarray(t, jnp.float32)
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
    normal: jax.Array  # (C, R, 3)
    eu: jax.Array  # (C, R, 3)
    ev: jax.Array  # (C, R, 3)


def _cross2(ax, ay, bx, by):
    return ax * by - ay * bx


def _prisms(scene: Scene, c, d):
    """Per-column 2-D intersections with walls, boxes and cylinders.

    c: (2,) camera xy; d: (C, 2) unit column directions. Returns per (C, K) arrays and
    per-prism (K,) attributes, K = walls + boxes + cylinders.
    """
    cap = scene.capacity
    off = cap.offsets()
    dx, dy = d[:, 0:1], d[:, 1:2]
    parts = []
    if cap.walls:
        w = scene.walls
        e = w.p1 - w.p0
        L = jnp.sqrt(jnp.sum(e * e, -1))
        ex, ey = e[:, 0], e[:, 1]
        wx, wy = w.p0[:, 0] - c[0], w.p0[:, 1] - c[1]
        den = _cross2(dx, dy, ex, ey)
        rho = safe_div(_cross2(wx, wy, ex, ey), den)
        sfrac = safe_div(_cross2(wx, wy, dx, dy), den)
        ok = w.mask & (jnp.abs(den) > 1e-9) & (rho > _NEAR) & (sfrac >= 0) & (sfrac <= 1)
        n2 = jnp.stack([ey / L, -ex / L], -1)
        eu2 = jnp.stack([ex / L, ey / L], -1)
        shp = rho.shape
        parts.append(dict(rin=rho, rout=rho, ok=ok, u=sfrac * L,
                          n2=jnp.broadcast_to(n2, shp + (2,)), eu2=jnp.broadcast_to(eu2, shp + (2,)),
                          z=w.z, caps=jnp.zeros(cap.walls, bool), tex=w.tex,
                          oid=off["walls"] + jnp.arange(cap.walls)))
    if cap.boxes:
        b = scene.boxes
        cs, sn = jnp.cos(b.yaw), jnp.sin(b.yaw)
        fx, fy = c[0] - b.center[:, 0], c[1] - b.center[:, 1]
        o_x, o_y = cs * fx + sn * fy, -sn * fx + cs * fy
        lx, ly = cs * dx + sn * dy, -sn * dx + cs * dy
        hx, hy = b.half[:, 0], b.half[:, 1]
        ix, iy = safe_div(1.0, lx, eps=1e-9), safe_div(1.0, ly, eps=1e-9)
        t1x, t2x = (-hx - o_x) * ix, (hx - o_x) * ix
        t1y, t2y = (-hy - o_y) * iy, (hy - o_y) * iy
        tminx, tmaxx = jnp.minimum(t1x, t2x), jnp.maximum(t1x, t2x)
        tminy, tmaxy = jnp.minimum(t1y, t2y), jnp.maximum(t1y, t2y)
        rin, rout = jnp.maximum(tminx, tminy), jnp.minimum(tmaxx, tmaxy)
        ok = b.mask & (rin < rout) & (rin > _NEAR)
        xface = tminx > tminy
        hitx, hity = o_x + rin * lx, o_y + rin * ly
        u = jnp.where(xface, hity + hy, hitx + hx)
        nlx = jnp.where(xface, -jnp.sign(lx), 0.0)
        nly = jnp.where(xface, 0.0, -jnp.sign(ly))
        tlx, tly = jnp.where(xface, 0.0, 1.0), jnp.where(xface, 1.0, 0.0)
        rot = lambda vx, vy: jnp.stack([cs * vx - sn * vy, sn * vx + cs * vy], -1)  # noqa: E731
        parts.append(dict(rin=rin, rout=rout, ok=ok, u=u, n2=rot(nlx, nly), eu2=rot(tlx, tly),
                          z=b.z, caps=jnp.ones(cap.boxes, bool), tex=b.tex,
                          oid=off["boxes"] + jnp.arange(cap.boxes)))
    if cap.cylinders:
        cy = scene.cylinders
        fx, fy = c[0] - cy.center[:, 0], c[1] - cy.center[:, 1]
        bb = dx * fx + dy * fy
        q = fx * fx + fy * fy - cy.radius**2
        disc = bb * bb - q
        ok0 = cy.mask & (q > 0) & (disc > 0)
        sq = safe_sqrt(jnp.where(ok0, disc, 0.0))
        rin, rout = -bb - sq, -bb + sq
        ok = ok0 & (rin > _NEAR)
        px, py = fx + rin * dx, fy + rin * dy  # hit relative to the axis
        r = cy.radius
        nx, ny = px / r, py / r
        ang = jnp.arctan2(jnp.where(ok, ny, 0.0), jnp.where(ok, nx, 1.0))
        parts.append(dict(rin=rin, rout=rout, ok=ok, u=r * ang, n2=jnp.stack([nx, ny], -1),
                          eu2=jnp.stack([-ny, nx], -1), z=cy.z, caps=jnp.ones(cap.cylinders, bool),
                          tex=cy.tex, oid=off["cylinders"] + jnp.arange(cap.cylinders)))
    if not parts:
        return None
    per_column = ("rin", "rout", "ok", "u", "n2", "eu2")  # (C, K, ...); the rest are (K, ...)
    return {k: jnp.concatenate([p[k] for p in parts], axis=1 if k in per_column else 0)
            for k in parts[0]}


def _miss_hit(shape) -> _Hit:
    z = jnp.zeros(shape)
    z3 = jnp.zeros(shape + (3,))
    return _Hit(jnp.full(shape, _BIG), jnp.full(shape, -1, jnp.int32), jnp.zeros(shape, jnp.int32),
                z, z, z3, z3, z3)


def _horizontal_frame(shape, up):
    ones, zeros = jnp.ones(shape), jnp.zeros(shape)
    normal = jnp.stack([zeros, zeros, up], -1)
    eu = jnp.stack([ones, zeros, zeros], -1)
    ev = jnp.stack([zeros, ones, zeros], -1)
    return normal, eu, ev


def _prism_hit(P, o, cosp, sinp, tau) -> _Hit:
    h = o[2]
    rin, rout = P["rin"][:, None, :], P["rout"][:, None, :]
    zlo, zhi = P["z"][:, 0], P["z"][:, 1]
    tt = tau[:, :, None]
    z_in = h + rin * tt
    side = P["ok"][:, None, :] & (z_in >= zlo) & (z_in <= zhi)
    zc = jnp.where(tt < 0, zhi, zlo)
    rc = safe_div(zc - h, tt, eps=1e-9)
    cap = (P["caps"] & P["ok"][:, None, :] & ~side & (jnp.abs(tt) > 1e-9)
           & (rc >= rin) & (rc <= rout) & (rc > _NEAR))
    rhit = jnp.where(side, rin, jnp.where(cap, rc, _BIG))
    k = jnp.argmin(rhit, axis=-1)  # (C, R)
    valid = jnp.min(rhit, axis=-1) < _BIG

    g = lambda a: jnp.take_along_axis(a, k, axis=1)  # (C, K) -> (C, R)  # noqa: E731
    rin_k = g(P["rin"])
    zlo_k, zhi_k = zlo[k], zhi[k]
    zin_k = h + rin_k * tau
    side_k = (zin_k >= zlo_k) & (zin_k <= zhi_k)
    rc_k = safe_div(jnp.where(tau < 0, zhi_k, zlo_k) - h, tau, eps=1e-9)
    rho = jnp.where(valid, jnp.where(side_k, rin_k, rc_k), _BIG)
    px, py = o[0] + rho * cosp[:, None], o[1] + rho * sinp[:, None]
    n2x = jnp.take_along_axis(P["n2"][..., 0], k, axis=1)
    n2y = jnp.take_along_axis(P["n2"][..., 1], k, axis=1)
    e2x = jnp.take_along_axis(P["eu2"][..., 0], k, axis=1)
    e2y = jnp.take_along_axis(P["eu2"][..., 1], k, axis=1)
    zeros, ones = jnp.zeros_like(rho), jnp.ones_like(rho)
    cn, ceu, cev = _horizontal_frame(rho.shape, jnp.where(tau < 0, 1.0, -1.0))
    s3 = side_k[..., None]
    normal = jnp.where(s3, jnp.stack([n2x, n2y, zeros], -1), cn)
    eu = jnp.where(s3, jnp.stack([e2x, e2y, zeros], -1), ceu)
    ev = jnp.where(s3, jnp.stack([zeros, zeros, ones], -1), cev)
    u = jnp.where(side_k, g(P["u"]), px)
    v = jnp.where(side_k, h + rho * tau, py)
    oid = jnp.where(valid, P["oid"][k], -1).astype(jnp.int32)
    return _Hit(rho, oid, P["tex"][k], u, v, normal, eu, ev)


def _plane_hit(scene, o, cosp, sinp, tau) -> _Hit:
    pl = scene.planes
    h = o[2]
    tt = tau[:, :, None]
    r = safe_div(pl.z - h, tt, eps=1e-9)
    ok = pl.mask & (jnp.abs(tt) > 1e-9) & (r > _NEAR)
    rr = jnp.where(ok, r, _BIG)
    k = jnp.argmin(rr, -1)
    valid = jnp.min(rr, -1) < _BIG
    rho = jnp.where(valid, safe_div(pl.z[k] - h, tau, eps=1e-9), _BIG)
    px, py = o[0] + rho * cosp[:, None], o[1] + rho * sinp[:, None]
    normal, eu, ev = _horizontal_frame(rho.shape, jnp.where(tau < 0, 1.0, -1.0))
    oid = jnp.where(valid, scene.capacity.offsets()["planes"] + k, -1).astype(jnp.int32)
    return _Hit(rho, oid, pl.tex[k], px, py, normal, eu, ev)


def _sphere_hit(scene, o, D) -> _Hit:
    sp = scene.spheres
    f = o - sp.center  # (S, 3)
    a = jnp.sum(D * D, -1)[..., None]  # (C, R, 1)
    b = D @ f.T  # (C, R, S)
    q = jnp.sum(f * f, -1) - sp.radius**2
    disc = b * b - a * q
    ok = sp.mask & (q > 0) & (disc > 0)
    r = (-b - safe_sqrt(jnp.where(ok, disc, 0.0))) / a
    ok = ok & (r > _NEAR)
    rr = jnp.where(ok, r, _BIG)
    k = jnp.argmin(rr, -1)
    valid = jnp.min(rr, -1) < _BIG
    rho = jnp.where(valid, jnp.take_along_axis(r, k[..., None], -1)[..., 0], _BIG)
    p = o + rho[..., None] * D
    n = (p - sp.center[k]) / sp.radius[k][..., None]
    n = jnp.where(valid[..., None], n, jnp.array([1.0, 0.0, 0.0]))
    lon = jnp.arctan2(n[..., 1], n[..., 0])
    zeros = jnp.zeros_like(rho)
    eu = jnp.stack([-jnp.sin(lon), jnp.cos(lon), zeros], -1)
    ev = jnp.stack([zeros, zeros, jnp.ones_like(rho)], -1)
    oid = jnp.where(valid, scene.capacity.offsets()["spheres"] + k, -1).astype(jnp.int32)
    return _Hit(rho, oid, sp.tex[k], sp.radius[k] * lon, p[..., 2], n, eu, ev)


def _quad_hit(scene, o, D) -> _Hit:
    qd = scene.quads
    n = jnp.cross(qd.axis_u, qd.axis_v)  # (Q, 3)
    den = D @ n.T  # (C, R, Q)
    rel = o - qd.center  # (Q, 3)
    r = safe_div(-jnp.sum(n * rel, -1), den, eps=1e-9)
    lu = jnp.sum(rel * qd.axis_u, -1) + r * (D @ qd.axis_u.T)
    lv = jnp.sum(rel * qd.axis_v, -1) + r * (D @ qd.axis_v.T)
    ok = (qd.mask & (jnp.abs(den) > 1e-9) & (r > _NEAR)
          & (jnp.abs(lu) <= qd.half[:, 0]) & (jnp.abs(lv) <= qd.half[:, 1]))
    rr = jnp.where(ok, r, _BIG)
    k = jnp.argmin(rr, -1)
    valid = jnp.min(rr, -1) < _BIG
    pick = lambda a: jnp.take_along_axis(a, k[..., None], -1)[..., 0]  # noqa: E731
    rho = jnp.where(valid, pick(r), _BIG)
    oid = jnp.where(valid, scene.capacity.offsets()["quads"] + k, -1).astype(jnp.int32)
    return _Hit(rho, oid, qd.tex[k], pick(lu), pick(lv), n[k], qd.axis_u[k], qd.axis_v[k])


def _nearest(hits: list[_Hit]) -> _Hit:
    if len(hits) == 1:
        return hits[0]
    rhos = jnp.stack([hh.rho for hh in hits])
    g = jnp.argmin(rhos, 0)
    out = []
    for field in range(len(_Hit._fields)):
        vals = jnp.stack([hh[field] for hh in hits])
        gi = g.reshape((1,) + g.shape + (1,) * (vals.ndim - 1 - g.ndim))
        out.append(jnp.take_along_axis(vals, gi, 0)[0])
    return _Hit(*out)


def cast(scene: Scene, grid: RayGrid, xy, height, heading, t):
    """Cast a camera's ray grid from ``(xy, height)`` facing ``heading`` (rad) at time ``t``.

    Returns intensity, depth (m) and object id, each (C, R).
    """
    cap = scene.capacity
    phi = heading + grid.azimuth
    cosp, sinp = jnp.cos(phi), jnp.sin(phi)
    tau = grid.tan_el
    o = jnp.stack([xy[0], xy[1], height])
    shape = tau.shape
    hits = []
    P = _prisms(scene, xy, jnp.stack([cosp, sinp], -1))
    if P is not None:
        hits.append(_prism_hit(P, o, cosp, sinp, tau))
    if cap.planes:
        hits.append(_plane_hit(scene, o, cosp, sinp, tau))
    D = None
    if cap.spheres or cap.quads:
        D = jnp.stack([jnp.broadcast_to(cosp[:, None], shape), jnp.broadcast_to(sinp[:, None], shape), tau], -1)
    if cap.spheres:
        hits.append(_sphere_hit(scene, o, D))
    if cap.quads:
        hits.append(_quad_hit(scene, o, D))
    hit = _nearest(hits) if hits else _miss_hit(shape)

    valid = hit.rho < _BIG
    norm = jnp.sqrt(1.0 + tau * tau)
    dist = jnp.where(valid, hit.rho, 1.0) * norm
    # footprint covariance in texture coordinates
    d = jnp.stack([cosp[:, None] / norm, sinp[:, None] / norm, tau / norm], -1)
    zeros = jnp.zeros_like(tau)
    e_h = jnp.stack([-jnp.broadcast_to(sinp[:, None], shape), jnp.broadcast_to(cosp[:, None], shape), zeros], -1)
    e_v = jnp.stack([-tau * cosp[:, None] / norm, -tau * sinp[:, None] / norm, 1.0 / norm], -1)
    nd = jnp.sum(hit.normal * d, -1)
    nd = jnp.where(jnp.abs(nd) < _FOOT_MIN_COS, jnp.where(nd < 0, -_FOOT_MIN_COS, _FOOT_MIN_COS), nd)
    a_u = hit.eu - hit.normal * (jnp.sum(d * hit.eu, -1) / nd)[..., None]
    a_v = hit.ev - hit.normal * (jnp.sum(d * hit.ev, -1) / nd)[..., None]
    hu, hv = jnp.sum(e_h * a_u, -1), jnp.sum(e_h * a_v, -1)
    vu, vv = jnp.sum(e_v * a_u, -1), jnp.sum(e_v * a_v, -1)
    sh2, sv2 = grid.sigma_h**2, grid.sigma_v**2
    t2 = dist * dist
    cov = jnp.stack([t2 * (sh2 * hu * hu + sv2 * vu * vu),
                     t2 * (sh2 * hu * hv + sv2 * vu * vv),
                     t2 * (sh2 * hv * hv + sv2 * vv * vv)], -1)
    table = tx.fourier_table(scene.textures, cap.components)
    inten = tx.shade(scene.textures, table, hit.tex, hit.u, hit.v, cov, t,
                     components=cap.components, has_images=cap.images > 0)
    inten = jnp.where(valid, inten, scene.background)
    depth = jnp.where(valid, dist, MAX_RANGE)
    return inten, depth, hit.oid
