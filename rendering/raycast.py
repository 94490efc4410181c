"""The ray caster: ``render(scene, camera, pose, t)``.

Cameras are level, so each pixel column has one azimuth: vertical geometry (walls, boxes,
cylinders) is intersected in 2-D once per column, giving the entry and exit distances of
the column's vertical plane through each prism and the range of elevation slopes whose
rays hit its side or cap; every ray of the column then only compares its slope with
those ranges (``_prism_kind_hit_columns``; a ring, one ray a column, searches per ray).
Horizontal planes, spheres and quads are intersected per ray in 3-D.
The ray parameter everywhere is ``rho``, the horizontal distance from the camera; the
ray's Euclidean length is ``rho * sqrt(1 + tan_el^2)``.

Images are smooth functions of pose, camera and texture parameters away from occlusion
edges: the texture under each ray is filtered by the ray's footprint (see
``textures.py``). At an occlusion edge the hit object switches and the image jumps; use
``Ring(samples=...)`` to spread rays over the acceptance function there.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import textures as tx
from ._util import atan2, cos_sin, is_concrete, safe_div, safe_sqrt, take
from .cameras import Pinhole, RayGrid, Rig, Ring
from .scene import Scene

# Prism search of grids of several rows (pinholes): "columns" (``_prism_kind_hit_columns``)
# or "rays" (``_prism_kind_hit``, as rings always are; kept to test one against the other).
# Measured, 1024 robots, 64x48 pinhole, ns a ray (rays / columns): render 4 cylinders
# 25.7 / 17.7, 8: 26.4 / 21.1, 16: 33.8 / 25.4, 32: 42.7 / 27.1; depth only 4: 4.0 / 1.6,
# 8: 6.6 / 7.2, 16: 10.6 / 10.7, 32: 23.1 / 12.2.
_SEARCH = "columns"
# up to this many prisms the winner's distance is looked up (``_take_cols``), beyond it
# comes from a second min-reduction (measured faster for 16 and 32, slower for 4 and 8)
_TREE_MAX = 8
# the column search's reduction over more than 8 prisms is padded to a multiple of this
# (XLA's CPU reduction measured 2x slower over 16 prisms than over 32; 4 and 8 are fast)
_SEARCH_PAD = 32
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
    Output shapes are ``camera.image_shape``. One robot at a time from Python: start the
    program with ``jax.config.update("jax_cpu_enable_async_dispatch", False)`` (calls then
    run on the calling thread, about half the time a call; see the README).
    """
    _check_inputs(scene, camera, pose)
    if is_concrete(t) and not np.all(np.isfinite(np.asarray(t))):
        raise ValueError(f"t must be finite, got {t!r}")
    return _render(scene, camera, jnp.asarray(pose, jnp.float32), jnp.asarray(t, jnp.float32))


def _check_inputs(scene, camera, pose) -> None:
    if not isinstance(scene, Scene):
        raise ValueError(f"scene must be a rendering.Scene, got {type(scene).__name__}")
    if not isinstance(camera, (Ring, Pinhole, Rig)):
        raise ValueError(f"camera must be a Ring, Pinhole or Rig, got {type(camera).__name__}")
    check_pose(pose)


class Range(NamedTuple):
    """What a range sensor sees: ``depth`` (m, ``MAX_RANGE`` on a miss) and the int32
    ``object_id`` (-1 on a miss), each ``camera.image_shape``; as ``Render`` without the
    intensity."""

    depth: jax.Array
    object_id: jax.Array


def render_depth(scene: Scene, camera: Ring | Pinhole | Rig, pose) -> Range:
    """Depth and object id only (no shading): what ``render`` returns besides intensity,
    equal to it, for a fraction of the cost (the textures' sinusoids are most of a render).

    Like ``mujoco.mj_multiRay``'s distances and geom ids. Works under ``jit``, ``vmap`` and
    ``grad`` (depth is differentiable in pose and geometry away from occlusion edges).
    """
    _check_inputs(scene, camera, pose)
    return _render(scene, camera, jnp.asarray(pose, jnp.float32), None)


@jax.jit
def _render(scene, camera, pose, t):
    """A ``Render``, or a ``Range`` for ``t=None`` (a pytree without leaves: its own trace)."""
    if isinstance(camera, Rig):
        cam = camera.camera
        return jax.vmap(lambda m: _render_view(scene, cam, pose, m, t))(camera.mounts)
    return _render_view(scene, camera, pose, jnp.zeros(3, jnp.float32), t)


def _render_view(scene, cam, pose, mount, t):
    """One view; ``t=None``: depth and ids only (a ``Range``)."""
    c, s = cos_sin(pose[2])
    ox = pose[0] + c * mount[0] - s * mount[1]
    oy = pose[1] + s * mount[0] + c * mount[1]
    h = jnp.asarray(cam.height if isinstance(cam, Ring) else cam.mount_height, jnp.float32)
    grid = cam.grid()
    xy, heading = jnp.stack([ox, oy]), pose[2] + mount[2]
    if t is None:
        depth, oid = cast_depth(scene, grid, xy, h, heading)
        return Range(cam.combine(depth.T), cam.combine_ids(oid.T))
    inten, depth, oid = cast(scene, grid, xy, h, heading, t)
    return Render(cam.combine(inten.T), cam.combine(depth.T), cam.combine_ids(oid.T))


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


# A ray offset by angles (a_h, a_v) moves the hit by dist * A (a_h e_h + a_v e_v), with
# A = I - d n^T / (n . d); texture coordinate i moves by dist * (A^T e_i) . (a_h e_h + a_v e_v).
# e_h = (-s, c, 0) and e_v = (-tau c, -tau s, 1) * inv span the ray's footprint. The two
# closed forms below are that formula for vertical and horizontal surfaces; spheres and
# quads use the general one.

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


# Vertical prisms (walls, boxes, cylinders). Each kind has an ``_interval`` function giving
# the horizontal entry and exit distances of a column's vertical plane through the prism.
# They broadcast: called once with parameters shaped (1, 1, K) against rays (R, C, 1) to
# find the nearest prism of each ray (a fused min-reduction, nothing (C, R, K) is kept),
# then again with the winner's parameters gathered per ray (R, C) to rebuild its hit.

def _wall_interval(q, cx, cy, dx, dy):
    p0x, p0y, ex, ey = q[0], q[1], q[2], q[3]
    wx, wy = p0x - cx, p0y - cy
    den = _cross2(dx, dy, ex, ey)
    inv = safe_div(1.0, den)
    rho = _cross2(wx, wy, ex, ey) * inv
    sfrac = _cross2(wx, wy, dx, dy) * inv
    ok = (jnp.abs(den) > 1e-9) & (rho > _NEAR) & (sfrac >= 0) & (sfrac <= 1)
    return rho, rho, ok


def _box_interval(q, cx, cy, dx, dy):
    bx, by, cs, sn, hx, hy = q[0], q[1], q[2], q[3], q[4], q[5]
    fx, fy = cx - bx, cy - by
    o_x, o_y = cs * fx + sn * fy, -sn * fx + cs * fy
    lx, ly = cs * dx + sn * dy, -sn * dx + cs * dy
    ix, iy = safe_div(1.0, lx, eps=1e-9), safe_div(1.0, ly, eps=1e-9)
    t1x, t2x = (-hx - o_x) * ix, (hx - o_x) * ix
    t1y, t2y = (-hy - o_y) * iy, (hy - o_y) * iy
    rin = jnp.maximum(jnp.minimum(t1x, t2x), jnp.minimum(t1y, t2y))
    rout = jnp.minimum(jnp.maximum(t1x, t2x), jnp.maximum(t1y, t2y))
    return rin, rout, (rin < rout) & (rin > _NEAR)


def _cylinder_interval(q, cx, cy, dx, dy):
    mx, my, r = q[0], q[1], q[2]
    fx, fy = cx - mx, cy - my
    bb = dx * fx + dy * fy
    qq = fx * fx + fy * fy - r * r
    disc = bb * bb - qq
    ok = (qq > 0) & (disc > 0)
    sq = safe_sqrt(jnp.where(ok, disc, 0.0))
    rin = -bb - sq
    return rin, -bb + sq, ok & (rin > _NEAR)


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


def _index_bits(K: int) -> int:
    """Low mantissa bits that hold an index among ``K``."""
    return max(1, (K - 1).bit_length())


def _packed(x):
    """Int32 keys of non-negative floats (..., K): each float's bit pattern (monotonic for
    x >= 0) with its index along the last axis in the low ``_index_bits(K)`` bits, so that the
    minimum key is the (near-)smallest value and carries its index. Values within a relative
    2**-(23 - bits) of each other may tie (the lower index wins)."""
    bits = _index_bits(x.shape[-1])
    key = jax.lax.bitcast_convert_type(jax.lax.stop_gradient(x), jnp.int32)
    return (key & ~((1 << bits) - 1)) | jax.lax.broadcasted_iota(jnp.int32, key.shape, key.ndim - 1)


def _argmin_last(x):
    """Index of the smallest of non-negative floats along the last axis, as one integer min
    of ``_packed`` keys, which XLA reduces much faster than a variadic argmin; callers
    recompute the winner's exact distance.
    """
    return jnp.min(_packed(jnp.maximum(x, 0.0)), axis=-1) & ((1 << _index_bits(x.shape[-1])) - 1)


def _vertical_hit(rin, rout, ok, zlo, zhi, caps: bool, h, tau):
    """Distance along a column to a prism's side or cap (``_BIG`` on a miss), and ``side``."""
    z_in = h + rin * tau
    side = ok & (z_in >= zlo) & (z_in <= zhi)
    if not caps:
        return jnp.where(side, rin, _BIG), side
    zc = jnp.where(tau < 0, zhi, zlo)
    rc = safe_div(zc - h, tau, eps=1e-9)
    cap = ok & ~side & (jnp.abs(tau) > 1e-9) & (rc >= rin) & (rc <= rout) & (rc > _NEAR)
    return jnp.where(side, rin, jnp.where(cap, rc, _BIG)), side


def _prism_kind_hit(scene: Scene, kind: str, o, cosp, sinp, tau, ry: _Rays) -> _Hit:
    interval, surface = _PRISMS[kind]
    q, z, caps, tex, mask = _prism_table(scene, kind)
    h = o[2]
    dx, dy = jnp.broadcast_to(cosp[None, :], tau.shape), jnp.broadcast_to(sinp[None, :], tau.shape)
    # search: rays (R, C, 1) against prisms (1, 1, K), one fused min-reduction (a running
    # minimum over the prisms, elementwise, measured slower even for K = 2)
    dx3, dy3 = cosp[None, :, None], sinp[None, :, None]
    q3 = [a[None, None, :] for a in q]
    rin, rout, ok = interval(q3, o[0], o[1], dx3, dy3)
    rhit, _ = _vertical_hit(rin, rout, ok & mask[None, None, :], z[0][None, None, :], z[1][None, None, :],
                            caps, h, tau[:, :, None])
    k = _argmin_last(rhit)  # (R, C)
    # rebuild the winner's hit per ray
    qk = [take(a, k) for a in q]
    rin, rout, ok = interval(qk, o[0], o[1], dx, dy)
    rho, side = _vertical_hit(rin, rout, ok & take(mask, k), take(z[0], k), take(z[1], k), caps, h, tau)
    valid = rho < _BIG
    px, py = o[0] + rho * dx, o[1] + rho * dy
    u_s, n2x, n2y, e2x, e2y = surface(qk, px, py)
    cov = _foot_vertical(rho, ry, n2x, n2y, e2x, e2y)
    u, v = u_s, h + rho * tau
    if caps:
        cov = _pick3(side, cov, _foot_horizontal(rho, ry, jnp.where(tau < 0, 1.0, -1.0)))
        u, v = jnp.where(side, u_s, px), jnp.where(side, v, py)
    oid = jnp.where(valid, scene.capacity.offsets()[kind] + k, -1).astype(jnp.int32)
    return _Hit(rho, oid, take(tex, k), u, v, cov)


def _pack_key(x):
    """``_packed(x)`` as float32 (for ``_stored``); ``x`` must be normal floats (> 1e-30)."""
    return jax.lax.bitcast_convert_type(_packed(x), jnp.float32)


_NONE = np.int32(0x7F800000)  # the bits of +inf: no hit


def _stored(x, one):
    """``x`` (float), computed once and stored: ``x / one`` with a traced ``one == 1``.

    XLA's CPU fusion copies cheap producers into every consumer, even one that reads them
    broadcast (a column's values read by each of its rows), but stores an expensive one
    (a division). Exact: dividing a float by one changes none of its bits.
    """
    return x / one


def _take_cols(table, k, one):
    """``table[c, k[r, c]]`` for a column-level ``table`` (C, K) and indices ``k`` (R, C): a
    tree of selects on the bits of ``k`` (K - 1 selects a ray; fuses, unlike a gather), read
    from a stored (K, C) copy (a ray's neighbours in its row read neighbouring addresses)."""
    tt = _stored(jnp.swapaxes(table, -1, -2), one)
    vals = [tt[i][None, :] for i in range(tt.shape[0])]
    level = 0
    while len(vals) > 1:
        bit = ((k >> level) & 1) == 1
        vals = [jnp.where(bit, vals[i + 1], vals[i]) if i + 1 < len(vals) else vals[i]
                for i in range(0, len(vals), 2)]
        level += 1
    return jnp.broadcast_to(vals[0], k.shape)


def _search_min(t3, lo, hi, key, val):
    """For each ray (R, C): among the prisms (C, K) whose bounds ``lo <= t3 <= hi`` contain
    the ray's slope ``t3`` (R, C, 1), the index ``k`` of the smallest positive ``val`` and that
    value, exact and differentiable (``_BIG`` and index 0 if none). ``key`` is
    ``_pack_key(val)``, stored; an integer min-reduction of the keys (positive floats order
    as their bits; XLA's float min goes to a library call that does not fuse) gives ``k``.
    """
    bits = _index_bits(key.shape[-1])
    pad = (-key.shape[-1]) % _SEARCH_PAD if key.shape[-1] > 8 else 0
    if pad:
        pw = [(0, 0)] * (key.ndim - 1) + [(0, pad)]
        lo, hi = jnp.pad(lo, pw, constant_values=_BIG), jnp.pad(hi, pw, constant_values=-_BIG)
        key = jnp.pad(key, pw, constant_values=1.0)
        val = jnp.pad(val, pw, constant_values=1.0)
    inside = (t3 >= lo[None]) & (t3 <= hi[None])
    ik = jax.lax.bitcast_convert_type(key, jnp.int32)
    ks = jnp.min(jnp.where(inside, ik[None], _NONE), axis=-1)
    hit = ks != _NONE
    k = jnp.where(hit, ks & ((1 << bits) - 1), 0)
    return k, _winner_value(inside, val, k, hit)


@jax.custom_jvp
def _winner_value(inside, val, k, hit):
    """``val[c, k]`` per ray (``_BIG`` where not ``hit``): up to ``_TREE_MAX`` prisms a select
    tree, beyond a second integer min-reduction (the smallest ``val`` inside is the winner's,
    exact). Derivative: the winner's."""
    if val.shape[-1] <= _TREE_MAX:
        return jnp.where(hit, _take_cols(val, k, 1.0), _BIG)
    iv = jax.lax.bitcast_convert_type(val, jnp.int32)
    vs = jnp.min(jnp.where(inside, iv[None], _NONE), axis=-1)
    return jnp.where(hit, jax.lax.bitcast_convert_type(vs, jnp.float32), _BIG)


@_winner_value.defjvp
def _winner_value_jvp(primals, tangents):
    _, _, k, hit = primals
    return _winner_value(*primals), jnp.where(hit, _take_cols(tangents[1], k, 1.0), 0.0)


def _caps_in_view(z, h):
    """Per prism (K,): its top below the camera's height ``h`` (seen from above) and its
    base above it (seen from below); ``z`` (2, K) the prisms' (base, top) heights."""
    return h > z[1], h < z[0]


def _prism_kind_hit_columns(scene: Scene, kind: str, o, cosp, sinp, tau, ry: _Rays, caps_view) -> _Hit:
    """``_prism_kind_hit`` for grids of several rows (pinholes): what depends on the column
    only is computed once a column and prism (C, K): the interval and the ranges of
    elevation slopes whose rays hit the prism's side (and its cap). A ray then only compares
    its slope with those ranges (``_search_min``: the winner and its exact distance); the
    surface coordinates and footprint follow from the winner's parameters.

    ``caps_view``: search the caps (True), not (False: no prism is seen from above or
    below), or decide by a branch around the cap search ("branch")."""
    interval, surface = _PRISMS[kind]
    q, z, caps, tex, mask = _prism_table(scene, kind)
    h = o[2]
    dxc, dyc = cosp[:, None], sinp[:, None]  # (C, 1)
    qc = [a[None, :] for a in q]  # (1, K)
    rin, rout, ok = interval(qc, o[0], o[1], dxc, dyc)  # (C, K)
    # column-level values are stored once (``_stored``): XLA would otherwise recompute the
    # interval in each consumer, and in the rays' search for every ray
    one = 1.0 + 0.0 * h
    ok = ok & mask[None, :]
    rin, rout = _stored(jnp.stack([jnp.where(ok, rin, -1.0), jnp.where(ok, rout, 1.0)]), one)
    ok = rin > 0.0
    rin = jnp.where(ok, rin, 1.0)
    # side: zlo <= h + rin tau <= zhi, i.e. tau in [(zlo - h) / rin, (zhi - h) / rin]
    tlo = jnp.where(ok, z[0][None, :] - h, _BIG) / rin
    thi = jnp.where(ok, z[1][None, :] - h, -_BIG) / rin
    t3 = tau[:, :, None]
    k_side, rho = _search_min(t3, tlo, thi, _stored(_pack_key(rin), one), rin)
    k = k_side
    caps = caps and bool(caps_view)
    if caps:
        # a camera above a prism sees its top (rays with tau < 0), one below it its bottom:
        # the cap is hit at rho = dz / tau in [rin, rout], i.e. for tau between dz / rin and
        # dz / rout, and a ray's nearest cap is the one with the smallest |dz|
        top, bot = _caps_in_view(z, h)
        dz = jnp.where(top, z[1] - h, jnp.where(bot, z[0] - h, 0.0))  # (K,)

        def cap_hits(rin, rout, ok, k_side, rho):
            okc = ok & (top | bot)[None, :]
            a, b = dz[None, :] / rin, dz[None, :] / rout
            clo = jnp.where(okc, jnp.where(top[None, :], a, b), _BIG)
            chi = jnp.where(okc, jnp.where(top[None, :], b, a), -_BIG)
            adz = jnp.broadcast_to(jnp.maximum(jnp.abs(dz), 1e-20)[None, :], okc.shape)
            kc, dzmin = _search_min(t3, clo, chi, _stored(_pack_key(adz), one), adz)
            return kc, jnp.where(dzmin < _BIG, dzmin / jnp.maximum(jnp.abs(t3[..., 0]), 1e-9), _BIG)

        def no_caps(rin, rout, ok, k_side, rho):
            # computed from the side's hits, not constants: under shard_map both branches
            # must vary over the same mesh axes
            return k_side * 0, rho * 0.0 + _BIG

        args = (rin, rout, ok, k_side, rho)
        if caps_view == "branch":
            # caps are seen only from above or below a prism: skipped (a real branch when
            # the camera's height and the scene are not batched) when no prism has one in view
            k_cap, rho_cap = jax.lax.cond(jnp.any(mask & (top | bot)), cap_hits, no_caps, *args)
        else:
            k_cap, rho_cap = cap_hits(*args)
        use_cap = rho_cap < rho
        rho = jnp.where(use_cap, rho_cap, rho)
        k = jnp.where(use_cap, k_cap, k_side)
    valid = rho < _BIG
    # the side's surface coordinate and frame, per ray from the winner's parameters
    px, py = o[0] + rho * cosp[None, :], o[1] + rho * sinp[None, :]
    u_s, n2x, n2y, e2x, e2y = surface([take(a, k_side) for a in q], px, py)
    cov = _foot_vertical(rho, ry, n2x, n2y, e2x, e2y)
    u, v = u_s, h + rho * tau
    if caps:
        cov = _pick3(~use_cap, cov, _foot_horizontal(rho, ry, jnp.where(tau < 0, 1.0, -1.0)))
        u, v = jnp.where(use_cap, px, u_s), jnp.where(use_cap, py, v)
    oid = jnp.where(valid, scene.capacity.offsets()[kind] + k, -1).astype(jnp.int32)
    return _Hit(rho, oid, take(tex, k), u, v, cov)


def _miss_hit(shape) -> _Hit:
    z = jnp.zeros(shape)
    return _Hit(jnp.full(shape, _BIG), jnp.full(shape, -1, jnp.int32), jnp.zeros(shape, jnp.int32),
                z, z, (z, z, z))


def _pick3(cond, a, b):
    return tuple(jnp.where(cond, x, y) for x, y in zip(a, b))


def _plane_hit(scene, o, cosp, sinp, tau, ry: _Rays) -> _Hit:
    pl = scene.planes
    h = o[2]
    tt = tau[:, :, None]
    r = safe_div(pl.z[None, None] - h, tt, eps=1e-9)
    ok = pl.mask[None, None] & (jnp.abs(tt) > 1e-9) & (r > _NEAR)
    rr = jnp.where(ok, r, _BIG)
    k = _argmin_last(rr)
    valid = jnp.min(rr, -1) < _BIG
    rho = jnp.where(valid, safe_div(take(pl.z, k) - h, tau, eps=1e-9), _BIG)
    px, py = o[0] + rho * cosp[None, :], o[1] + rho * sinp[None, :]
    cov = _foot_horizontal(rho, ry, jnp.where(tau < 0, 1.0, -1.0))
    oid = jnp.where(valid, scene.capacity.offsets()["planes"] + k, -1).astype(jnp.int32)
    return _Hit(rho, oid, take(pl.tex, k), px, py, cov)


def _dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _sphere_hit(scene, o, D, ry: _Rays) -> _Hit:
    """D: ray direction per unit horizontal distance, 3 arrays (R, C)."""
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
    k = _argmin_last(rr)
    valid = jnp.min(rr, -1) < _BIG
    rho = jnp.where(valid, jnp.take_along_axis(r, k[..., None], -1)[..., 0], _BIG)
    rad = take(sp.radius, k)
    n = tuple((o[i] + rho * D[i] - take(sp.center[:, i], k)) / rad for i in range(3))
    n = _pick3(valid, n, (jnp.ones_like(rho), jnp.zeros_like(rho), jnp.zeros_like(rho)))
    lon = atan2(n[1], n[0])
    zeros = jnp.zeros_like(rho)
    c_lon, s_lon = cos_sin(lon)
    eu = (-s_lon, c_lon, zeros)
    ev = (zeros, zeros, jnp.ones_like(rho))
    oid = jnp.where(valid, scene.capacity.offsets()["spheres"] + k, -1).astype(jnp.int32)
    return _Hit(rho, oid, take(sp.tex, k), rad * lon, o[2] + rho * D[2], _foot_general(rho, ry, n, eu, ev))


def _quad_hit(scene, o, D, ry: _Rays) -> _Hit:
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
    k = _argmin_last(rr)
    valid = jnp.min(rr, -1) < _BIG
    pick = lambda a: jnp.take_along_axis(a, k[..., None], -1)[..., 0]  # noqa: E731
    rho = jnp.where(valid, pick(r), _BIG)
    oid = jnp.where(valid, scene.capacity.offsets()["quads"] + k, -1).astype(jnp.int32)
    g3 = lambda v3: tuple(take(c[0, 0], k) for c in v3)  # noqa: E731
    return _Hit(rho, oid, take(qd.tex, k), pick(lu), pick(lv), _foot_general(rho, ry, g3(nq), g3(uq), g3(vq)))


def _nearest(hits: list[_Hit]) -> _Hit:
    best = hits[0]
    for hh in hits[1:]:
        closer = hh.rho < best.rho
        best = jax.tree_util.tree_map(lambda a, b: jnp.where(closer, a, b), hh, best)
    return best


def cast(scene: Scene, grid: RayGrid, xy, height, heading, t):
    """Cast a camera's ray grid from ``(xy, height)`` facing ``heading`` (rad) at time ``t``.

    Returns intensity, depth (m) and object id, each (R, C): the grid's transpose.
    """
    hit, ry = _nearest_hit(scene, grid, xy, height, heading, "branch")
    cap = scene.capacity
    valid = hit.rho < _BIG
    u, v = jnp.where(valid, hit.u, 0.0), jnp.where(valid, hit.v, 0.0)
    # materialise the shading inputs: without the barrier XLA may fuse the whole hit
    # computation into each of the K sinusoids' loops (seen inside rollouts: 16x the work).
    # (A branch around the whole hit computation, as ``cast_depth`` has, measured slower
    # here: pinhole, 8 obstacles, 19.3 -> 22.0 ns a ray with the shading in the branch,
    # 30.9 with it after the branch.)
    tex_id, u, v, cov = jax.lax.optimization_barrier((hit.tex, u, v, hit.cov))
    inten = tx.shade(scene.textures, tex_id, u, v, cov, t,
                     components=cap.components, has_images=cap.images > 0)
    inten = jnp.where(valid, inten, scene.background)
    depth = _depth(hit, ry)
    # materialise the image: consumers that read it at several offsets (filters) would
    # otherwise have the whole shading fused, and recomputed, into them
    return jax.lax.optimization_barrier((inten, depth, hit.oid))


def cast_depth(scene: Scene, grid: RayGrid, xy, height, heading):
    """``cast`` without shading: depth (m) and object id, each (R, C)."""

    def body(caps_view):
        hit, ry = _nearest_hit(scene, grid, xy, height, heading, caps_view)
        return _depth(hit, ry), hit.oid

    return _caps_branch(scene, grid, height, body)


def _column_search(grid: RayGrid) -> bool:
    return grid.tan_el.shape[1] > 1 and _SEARCH == "columns"


def _caps_branch(scene: Scene, grid: RayGrid, height, body):
    """``body(caps_view)``: the column search (``_prism_kind_hit_columns``) looks for prism
    caps only when some prism is seen from above or below (its top lower than the camera,
    or its base higher). A real branch when the camera's height and the scene are not
    batched (a select of both under ``vmap``) around the whole hit computation, so that it
    fuses whole: a branch around the cap search alone stored its inputs and outputs per ray
    (pinhole depth, 8 obstacles: 7.6 -> 3.9 ns a ray)."""
    cap = scene.capacity
    kinds = [k for k in ("boxes", "cylinders") if getattr(cap, k)]
    if not (kinds and _column_search(grid)):
        return body(False)
    seen = []
    for kind in kinds:
        _, z, _, _, mask = _prism_table(scene, kind)
        top, bot = _caps_in_view(z, height)
        seen.append(jnp.any(mask & (top | bot)))
    return jax.lax.cond(jnp.any(jnp.stack(seen)), lambda: body(True), lambda: body(False))


def _depth(hit: _Hit, ry: _Rays):
    """Euclidean distance of each hit (``MAX_RANGE`` on a miss; no gradient through misses)."""
    valid = hit.rho < _BIG
    return jnp.where(valid, jnp.where(valid, hit.rho, 1.0) / ry.inv, MAX_RANGE)


def _nearest_hit(scene: Scene, grid: RayGrid, xy, height, heading, caps_view):
    """The nearest hit of every ray of the grid, and the rays' shared quantities."""
    cap = scene.capacity
    # ray directions: the camera's azimuths turned by the heading. Static azimuths have
    # constant cos/sin, and the rotation is a few operations a column. Traced ones go
    # through one small matrix product: elementwise, XLA would fuse their cos and sin into
    # each of the dozen per-ray loops that use the directions (measured: 4 scalar
    # trigonometric calls per ray in each); a dot's result is computed once and stored.
    az = grid.azimuth
    ch, sh = cos_sin(heading)
    if is_concrete(az):
        a64 = np.asarray(az, np.float64)
        ca, sa = (jnp.asarray(x, jnp.float32) for x in (np.cos(a64), np.sin(a64)))
        cosp, sinp = ch * ca - sh * sa, sh * ca + ch * sa
    else:
        rot = jnp.stack([jnp.stack([ch, -sh]), jnp.stack([sh, ch])])
        cosp, sinp = jnp.dot(rot, jnp.stack(cos_sin(az)), precision=jax.lax.Precision.HIGHEST)
    # rays are laid out (R, C), rows major: an image's row order, so a pinhole's image needs
    # no transposing copy, and the columns (the widest axis) are the vectorised one
    tau = grid.tan_el.T
    # the origin and directions are stored (``_stored``): XLA would otherwise recompute the
    # heading's cosine and sine polynomials for every ray and prism (ring, 8 obstacles: 40
    # operations of each pair's search)
    one = 1.0 + 0.0 * height
    xy, cosp, sinp = _stored(xy, one), _stored(cosp, one), _stored(sinp, one)
    o = (xy[0], xy[1], height)
    shape = tau.shape
    b = lambda a: jnp.broadcast_to(a, shape)  # noqa: E731
    ry = _Rays(b(cosp[None, :]), b(sinp[None, :]), tau, jax.lax.rsqrt(1.0 + tau * tau),
               b(grid.sigma_h.T**2), b(grid.sigma_v.T**2))
    hits = []
    for kind in ("walls", "boxes", "cylinders"):
        if getattr(cap, kind):
            if _column_search(grid):
                hits.append(_prism_kind_hit_columns(scene, kind, o, cosp, sinp, tau, ry, caps_view))
            else:
                hits.append(_prism_kind_hit(scene, kind, o, cosp, sinp, tau, ry))
    if cap.planes:
        hits.append(_plane_hit(scene, o, cosp, sinp, tau, ry))
    if cap.spheres or cap.quads:
        D = (ry.c, ry.s, tau)
        if cap.spheres:
            hits.append(_sphere_hit(scene, o, D, ry))
        if cap.quads:
            hits.append(_quad_hit(scene, o, D, ry))
    return (_nearest(hits) if hits else _miss_hit(shape)), ry
