"""The NumPy baselines of ``diffnav bench vision``: a plain ray caster of quads, vertical
boxes, walls and cylinders with the renderer's Fourier textures, and the vision
algorithms (bilinear warps, the same windows, trust region and ridge), vectorised over
pixels and patches. Checked against the project's own in ``tests/test_bench_vision.py``."""

from __future__ import annotations

import math

import numpy as np


def _np_scene(scene, i):
    """World ``i`` of stacked ``scene`` as NumPy arrays: quads, boxes and the texture table."""
    import jax

    from rendering import textures as tx

    s = jax.tree_util.tree_map(lambda a: np.asarray(a[i]), scene)
    kvec, amp, ph = (np.asarray(a, np.float64) for a in tx.fourier_table(
        jax.tree_util.tree_map(lambda a: a[i], scene.textures), scene.capacity.components))
    return s, (kvec, amp, ph, np.asarray(s.textures.mean, np.float64), np.asarray(s.textures.contrast, np.float64))


def _np_rays(width, height, fov):
    F = (width / 2) / math.tan(fov / 2)
    x = np.arange(width) - (width - 1) / 2
    y = (height - 1) / 2 - np.arange(height)
    X, Y = np.meshgrid(x, y)
    d = np.stack([np.full_like(X, F), -X, Y], -1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True), F


def _np_render(s, table, rays, F, pose, mount=0.15, blur=0.5):
    """Intensity and depth (H, W) of the quads and vertical boxes of NumPy scene ``s``."""
    kvec, amp, ph, mean, contrast = table
    c, sn = math.cos(pose[2]), math.sin(pose[2])
    d = rays @ np.array([[c, sn, 0], [-sn, c, 0], [0, 0, 1.0]])
    o = np.array([pose[0], pose[1], mount])
    best = np.full(d.shape[:2], np.inf)
    uv = np.zeros(d.shape[:2] + (2,))
    tex = np.zeros(d.shape[:2], np.int64)
    q = s.quads
    for k in np.flatnonzero(q.mask):
        n = np.cross(q.axis_u[k], q.axis_v[k])
        den = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((q.center[k] - o) @ n) / den
        p = o + t[..., None] * d - q.center[k]
        a, b = p @ q.axis_u[k], p @ q.axis_v[k]
        hit = (t > 1e-4) & (np.abs(a) <= q.half[k, 0]) & (np.abs(b) <= q.half[k, 1]) & (t < best)
        best = np.where(hit, t, best)
        uv = np.where(hit[..., None], np.stack([a, b], -1), uv)
        tex = np.where(hit, q.tex[k], tex)
    bx = s.boxes
    for k in np.flatnonzero(bx.mask):  # slabs in the box's frame
        cy, sy = math.cos(bx.yaw[k]), math.sin(bx.yaw[k])
        rot = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
        ol = (o - np.array([*bx.center[k], 0.0])) @ rot
        dl = d @ rot
        lo = np.array([-bx.half[k, 0], -bx.half[k, 1], bx.z[k, 0]])
        hi = np.array([bx.half[k, 0], bx.half[k, 1], bx.z[k, 1]])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - ol) / dl, (hi - ol) / dl
        tn, tf = np.nanmax(np.minimum(t1, t2), -1), np.nanmin(np.maximum(t1, t2), -1)
        hit = (tn <= tf) & (tn > 1e-4) & (tn < best)
        p = ol + tn[..., None] * dl
        on_x = np.abs(np.abs(p[..., 0]) - bx.half[k, 0]) < 1e-6
        best = np.where(hit, tn, best)
        u = np.where(on_x, p[..., 1] + bx.half[k, 1], p[..., 0] + bx.half[k, 0])  # the renderer's convention
        uv = np.where(hit[..., None], np.stack([u, p[..., 2]], -1), uv)
        tex = np.where(hit, bx.tex[k], tex)
    ok = np.isfinite(best)
    kv, am, pp = kvec[tex], amp[tex], ph[tex]  # (H, W, K, ...)
    phase = 2 * np.pi * (kv[..., 0] * uv[..., :1] + kv[..., 1] * uv[..., 1:]) + pp
    foot = (blur * np.where(ok, best, 0.0) / F)[..., None]  # the pixel's footprint (m)
    att = np.exp(-0.5 * (2 * np.pi * foot) ** 2 * (kv[..., 0] ** 2 + kv[..., 1] ** 2))
    val = mean[tex] + contrast[tex] * np.sum(am * att * np.cos(phase), -1)
    return np.where(ok, val, float(s.background)), np.where(ok, best, np.inf)


def _np_blur(f, sigma, radius=None):
    r = radius if radius is not None else max(1, int(math.ceil(3 * sigma)))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    for axis in (1, 0):
        fp = np.pad(f, [(r, r) if a == axis else (0, 0) for a in range(2)], mode="edge")
        n = f.shape[axis]
        f = sum(k[i] * np.take(fp, np.arange(i, i + n), axis=axis) for i in range(2 * r + 1))
    return f


def _np_bilinear(f, x, y):
    H, W = f.shape
    x0, y0 = np.floor(x), np.floor(y)
    ax, ay = x - x0, y - y0
    ok = (x >= 0) & (x <= W - 1) & (y >= 0) & (y <= H - 1)
    xi, yi = np.clip(x0, 0, W - 2).astype(int), np.clip(y0, 0, H - 2).astype(int)
    ax, ay = np.where(x0 >= W - 1, 1.0, ax), np.where(y0 >= H - 1, 1.0, ay)
    v = ((1 - ay) * ((1 - ax) * f[yi, xi] + ax * f[yi, xi + 1]) + ay * ((1 - ax) * f[yi + 1, xi] + ax * f[yi + 1, xi + 1]))
    return v, ok


def _np_pyramid(a, b, levels):
    out = [(a, b)]
    for _ in range(levels - 1):
        a, b = (_np_blur(x, 1.0, 3)[::2, ::2] for x in out[-1])
        out.append((a, b))
    return out


def _np_median3x3(u):
    """``diffnav.vision.median3x3`` of a (Py, Px) field, edges replicated."""
    pad = np.pad(u, 1, mode="edge")
    Py, Px = u.shape
    return np.median(np.stack([pad[i:i + Py, j:j + Px] for i in range(3) for j in range(3)]), 0)


def _np_peering_range(f0, f, *, baseline, focal, patch=8, iterations=3, levels=4, blur=0.7, step=1.0,
                      initial=None):
    """``diffnav.peering_range``: per-patch horizontal I2A, coarse to fine (each coarse
    level's field median-filtered, as ``flow_field``'s ``coarse_median``); ``initial``:
    a starting motion field (rows, cols) in px of the finest level. Returns the depth,
    the confidence and the motion (rows, cols)."""
    f0, f = _np_blur(f0, blur), _np_blur(f, blur)  # radius ceil(3 sigma), as ``blur_image``'s
    H, W = f0.shape
    oy, ox = np.arange(0, H - patch + 1, patch), np.arange(0, W - patch + 1, patch)
    org = np.stack(np.meshgrid(oy, ox, indexing="ij"), -1).reshape(-1, 2)[:, ::-1].astype(np.float64)  # (x, y)
    p = np.zeros(len(org)) if initial is None else np.asarray(initial, np.float64).reshape(-1) / 2 ** (levels - 1)
    energy = np.zeros(len(org))
    for lvl, (a, b) in reversed(list(enumerate(_np_pyramid(f0, f, levels)))):
        part = max(2, patch >> lvl)
        sz = max(part, min(patch, *a.shape))
        g = np.arange(sz)
        w1 = 0.5 - 0.5 * np.cos(2 * np.pi * (g + 0.5) / sz)
        psi = (w1[:, None] * w1[None, :]).reshape(-1)
        gx, gy = np.meshgrid(g, g)
        centre = org / 2**lvl + (part - 1) / 2
        X = centre[:, None, 0] - (sz - 1) / 2 + gx.reshape(1, -1)
        Y = centre[:, None, 1] - (sz - 1) / 2 + gy.reshape(1, -1)
        fv, _ = _np_bilinear(b, X, Y)
        for _ in range(iterations):
            ref, ok0 = _np_bilinear(a, X - p[:, None], Y)
            plus, okp = _np_bilinear(a, X - p[:, None] - step, Y)
            minus, okm = _np_bilinear(a, X - p[:, None] + step, Y)
            D = plus - minus
            w = psi[None] * (ok0 & okp & okm)
            A = np.sum(w * D * D, 1)
            rhs = 2 * np.sum(w * (fv - ref) * D, 1)
            lam = 1e-6 * A + 1e-20
            p = p + step * np.clip(rhs / (A + lam), -2.0, 2.0)
            energy = np.where(w.sum(1) > 0, A / np.maximum(w.sum(1), 1e-12), 0.0)
        if lvl:
            if len(oy) > 1 and len(ox) > 1:
                p = _np_median3x3(p.reshape(len(oy), len(ox))).reshape(-1)
            p = 2 * p
    u = p.reshape(len(oy), len(ox))
    ok = u > focal * baseline / 100.0
    return np.where(ok, focal * baseline / np.where(ok, u, 1.0), 100.0), energy.reshape(u.shape) * ok, u


def _np_surface(f0, f, *, baseline, focal, iterations=5, levels=2):
    """``diffnav.surface_orientation``: global I2A of translation, compression and shear
    (uniform weights, reference steps 1 px and 2 / max(H, W) of the full image)."""
    p = np.zeros(3)
    steps = np.array([1.0, 2.0 / max(f0.shape), 2.0 / max(f0.shape)])
    for lvl, (a, b) in reversed(list(enumerate(_np_pyramid(f0, f, levels)))):
        H, W = a.shape
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
        cx, cy = (W - 1) / 2, (H - 1) / 2

        def warp(q, a=a, xx=xx, yy=yy, cx=cx, cy=cy):
            Mi = np.linalg.inv(np.array([[1 + q[1], q[2]], [0.0, 1.0]]))
            rx, ry = xx - cx - q[0], yy - cy
            return _np_bilinear(a, Mi[0, 0] * rx + Mi[0, 1] * ry + cx, Mi[1, 0] * rx + Mi[1, 1] * ry + cy)

        for _ in range(iterations):
            ref, ok = warp(p)
            Ds = []
            for j in range(3):
                e = np.eye(3)[j] * steps[j]
                (pl, o1), (mi, o2) = warp(p + e), warp(p - e)
                Ds.append(pl - mi)
                ok = ok & o1 & o2
            D = np.stack(Ds, -1)
            A = np.einsum("hw,hwi,hwj->ij", ok, D, D)
            rhs = 2 * np.einsum("hw,hw,hwi->i", ok, b - ref, D)
            p = p + steps * np.linalg.solve(A + (1e-6 * np.trace(A) / 3 + 1e-20) * np.eye(3), rhs)
        if lvl:
            p = p * np.array([2.0, 1.0, 1.0])
    u0, C, S = p
    return focal * baseline / u0, math.atan(-focal * C / u0), math.atan(focal * S / u0)


def _np_ring(s, table, pose, *, n=250, samples=4, acceptance=2.0, height=0.15):
    """A level ring (``n`` units, ``samples`` rays a unit across the Gaussian acceptance of
    ``acceptance`` units FWHM, hard edges) of walls, vertical boxes and cylinders:
    intensity and range (n,)."""
    kvec, amp, ph, mean, contrast = table
    sig = acceptance * 2 * np.pi / n / 2.3548
    off = np.linspace(-1.5, 1.5, samples) if samples > 1 else np.zeros(1)
    wts = np.exp(-0.5 * off**2)
    wts /= wts.sum()
    az = pose[2] + 2 * np.pi * np.arange(n)[:, None] / n + off[None, :] * sig * 0.7
    dx, dy = np.cos(az), np.sin(az)
    best, u = np.full(az.shape, np.inf), np.zeros(az.shape)
    tex = np.zeros(az.shape, np.int64)
    segs = []  # (p0, p1, z, tex, u offset)
    w = s.walls
    for k in np.flatnonzero(w.mask):
        segs.append((w.p0[k], w.p1[k], w.z[k], w.tex[k], 0.0))
    bx = s.boxes
    for k in np.flatnonzero(bx.mask):
        c, sn = math.cos(bx.yaw[k]), math.sin(bx.yaw[k])
        hx, hy = bx.half[k]
        corners = [np.asarray(bx.center[k]) + np.array([c * x - sn * y, sn * x + c * y])
                   for x, y in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))]
        run = 0.0
        for j in range(4):
            a, b = corners[j], corners[(j + 1) % 4]
            segs.append((a, b, bx.z[k], bx.tex[k], run))
            run += float(np.linalg.norm(b - a))
    for p0, p1, z, t, u0 in segs:
        if not (z[0] <= height <= z[1]):
            continue
        e = np.asarray(p1) - np.asarray(p0)
        wx, wy = np.asarray(p0) - pose[:2]
        den = dx * e[1] - dy * e[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            rho = (wx * e[1] - wy * e[0]) / den
            frac = (wx * dy - wy * dx) / den
        hit = (np.abs(den) > 1e-9) & (rho > 1e-4) & (frac >= 0) & (frac <= 1) & (rho < best)
        best = np.where(hit, rho, best)
        u = np.where(hit, u0 + frac * np.linalg.norm(e), u)
        tex = np.where(hit, t, tex)
    cy = s.cylinders
    for k in np.flatnonzero(cy.mask):
        if not (cy.z[k, 0] <= height <= cy.z[k, 1]):
            continue
        ox, oy = pose[0] - cy.center[k, 0], pose[1] - cy.center[k, 1]
        bq = ox * dx + oy * dy
        disc = bq * bq - (ox * ox + oy * oy - cy.radius[k] ** 2)
        rho = -bq - np.sqrt(np.maximum(disc, 0.0))
        hit = (disc > 0) & (rho > 1e-4) & (rho < best)
        ang = np.arctan2(pose[1] + rho * dy - cy.center[k, 1], pose[0] + rho * dx - cy.center[k, 0])
        best = np.where(hit, rho, best)
        u = np.where(hit, ang * cy.radius[k], u)
        tex = np.where(hit, cy.tex[k], tex)
    ok = np.isfinite(best)
    kv, am, pp = kvec[tex], amp[tex], ph[tex]
    phase = 2 * np.pi * (kv[..., 0] * u[..., None] + kv[..., 1] * height) + pp
    foot = (0.7 * sig * np.where(ok, best, 0.0))[..., None]
    att = np.exp(-0.5 * (2 * np.pi * foot) ** 2 * kv[..., 0] ** 2)
    val = np.where(ok, mean[tex] + contrast[tex] * np.sum(am * att * np.cos(phase), -1), float(s.background))
    return val @ wts, np.where(ok, best, np.inf)[:, samples // 2]


def _np_shift_ring(f, s_):
    n = f.shape[-1]
    k = np.fft.rfftfreq(n)
    ph = np.exp(-2j * np.pi * k * s_)
    ph[-1] = np.cos(np.pi * s_)
    return np.fft.irfft(np.fft.rfft(f) * ph, n=n)


def _np_blur_ring(f, sigma, radius=36):
    n = f.shape[-1]
    k = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    taps = np.zeros(n)
    taps[np.arange(-radius, radius + 1) % n] = k / k.sum()
    return np.fft.irfft(np.fft.rfft(f) * np.fft.rfft(taps), n=n)


def _np_egomotion(f0, f1, f, *, separation, rotation_step, iterations=2):
    """``diffnav.vision.egomotion``: coarse motion by FFT correlations, then interpolation
    between the turned and moved references."""
    n = f0.shape[-1]
    a0, a1, b = f0 - f0.mean(), f1 - f1.mean(), f - f.mean()
    d = a1 - a0
    fb = np.fft.rfft(b)
    corr = lambda x: np.fft.irfft(np.conj(np.fft.rfft(x)) * fb, n=n)  # noqa: E731
    dd = float(d @ d)
    proj = corr(d) - float(a0 @ d)
    score = 2 * corr(a0) + (proj * proj / dd if dd > 1e-12 else 0.0)
    k = int(np.argmax(score))
    c0, cm, cp = score[k], score[(k - 1) % n], score[(k + 1) % n]
    den = cm - 2 * c0 + cp
    frac = float(np.clip(0.5 * (cm - cp) / den, -0.5, 0.5)) if abs(den) > 1e-12 else 0.0
    r = -(((k + frac + n / 2) % n) - n / 2) * 2 * np.pi / n
    rot = lambda g, ang: _np_shift_ring(g, -ang * n / (2 * np.pi))  # noqa: E731
    a = 0.0
    for _ in range(iterations):
        g0, g1 = rot(f0, r), rot(f1, r)
        B = np.stack([g1 - g0, (rot(f0, r + rotation_step) - rot(f0, r - rotation_step)) / (2 * rotation_step)], -1)
        A = B.T @ B
        sol = np.linalg.solve(A + (1e-6 * np.trace(A) / 2 + 1e-20) * np.eye(2), B.T @ (f - g0))
        a, r = sol[0], r + sol[1]
    return a * separation, r


def _path_numpy(s, table, task, info, start, params, horizon):
    """One robot's path: both rings each step, egomotion from the last step's pair, the
    path integrated; the body follows the scripted speed and turn."""
    sep, blur = task.separation, float(np.asarray(params.rings.blur))
    step = float(np.asarray(params.egomotion.rotation_step))
    pose, est = np.asarray(start, np.float64), np.asarray(start, np.float64)

    def rings(p):
        c, sn = math.cos(p[2]), math.sin(p[2])
        return [_np_blur_ring(_np_ring(s, table, p + np.array([o * c, o * sn, 0.0]))[0], blur)
                for o in (-sep / 2, sep / 2)]

    refs = rings(pose)
    for t in range(horizon):
        now = rings(pose)
        dist, turn = _np_egomotion(refs[0], refs[1], now[0], separation=sep, rotation_step=step)
        mid = est[2] + 0.5 * turn
        est = est + np.array([dist * math.cos(mid), dist * math.sin(mid), turn])
        refs = now
        w = float(info.bias) + float(info.amplitude) * math.sin(2 * math.pi * t * task.dt / float(info.period))
        v = task.speed
        pose = pose + np.array([v * math.cos(pose[2]) * task.dt, v * math.sin(pose[2]) * task.dt, w * task.dt])
    return est
