"""The ray caster's kernels: ``cast`` and ``cast_depth`` of a camera's ray grid (the public
``render`` entry points are in ``views``).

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

Precision (float32; measured against float64 geometry and ``mujoco.mj_multiRay``,
``tests/test_mjcf.py``): depths agree with MuJoCo's to 1e-4 m on random scenes; by
incidence angle on a 0.2 m sphere or cylinder at 1 and 4 m, within 2e-6 of the range up to
60 deg, 0.014 mm up to 89.5 deg and 0.05 mm at 89.9 deg. Near grazing the depth changes
by ``range^2 / sqrt(disc)`` per radian of the ray's direction, so what remains there is the
float32 rounding of the direction itself; a ray passing within about a micrometre of a
silhouette may miss it. Discriminants are computed from the closest approach
(``r^2 - |l|^2``), not as ``b^2 - a c``, which lost ``(range / radius)^2`` in precision
(0.06 mm at 89 deg and 4 m; a miss at 89.9 deg).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import _edges
from . import textures as tx
from ._cpu import _BIG, _argmin_last, _pack_key, _search_min, _stored, atan2, cos_sin, take
from ._prisms import (_NEAR, _PRISMS, _Hit, _Rays, _dot3, _foot_general, _foot_horizontal, _foot_vertical,
                      _pick3, _prism_table)
from .cameras import RayGrid
from .checks import is_concrete, safe_div, safe_sqrt
from .scene import Scene

# Prism search of grids of several rows (pinholes): "columns" (``_prism_kind_hit_columns``)
# or "rays" (``_prism_kind_hit``, as rings always are; kept to test one against the other).
# Measured, 1024 robots, 64x48 pinhole, ns a ray (rays / columns): render 4 cylinders
# 25.7 / 17.7, 8: 26.4 / 21.1, 16: 33.8 / 25.4, 32: 42.7 / 27.1; depth only 4: 4.0 / 1.6,
# 8: 6.6 / 7.2, 16: 10.6 / 10.7, 32: 23.1 / 12.2.
_SEARCH = "columns"

MAX_RANGE = 1000.0  # m: depth reported for rays that hit nothing

def _vertical_hit(rin, rout, ok, zlo, zhi, caps: bool, h, tau):
    """Distance along a column to a prism's side or cap (``_BIG`` on a miss), and ``side``."""
    z_in = h + rin * tau
    side = ok & (rin > _NEAR) & (z_in >= zlo) & (z_in <= zhi)
    if not caps:
        return jnp.where(side, rin, _BIG), side
    zc = jnp.where(tau < 0, zhi, zlo)
    rc = safe_div(zc - h, tau, eps=1e-9, saturate=True)
    cap = ok & ~side & (jnp.abs(tau) > 1e-9) & (rc >= rin) & (rc <= rout) & (rc > _NEAR)
    return jnp.where(side, rin, jnp.where(cap, rc, _BIG)), side

def _bk(x):
    """A per-ray origin coordinate (R, C) broadcast against a kind's objects (R, C, 1)."""
    return x[..., None] if jnp.ndim(x) == 2 else x

def _prism_kind_hit(scene: Scene, kind: str, o, cosp, sinp, tau, ry: _Rays) -> _Hit:
    """The nearest prism of ``kind`` along every ray, by a search per ray; ``o`` the origin
    (x, y, z), x and y scalars or per ray (R, C)."""
    interval, surface = _PRISMS[kind]
    q, z, caps, tex, mask = _prism_table(scene, kind)
    h = o[2]
    off = scene.capacity.offsets()[kind]
    dx, dy = jnp.broadcast_to(cosp[None, :], tau.shape), jnp.broadcast_to(sinp[None, :], tau.shape)
    # search: rays (R, C, 1) against prisms (1, 1, K), one fused min-reduction (a running
    # minimum over the prisms, elementwise, measured slower even for K = 2)
    dx3, dy3 = cosp[None, :, None], sinp[None, :, None]
    q3 = [a[None, None, :] for a in q]
    rin, rout, ok = interval(q3, _bk(o[0]), _bk(o[1]), dx3, dy3)
    ok = ok & mask[None, None, :]
    rhit, _ = _vertical_hit(rin, rout, ok, z[0][None, None, :], z[1][None, None, :], caps, h, tau[:, :, None])
    k = _argmin_last(rhit)  # (R, C)
    # rebuild the winner's hit per ray
    qk = [take(a, k) for a in q]
    rin, rout, ok = interval(qk, o[0], o[1], dx, dy)
    ok = ok & take(mask, k)
    rho, side = _vertical_hit(rin, rout, ok, take(z[0], k), take(z[1], k), caps, h, tau)
    valid = rho < _BIG
    px, py = o[0] + rho * dx, o[1] + rho * dy
    u_s, n2x, n2y, e2x, e2y = surface(qk, px, py)
    cov = _foot_vertical(rho, ry, n2x, n2y, e2x, e2y)
    u, v = u_s, h + rho * tau
    if caps:
        cov = _pick3(side, cov, _foot_horizontal(rho, ry, jnp.where(tau < 0, 1.0, -1.0)))
        u, v = jnp.where(side, u_s, px), jnp.where(side, v, py)
    oid = jnp.where(valid, off + k, -1).astype(jnp.int32)
    return _Hit(rho, oid, take(tex, k), u, v, cov)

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
    rin, rout = _stored(jnp.stack([jnp.where(ok, rin, -1.0), jnp.where(ok, rout, -1.0)]), one)
    inside = (rout > _NEAR) & (rin <= _NEAR)  # the camera over or under the prism: caps only
    ok = rin > _NEAR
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
            okc = (ok | inside) & (top | bot)[None, :]
            # from inside the footprint the cap spans rho in (0, rout]: slopes beyond dz / rout
            a = jnp.where(inside, jnp.where(dz[None, :] < 0, -_BIG, _BIG), dz[None, :] / rin)
            b = dz[None, :] / jnp.where(rout > _NEAR, rout, 1.0)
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

def _plane_hit(scene, o, cosp, sinp, tau, ry: _Rays) -> _Hit:
    pl = scene.planes
    h = o[2]
    tt = tau[:, :, None]
    r = safe_div(pl.z[None, None] - h, tt, eps=1e-9, saturate=True)
    ok = pl.mask[None, None] & (jnp.abs(tt) > 1e-9) & (r > _NEAR)
    rr = jnp.where(ok, r, _BIG)
    k = _argmin_last(rr)
    valid = jnp.min(rr, -1) < _BIG
    rho = jnp.where(valid, safe_div(take(pl.z, k) - h, tau, eps=1e-9, saturate=True), _BIG)
    px, py = o[0] + rho * cosp[None, :], o[1] + rho * sinp[None, :]
    cov = _foot_horizontal(rho, ry, jnp.where(tau < 0, 1.0, -1.0))
    oid = jnp.where(valid, scene.capacity.offsets()["planes"] + k, -1).astype(jnp.int32)
    return _Hit(rho, oid, take(pl.tex, k), px, py, cov)

def _sphere_hit(scene, o, D, ry: _Rays) -> _Hit:
    """D: ray direction per unit horizontal distance, 3 arrays (R, C)."""
    sp = scene.spheres
    f = tuple(_bk(o[i]) - sp.center[None, None, :, i] for i in range(3))  # (1, 1, S) each
    Dx, Dy, Dz = (d[..., None] for d in D)
    a = Dx * Dx + Dy * Dy + Dz * Dz
    b = Dx * f[0] + Dy * f[1] + Dz * f[2]  # (C, R, S)
    q = f[0] ** 2 + f[1] ** 2 + f[2] ** 2 - sp.radius[None, None] ** 2
    # b^2 - a q as a (r^2 - |l|^2), l = f - (b / a) D the closest approach (no cancellation of
    # |f|^2 against b^2 / a: the plain form lost (distance / radius)^2 at grazing incidence)
    t = b / a
    l2 = (f[0] - t * Dx) ** 2 + (f[1] - t * Dy) ** 2 + (f[2] - t * Dz) ** 2
    disc = a * (sp.radius[None, None] ** 2 - l2)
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
    rel = tuple(_bk(o[i]) - qd.center[None, None, :, i] for i in range(3))
    r = safe_div(-_dot3(nq, rel), den, eps=1e-9, saturate=True)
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

def cast(scene: Scene, grid: RayGrid, xy, height, heading, t, *, soft: bool = False):
    """Cast a camera's ray grid from ``(xy, height)`` facing ``heading`` (rad) at time ``t``.

    Returns intensity, depth (m) and object id, each (R, C): the grid's transpose.
    ``soft``: vertical edges as the rays' footprints cover them (``_edges``; single-row
    grids: rings).
    """
    hit, ry = _nearest_hit(scene, grid, xy, height, heading, "branch")
    if soft:
        if _column_search(grid):
            raise ValueError("soft edges are for single-row cameras (rings), not pinholes")
        inten = _edges.soft_intensity(
            scene, (xy[0], xy[1], height), ry, hit,
            lambda origin: _nearest_hit(scene, grid, xy, height, heading, False, origin=origin)[0],
            lambda hits: _shade(scene, hits, t))
        return jax.lax.optimization_barrier((inten, _depth(hit, ry), hit.oid))
    inten = _shade(scene, hit, t)
    depth = _depth(hit, ry)
    # materialise the image: consumers that read it at several offsets (filters) would
    # otherwise have the whole shading fused, and recomputed, into them
    return jax.lax.optimization_barrier((inten, depth, hit.oid))

def _shade(scene: Scene, hit: _Hit, t):
    """The intensity of every hit (the background on a miss)."""
    cap = scene.capacity
    valid = hit.rho < _BIG
    u, v = jnp.where(valid, hit.u, 0.0), jnp.where(valid, hit.v, 0.0)
    # materialise the shading inputs: without the barrier XLA may fuse the whole hit
    # computation into each of the K sinusoids' loops (seen inside rollouts: 16x the work).
    # (A branch around the whole hit computation, as ``cast_depth`` has, measured slower
    # here: pinhole, 8 obstacles, 19.3 -> 22.0 ns a ray with the shading in the branch,
    # 30.9 with it after the branch.)
    # Measured 2026-12-25 (jax 0.10.2): the barrier does not hold in XLA's CPU pipeline. In
    # a ring robot's forward rollout the hit computation is fused once into the single
    # shading kernel. In a forward-mode tuning step each of the 16 terms' exps becomes its
    # own kernel that recomputes the hit (416 operations), since the value and the tangents
    # share it. A ``cond`` on ``t == t`` does materialise the inputs (116 operations a
    # kernel), but the step ran no faster (cruise, 8 and 64 robots).
    tex_id, u, v, cov = jax.lax.optimization_barrier((hit.tex, u, v, hit.cov))
    inten = tx.shade(scene.textures, tex_id, u, v, cov, t,
                     components=cap.components, has_images=cap.images > 0)
    return jnp.where(valid, inten, scene.background)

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

@jax.custom_jvp
def _turned(heading, az):
    """``cos_sin(az + heading)`` (each (C,)) for traced azimuths, by one small matrix
    product: elementwise, XLA would fuse their cos and sin into each of the dozen per-ray
    loops that use the directions (measured: 4 scalar trigonometric calls per ray in
    each); a dot's result is computed once and stored. Its derivative is written out: the
    dot's own transpose, under ``vmap`` and ``grad`` of a ring's image, cost 18 ms a ray
    (4 robots; against 2.7 us as below)."""
    ch, sh = cos_sin(heading)
    rot = jnp.stack([jnp.stack([ch, -sh]), jnp.stack([sh, ch])])
    cosp, sinp = jnp.dot(rot, jnp.stack(cos_sin(az)), precision=jax.lax.Precision.HIGHEST)
    return cosp, sinp

@_turned.defjvp
def _turned_jvp(primals, tangents):
    cosp, sinp = _turned(*primals)
    d = tangents[0] + tangents[1]
    return (cosp, sinp), (-sinp * d, cosp * d)

def _nearest_hit(scene: Scene, grid: RayGrid, xy, height, heading, caps_view, origin=None):
    """The nearest hit of every ray of the grid, and the rays' shared quantities.
    ``origin``: per-ray origins ``(x, y)``, each (R, C), in place of ``xy`` (the search per
    ray only)."""
    cap = scene.capacity
    # ray directions: the camera's azimuths turned by the heading. Static azimuths have
    # constant cos/sin, and the rotation is a few operations a column; traced ones are
    # turned by ``_turned``.
    az = grid.azimuth
    if is_concrete(az):
        ch, sh = cos_sin(heading)
        a64 = np.asarray(az, np.float64)
        ca, sa = (jnp.asarray(x, jnp.float32) for x in (np.cos(a64), np.sin(a64)))
        cosp, sinp = ch * ca - sh * sa, sh * ca + ch * sa
    else:
        cosp, sinp = _turned(heading, az)
    # rays are laid out (R, C), rows major: an image's row order, so a pinhole's image needs
    # no transposing copy, and the columns (the widest axis) are the vectorised one
    tau = grid.tan_el.T
    # the origin and directions are stored (``_stored``): XLA would otherwise recompute the
    # heading's cosine and sine polynomials for every ray and prism (ring, 8 obstacles: 40
    # operations of each pair's search)
    one = 1.0 + 0.0 * height
    xy, cosp, sinp = _stored(xy, one), _stored(cosp, one), _stored(sinp, one)
    o = (xy[0], xy[1], height) if origin is None else (origin[0], origin[1], height)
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
