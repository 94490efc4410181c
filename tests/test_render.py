import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rendering as R
from rendering import textures as tx

POSE = jnp.array([20.0, 0.07, 0.2])


def test_ring_depth_matches_corridor_geometry(corridor, small_ring):
    out = jax.jit(R.render)(corridor, small_ring, POSE)
    th = POSE[2] + 2 * np.pi * np.arange(60) / 60
    s = np.sin(th)
    want = np.where(s > 1e-6, (0.3 - POSE[1]) / np.maximum(s, 1e-9),
                    np.where(s < -1e-6, (0.3 + POSE[1]) / np.maximum(-s, 1e-9), R.MAX_RANGE))
    ok = np.abs(s) > 0.05
    np.testing.assert_allclose(np.asarray(out.depth)[ok], want[ok], rtol=1e-5)
    ids = np.asarray(out.object_id)
    assert set(ids[s > 0.05]) == {0} and set(ids[s < -0.05]) == {1}


def test_pinhole_sees_plane_at_range():
    sc = R.worlds.textured_plane(0.4)
    cam = R.Pinhole(width=32, height=24)
    out = R.render(sc, cam, jnp.zeros(3))
    g = cam.grid()
    # depth along each ray to the plane x = 0.4: 0.4 / (cos(az) / sqrt(1 + tan_el^2))
    want = 0.4 * np.sqrt(1 + np.asarray(g.tan_el) ** 2) / np.cos(np.asarray(g.azimuth))[:, None]
    np.testing.assert_allclose(np.asarray(out.depth), want.T, rtol=1e-5)
    assert out.intensity.shape == (24, 32)


def test_rigs_shapes_and_views():
    sc = R.worlds.corridor()
    lat = R.render(sc, R.lateral_pair(R.Pinhole(width=8, height=6)), jnp.array([1.0, 0.1, 0.0]))
    assert lat.intensity.shape == (2, 6, 8)
    # left view sees the left wall (id 0) at 0.2 m, right view the right wall at 0.4 m
    assert np.all(np.asarray(lat.object_id)[0, :3] == 0)
    np.testing.assert_allclose(np.asarray(lat.depth)[0, 2:4, 3:5].min(), 0.2, rtol=0.02)
    np.testing.assert_allclose(np.asarray(lat.depth)[1, 2:4, 3:5].min(), 0.4, rtol=0.02)
    pair = R.render(R.worlds.textured_plane(0.5), R.paraxial_pair(0.02, R.Pinhole(width=8, height=6)), jnp.zeros(3))
    assert pair.intensity.shape == (2, 6, 8)
    rings = R.render(sc, R.ring_pair(0.1, R.Ring(n_units=20)), jnp.array([1.0, 0.0, 0.0]))
    assert rings.intensity.shape == (2, 20)


def test_vmap_over_poses_matches_loop(corridor, small_ring):
    poses = jnp.stack([jnp.linspace(20, 21, 5), jnp.linspace(-0.1, 0.1, 5), jnp.linspace(-0.3, 0.3, 5)], 1)
    batched = jax.jit(jax.vmap(R.render, (None, None, 0)))(corridor, small_ring, poses)
    for i in range(5):
        one = R.render(corridor, small_ring, poses[i])
        # float32: texture phases 2 pi k u at u ~ 20 m carry ~1e-4 rounding that depends
        # on the order of operations, which batching changes
        np.testing.assert_allclose(batched.intensity[i], one.intensity, atol=5e-4)
        np.testing.assert_allclose(batched.depth[i], one.depth, rtol=1e-6)


def test_render_each_matches_separate_renders_and_compiles_once(corridor, small_ring, small_pinhole):
    from rendering.views import _render_each

    poses = jnp.stack([jnp.linspace(20, 21, 3), jnp.linspace(-0.1, 0.1, 3), jnp.linspace(-0.3, 0.3, 3)], 1)
    for cam in (small_ring, R.lateral_pair(small_pinhole)):  # a ring; pinholes in a rig
        each = R.render_each(corridor, cam, poses)
        assert each.intensity.shape == (3, *cam.image_shape)
        for i in range(3):
            one = R.render(corridor, cam, poses[i])
            np.testing.assert_allclose(each.intensity[i], one.intensity, atol=5e-4)  # float32 phases at u ~ 20 m
            np.testing.assert_allclose(each.depth[i], one.depth, rtol=1e-6)
    # a rig's views at its mounts' world poses (Rig.poses, mount_pose) are the rig's render
    rig = R.lateral_pair(small_pinhole)
    at = rig.poses(poses[1])
    np.testing.assert_allclose(at[0], R.mount_pose(poses[1], rig.mounts[0]), atol=1e-6)
    np.testing.assert_allclose(at[:, 2], poses[1, 2] + rig.mounts[:, 2], atol=1e-6)
    np.testing.assert_allclose(R.render_each(corridor, rig.camera, at).intensity, R.render(corridor, rig, poses[1]).intensity,
                               atol=5e-4)
    # called again with other poses: no new compilation
    n = _render_each._cache_size()
    R.render_each(corridor, small_ring, poses + 0.01)
    assert _render_each._cache_size() == n
    with pytest.raises(ValueError, match=r"poses must have shape \(V, 3\)"):
        R.render_each(corridor, small_ring, jnp.zeros(3))
    with pytest.raises(ValueError, match="poses must be finite"):
        R.render_each(corridor, small_ring, poses.at[1, 0].set(jnp.inf))
    with pytest.raises(ValueError, match="camera must be"):
        R.render_each(corridor, "ring", poses)


@pytest.mark.slow  # 10-15 s of compilation: the default run's budget
def test_render_each_batches_and_differentiates(corridor, small_ring):
    """Batched over scenes, differentiable in the poses, like ``render``."""
    poses = jnp.stack([jnp.linspace(20, 21, 3), jnp.linspace(-0.1, 0.1, 3), jnp.linspace(-0.3, 0.3, 3)], 1)
    scenes = R.stack([corridor, corridor])
    b = jax.jit(jax.vmap(R.render_each, (0, None, None)))(scenes, small_ring, poses).intensity
    np.testing.assert_allclose(b[1], R.render_each(corridor, small_ring, poses).intensity, atol=5e-4)
    depth = lambda y: jnp.sum(R.render_each(corridor, small_ring, poses.at[:, 1].set(y)).depth)  # noqa: E731
    e = 1e-3
    assert float(jax.grad(depth)(0.05)) == pytest.approx(float(depth(0.05 + e) - depth(0.05 - e)) / (2 * e), rel=0.02)


def test_vmap_over_scenes_matches_loop(small_pinhole):
    cap = R.Capacity(walls=3, boxes=1, cylinders=2, planes=1, spheres=0, quads=0, textures=6)
    scenes = [R.worlds.corridor(width=0.5, capacity=cap),
              R.worlds.corridor_with_obstacle(width=0.8, obstacle_x=1.5, capacity=cap),
              R.worlds.tapered_corridor(capacity=cap)]
    st = R.stack(scenes)
    pose = jnp.array([1.0, 0.0, 0.1])
    batched = jax.jit(jax.vmap(R.render, (0, None, None)))(st, small_pinhole, pose)
    for i, s in enumerate(scenes):
        one = R.render(s, small_pinhole, pose)
        np.testing.assert_allclose(batched.intensity[i], one.intensity, atol=1e-6)
        np.testing.assert_array_equal(batched.object_id[i], one.object_id)


def _fd_check(f, x, eps, rtol, atol=1e-3):
    """Gradient of ``f`` against Richardson-extrapolated central differences."""
    g = jax.grad(f)(x)

    def cd(h, e):
        return (f(x + h * e) - f(x - h * e)) / (2 * h)

    fd = np.array([(4 * cd(eps / 2, e) - cd(eps, e)) / 3 for e in np.eye(x.shape[0], dtype=np.float32)])
    g = np.asarray(g)
    assert np.all(np.isfinite(g))
    # norm-wise relative error: components can differ in size by orders of magnitude
    assert np.linalg.norm(g - fd) <= rtol * np.linalg.norm(fd) + atol, (g, fd)


@pytest.mark.parametrize("texture", [tx.sine_grating(0.08), tx.square_grating(0.1), tx.noise(0.05, seed=2),
                                     tx.checkerboard(0.12)], ids=["sine", "square", "noise", "checker"])
def test_pose_gradient_matches_finite_differences(texture, small_ring):
    sc = R.worlds.corridor(length=40.0, left=texture, right=texture, floor=None,
                           capacity=R.Capacity(walls=2, boxes=0, cylinders=0, planes=0, spheres=0, quads=0))
    w = jnp.asarray(np.random.default_rng(0).normal(size=60), jnp.float32)
    f = jax.jit(lambda p: jnp.sum(w * R.render(sc, small_ring, p).intensity))
    _fd_check(f, jnp.array([20.0, 0.05, 0.1]), 2e-3, rtol=0.02)


def test_texture_and_camera_gradients(small_ring):
    w = jnp.asarray(np.random.default_rng(1).normal(size=60), jnp.float32)

    def f(params):
        period, acceptance = params
        t = tx.sine_grating(0.1)
        sc = R.worlds.corridor(length=40.0, left=t, right=t, floor=None,
                               capacity=R.Capacity(walls=2, boxes=0, cylinders=0, planes=0, spheres=0, quads=0))
        texs = sc.textures
        sc = type(sc)(**{**{k: getattr(sc, k) for k in ("walls", "boxes", "cylinders", "planes", "spheres",
                                                         "quads", "background", "capacity")},
                         "textures": type(texs)(**{**texs.__dict__, "period": texs.period.at[0].set(period)})})
        cam = R.Ring(n_units=60, acceptance=acceptance)
        return jnp.sum(w * R.render(sc, cam, jnp.array([20.0, 0.05, 0.1])).intensity)

    _fd_check(jax.jit(f), jnp.array([0.1, 0.1]), 1e-4, rtol=0.03)


def test_no_nan_gradients_on_hard_views():
    sc = R.worlds.obstacle_field(4, seed=1, capacity=R.Capacity(walls=0, boxes=0, cylinders=4, planes=1, spheres=0,
                                                                quads=0, textures=5))
    for cam in (R.Ring(n_units=60), R.Pinhole(width=16, height=12)):
        # the scene is an argument: captured as a constant it compiles several times slower
        grad = jax.jit(jax.grad(lambda p, s: R.render(s, cam, p).intensity.sum()))
        for pose in (jnp.array([0.0, 0.0, 0.0]), jnp.array([0.0, 0.0, math.pi])):
            g = grad(pose, sc)
            assert np.all(np.isfinite(np.asarray(g)))
    flat = R.worlds.corridor(left=tx.constant(0.5), right=tx.constant(0.5), floor=None)
    g = jax.jit(jax.grad(lambda p, s: R.render(s, R.Ring(n_units=30), p).intensity.sum()))(jnp.array([1.0, 0.0, 0.0]), flat)
    np.testing.assert_allclose(np.asarray(g), 0.0, atol=1e-6)


def test_antialiasing_fades_fine_gratings():
    fine = tx.sine_grating(0.002)  # far below a ring unit's footprint at 0.3 m
    sc = R.worlds.corridor(length=40.0, left=fine, right=fine, floor=None)
    img = np.asarray(R.render(sc, R.Ring(), jnp.array([20.0, 0.0, 0.0])).intensity)
    assert np.abs(img - 0.5).max() < 1e-3
    coarse = tx.sine_grating(0.2)
    sc = R.worlds.corridor(length=40.0, left=coarse, right=coarse, floor=None)
    img = np.asarray(R.render(sc, R.Ring(), jnp.array([20.0, 0.0, 0.0])).intensity)
    assert img.max() - img.min() > 0.9


def test_moving_grating_moves_with_time():
    g = tx.square_grating(0.1, velocity=0.05)
    sc = R.worlds.corridor(length=40.0, left=g, right=g, floor=None)
    ring = R.Ring(n_units=90)
    a = R.render(sc, ring, jnp.array([20.0, 0.0, 0.0]), 0.0).intensity
    b = R.render(sc, ring, jnp.array([20.1, 0.0, 0.0]), 2.0).intensity  # pattern moved 0.1 m
    np.testing.assert_allclose(a, b, atol=2e-4)
    c = R.render(sc, ring, jnp.array([20.0, 0.0, 0.0]), 1.0).intensity
    assert np.abs(np.asarray(a) - np.asarray(c)).max() > 0.3


def test_image_texture_from_file(tmp_path):
    import cv2

    rng = np.random.default_rng(0)
    brick = (cv2.GaussianBlur(rng.random((64, 64)).astype(np.float32), (0, 0), 2) * 255).astype(np.uint8)
    path = tmp_path / "brick.png"
    cv2.imwrite(str(path), brick)
    t = tx.image(path, size=(0.5, 0.5))
    lean = R.Capacity.only(walls=2, planes=1)  # unused kinds cost compile time
    sc = R.worlds.corridor(left=t, right=t, capacity=dataclasses.replace(lean, images=1, image_size=64))
    out = R.render(sc, R.Pinhole(width=16, height=12), jnp.array([1.0, 0.0, 0.5]))
    img = np.asarray(out.intensity)
    assert np.all(np.isfinite(img)) and img.std() > 0.01
    g = jax.jit(jax.grad(lambda p: R.render(sc, R.Ring(n_units=30), p).intensity.sum()))(jnp.array([1.0, 0.0, 0.0]))
    assert np.all(np.isfinite(np.asarray(g)))


def test_bad_pose_rejected_before_compilation(corridor, small_ring):
    with pytest.raises(ValueError, match="pose must be finite"):
        R.render(corridor, small_ring, jnp.array([jnp.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="pose must have shape"):
        R.render(corridor, small_ring, jnp.zeros(2))
    with pytest.raises(ValueError, match="camera must be"):
        R.render(corridor, "ring", jnp.zeros(3))


def test_render_traces_once_across_poses(corridor, small_ring):
    traces = []

    @jax.jit
    def f(p):
        traces.append(1)
        return R.render(corridor, small_ring, p).intensity

    for i in range(5):
        f(jnp.array([1.0 + i, 0.0, 0.1 * i])).block_until_ready()
    assert len(traces) == 1


def test_samples_smooth_occlusion_edges():
    sc = R.worlds.obstacle_field(1, seed=0, extent=(0.5, 1.5, -0.5, 0.5), clear=())
    x = np.linspace(-0.02, 0.02, 41)

    def profile(ring):
        return np.array([float(R.render(sc, ring, jnp.array([0.0, float(y), 0.0])).intensity.sum()) for y in x])

    hard = np.abs(np.diff(profile(R.Ring(n_units=60)))).max()
    soft = np.abs(np.diff(profile(R.Ring(n_units=60, samples=8)))).max()
    assert soft < hard


@pytest.mark.parametrize("samples", [1, 4, 8])
def test_a_wide_acceptance_ring_turns_without_aliasing(samples):
    """Turning by 3.5 units gives the software-rotated ring (band-limited by the
    acceptance): rays spread over the acceptance are each filtered as wide as their
    spacing (narrower per-ray filters passed texture detail that moved erratically:
    40 % of the signal with 4 rays before)."""
    sc = R.worlds.textured_room(n_objects=4, seed=1)
    ring = R.Ring(n_units=250, samples=samples, acceptance=2.5 * (2 * math.pi / 250))
    p = np.array([0.1, -0.2, 0.3])
    f0 = R.render(sc, ring, jnp.asarray(p, jnp.float32)).intensity
    f = R.render(sc, ring, jnp.asarray(p + [0.0, 0.0, math.radians(5.0)], jnp.float32)).intensity
    k = np.fft.rfftfreq(250)
    rot = np.fft.irfft(np.fft.rfft(np.asarray(f0, np.float64)) * np.exp(2j * np.pi * k * 5.0 / 1.44), n=250)
    resid = np.sum((np.asarray(f, np.float64) - rot) ** 2)
    signal = np.sum((np.asarray(f, np.float64) - np.asarray(f0, np.float64)) ** 2)
    assert resid < 0.04 * signal


@pytest.mark.parametrize("camera", [R.Ring(n_units=60, samples=3), R.Pinhole(width=16, height=12),
                                    R.Pinhole(width=16, height=12, mount_height=0.8),
                                    R.lateral_pair(R.Pinhole(width=8, height=6))],
                         ids=["ring", "pinhole", "pinhole-above-the-tops", "rig"])
def test_render_depth_is_render_without_intensity(camera):
    """(Above the cylinders' tops, 0.5 m, the pinhole's search takes its caps' branch.)"""
    sc = R.worlds.obstacle_field(6, seed=2, extent=(0.4, 2.0, -1.0, 1.0), clear=((0.0, 0.0, 0.3),))
    poses = jnp.array([[0.0, 0.0, 0.0], [0.1, -0.05, 0.7], [-0.1, 0.1, -2.0]])
    full = jax.vmap(lambda p: R.render(sc, camera, p))(poses)
    rng = jax.jit(jax.vmap(lambda p: R.render_depth(sc, camera, p)))(poses)
    np.testing.assert_allclose(np.asarray(rng.depth), np.asarray(full.depth), rtol=1e-5)  # separate programs: float32 rounding
    np.testing.assert_array_equal(np.asarray(rng.object_id), np.asarray(full.object_id))
    one = R.render_depth(sc, camera, poses[1])
    np.testing.assert_allclose(np.asarray(one.depth), np.asarray(rng.depth[1]), rtol=1e-5)


def test_render_depth_gradient_and_bad_input(corridor, small_ring):
    # unit 15 of 60 looks left at the wall 0.3 m from the axis: depth = 0.3 - y
    d = lambda y: R.render_depth(corridor, small_ring, jnp.array([20.0, y, 0.0])).depth[15]  # noqa: E731
    assert float(jax.grad(d)(0.05)) == pytest.approx(-1.0, rel=1e-4)
    with pytest.raises(ValueError, match="pose"):
        R.render_depth(corridor, small_ring, jnp.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="camera"):
        R.render_depth(corridor, "ring", jnp.zeros(3))


def test_cos_sin_polynomial_is_accurate_and_differentiable():
    from rendering._cpu import cos_sin

    x = np.concatenate([np.linspace(-7, 7, 10001), np.linspace(-1e4, 1e4, 10001)]).astype(np.float32)
    c, s = jax.jit(cos_sin)(jnp.asarray(x))
    assert np.abs(np.asarray(c) - np.cos(x.astype(np.float64))).max() < 1e-6
    assert np.abs(np.asarray(s) - np.sin(x.astype(np.float64))).max() < 1e-6
    g = jax.vmap(jax.grad(lambda a: cos_sin(a)[1]))(jnp.asarray(x[:100]))
    np.testing.assert_allclose(np.asarray(g), np.cos(x[:100].astype(np.float64)), atol=2e-5)


def test_atan2_polynomial_is_accurate_and_differentiable():
    from rendering._cpu import atan2

    rng = np.random.default_rng(3)
    y, x = rng.normal(size=(2, 20000)) * np.exp(rng.uniform(-8, 8, (2, 20000)))
    y[:8], x[:8] = [0, 0, 1, -1, 0, 0, 1, -1], [0, 1, 0, 0, -1, 2, 1, -1]
    got = np.asarray(jax.jit(atan2)(jnp.asarray(y, jnp.float32), jnp.asarray(x, jnp.float32)))
    want = np.arctan2(y.astype(np.float32).astype(np.float64), x.astype(np.float32).astype(np.float64))
    # atan2(-0., -1) is -pi for NumPy and +pi here: compare angles modulo 2 pi
    err = np.abs((got - want + np.pi) % (2 * np.pi) - np.pi)
    assert err.max() < 5e-7
    gy, gx = jax.vmap(jax.grad(atan2, (0, 1)))(jnp.asarray(y[8:200], jnp.float32), jnp.asarray(x[8:200], jnp.float32))
    r2 = x[8:200] ** 2 + y[8:200] ** 2
    np.testing.assert_allclose(np.asarray(gy), x[8:200] / r2, rtol=2e-4, atol=1e-6)
    np.testing.assert_allclose(np.asarray(gx), -y[8:200] / r2, rtol=2e-4, atol=1e-6)
    g0 = jax.grad(atan2, (0, 1))(0.0, 0.0)
    assert np.all(np.isfinite(np.asarray(g0)))


def test_shade_is_the_filtered_fourier_sum_of_every_kind():
    specs = [tx.constant(0.4), tx.sine_grating(0.08, orientation=0.3, phase=0.7, velocity=0.05),
             tx.square_grating(0.1, orientation=-1.1, phase=2.0), tx.checkerboard(0.12, orientation=0.5),
             tx.noise(0.05, seed=4), tx.noise(0.03, seed=5, velocity=-0.1)]
    K = 16
    table = tx.build_table(specs, capacity=8, components=K, images=0, image_size=1)
    rng = np.random.default_rng(0)
    n = 4000
    tid = rng.integers(0, len(specs), n)
    u, v = rng.uniform(-3, 3, n), rng.uniform(0, 1, n)
    la, lb, lc = rng.normal(0, 0.01, (3, n))  # footprints L L^T, L = [[la, 0], [lb, lc]] (m)
    cov = (la * la, la * lb, lb * lb + lc * lc)
    t = 1.7
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    got = jax.jit(lambda *a: tx.shade(table, *a, components=K, has_images=False))(
        jnp.asarray(tid, jnp.int32), f32(u), f32(v), tuple(f32(c) for c in cov), f32(t))
    kvec, amp, ph = (np.asarray(x, np.float64) for x in tx.fourier_table(table, K))
    mean, contrast, vel = (np.asarray(getattr(table, f), np.float64) for f in ("mean", "contrast", "velocity"))
    k, uu = kvec[tid], u - vel[tid] * t
    quad = k[..., 0] ** 2 * cov[0][:, None] + 2 * k[..., 0] * k[..., 1] * cov[1][:, None] + k[..., 1] ** 2 * cov[2][:, None]
    want = mean[tid] + contrast[tid] * np.sum(amp[tid] * np.exp(-2 * np.pi**2 * quad)
                                              * np.cos(2 * np.pi * (k[..., 0] * uu[:, None] + k[..., 1] * v[:, None]) + ph[tid]), 1)
    np.testing.assert_allclose(np.asarray(got), want, atol=2e-5)
    # the series are what each kind should be, unfiltered, at points off the edges
    x = np.concatenate([np.linspace(0.03, 0.47, 25), np.linspace(0.53, 0.97, 25)])
    sq = tx.build_table([tx.square_grating(1.0)], capacity=1, components=64, images=0, image_size=1)
    z = jnp.zeros(50)
    img = np.asarray(tx.shade(sq, jnp.zeros(50, jnp.int32), f32(x), z, (z, z, z), 0.0, components=64, has_images=False))
    np.testing.assert_allclose(img, np.where(x < 0.5, 1.0, 0.0), atol=0.05)
    # noise: wavelengths in [period, 4 period], intensity standard deviation about 1/6
    nz = tx.build_table([tx.noise(0.05, seed=s) for s in range(4)], capacity=4, components=K, images=0, image_size=1)
    kv_, _, _ = tx.fourier_table(nz, K)
    wl = 1.0 / np.linalg.norm(np.asarray(kv_), axis=-1)
    assert wl.min() >= 0.05 * 0.999 and wl.max() <= 0.2 * 1.001
    pts = rng.uniform(0, 20, (2, 20000))
    vals = [np.asarray(tx.shade(nz, jnp.full(20000, i, jnp.int32), f32(pts[0]), f32(pts[1]),
                                (jnp.zeros(20000),) * 3, 0.0, components=K, has_images=False)) for i in range(4)]
    sd = [float(np.std(w)) for w in vals]
    assert all(abs(s - 1 / 6) < 0.02 for s in sd), sd
    assert abs(np.corrcoef(vals[0], vals[1])[0, 1]) < 0.1  # seeds give different patterns


def _prism_field():
    """13 cylinders (some raised off the floor, one wide and close) and 10 boxes: enough
    prisms of a kind, for the column-level prism search of pinholes (``raycast._SEARCH``)."""
    rng = np.random.default_rng(5)
    b = R.SceneBuilder(R.Capacity(walls=2, boxes=10, cylinders=13, planes=1, spheres=0, quads=0, textures=4))
    t = [tx.noise(0.04, seed=3), tx.sine_grating(0.07), tx.checkerboard(0.1)]
    b.add_wall((3.0, -3.0), (3.0, 3.0), z=(0.0, 1.0), texture=t[1])
    for i in range(12):
        a = 2 * math.pi * i / 12
        lo = 0.1 * (i % 3 == 0)
        b.add_cylinder((1.2 * math.cos(a), 1.2 * math.sin(a)), 0.08 + 0.01 * (i % 4),
                       z=(lo, lo + rng.uniform(0.2, 0.5)), texture=t[i % 3])
    b.add_cylinder((0.6, 0.0), 0.3, z=(0.3, 0.6), texture=t[0])
    for i in range(10):
        a = 2 * math.pi * (i + 0.5) / 10
        b.add_box((2.0 * math.cos(a), 2.0 * math.sin(a)), (0.1, 0.15), yaw=float(a), z=(0.0, 0.3 + 0.04 * i),
                  texture=t[(i + 1) % 3])
    b.add_plane(0.0, texture=tx.checkerboard(0.25))
    return b.build()


PRISM_CAMS = [R.Pinhole(width=40, height=30, fov=math.radians(100)),
              R.Pinhole(width=40, height=30, fov=math.radians(100), mount_height=0.9),  # sees tops
              R.Pinhole(width=40, height=30, fov=math.radians(100), mount_height=0.05),  # and bottoms
              R.lateral_pair(R.Pinhole(width=12, height=10))]


@pytest.mark.slow  # 10-20 s: the default run's 10-minute budget
def test_column_search_matches_per_ray_search():
    """The column-level prism search renders what the per-ray search does (intensity, depth
    and ids; a ray whose id differs grazes a prism's top or bottom edge, where the two
    round differently), batched over poses as one pose at a time."""
    from rendering import raycast, views

    sc = _prism_field()
    poses = jnp.array([[0.0, 0.0, 0.0], [0.1, -0.2, 2.0], [-0.3, 0.2, -1.7]])

    def batched(search):
        one = lambda s, c, p: views._render_view(s, c, p, jnp.zeros(3, jnp.float32), jnp.float32(0.3))  # noqa: E731
        rig = lambda s, c, p: jax.vmap(lambda m: views._render_view(s, c.camera, p, m, jnp.float32(0.3)))(c.mounts)  # noqa: E731
        old = raycast._SEARCH
        raycast._SEARCH = search
        try:
            return [jax.jit(jax.vmap(rig if isinstance(c, R.Rig) else one, (None, None, 0)))(sc, c, poses)
                    for c in PRISM_CAMS]
        finally:
            raycast._SEARCH = old

    per_ray, columns = batched("rays"), batched("columns")
    n_rays = n_same = 0
    for cam, a, b in zip(PRISM_CAMS, per_ray, columns):
        same = np.asarray(a.object_id) == np.asarray(b.object_id)
        n_rays, n_same = n_rays + same.size, n_same + same.sum()
        np.testing.assert_allclose(np.asarray(b.depth)[same], np.asarray(a.depth)[same], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(np.asarray(b.intensity)[same], np.asarray(a.intensity)[same], atol=2e-4)
        if isinstance(cam, R.Rig):  # batched == looped (the default search: columns here)
            for i, p in enumerate(poses):
                o = R.render(sc, cam, p, 0.3)
                np.testing.assert_allclose(np.asarray(o.intensity), np.asarray(b.intensity[i]), atol=1e-5)
                np.testing.assert_array_equal(np.asarray(o.object_id), np.asarray(b.object_id[i]))
    assert n_same >= 0.998 * n_rays, (n_same, n_rays)
    # the high camera sees cylinders' tops, the low one the bottoms of the raised ones
    off = sc.capacity.offsets()["cylinders"]
    for ci, end in ((1, 1), (2, 0)):
        cam, out = PRISM_CAMS[ci], columns[ci]
        tau = np.asarray(cam.grid().tan_el).T[None]  # (1, R, C): the image's layout
        z = cam.mount_height + np.asarray(out.depth) / np.sqrt(1 + tau**2) * tau
        k = np.asarray(out.object_id) - off
        cyl = (k >= 0) & (k < 13)
        z_end = np.asarray(sc.cylinders.z)[np.clip(k, 0, 12), end]
        assert np.sum(cyl & (np.abs(z - z_end) < 1e-4)) >= 20


@pytest.mark.parametrize("what, cam", [("intensity", 1)] + [pytest.param(w, c, marks=pytest.mark.slow) for w, c in (
    ("intensity", 0), ("intensity", 2), ("depth", 0), ("depth", 1), ("depth", 2))])
def test_column_search_pose_gradient(what, cam):
    """Per-ray pose derivatives through the column-level search (sides, tops, bottoms)
    against central differences, over the rays whose object stays the same for the
    perturbed poses: within 5 % for >= 98 % of them (measured 99.4-100 %; the rest sit on
    an edge or on a cylinder's texture seam, where u wraps around)."""
    sc = _prism_field()
    cam = PRISM_CAMS[cam]
    p0, eps = jnp.array([0.05, -0.1, 0.4]), 1e-3
    img = jax.jit(lambda p: getattr(R.render(sc, cam, p), what))
    J = np.asarray(jax.jit(jax.jacfwd(img))(p0))
    steps = [s * eps * e for e in jnp.eye(3) for s in (-1.0, 1.0)]
    fd = np.stack([(np.asarray(img(p0 + steps[2 * i + 1])) - np.asarray(img(p0 + steps[2 * i]))) / (2 * eps)
                   for i in range(3)], -1)
    ids = [np.asarray(R.render(sc, cam, p0 + d).object_id) for d in [jnp.zeros(3)] + steps]
    stable = np.all([i == ids[0] for i in ids], axis=0) & (ids[0] >= 0)
    assert stable.sum() > 500
    err, scale = np.linalg.norm(J - fd, axis=-1), np.linalg.norm(fd, axis=-1)
    agree = err <= 0.05 * scale + (1e-3 if what == "depth" else 1e-2)
    assert agree[stable].mean() >= 0.98, agree[stable].mean()
    assert np.all(np.isfinite(J))


@pytest.mark.slow  # 10-20 s: the default run's 10-minute budget
def test_render_under_shard_map():
    """Robots sharded over devices (here a one-device mesh: shard_map checks that both
    branches of the caps' lax.cond vary over the same mesh axes, as on several devices),
    for render and render_depth."""
    from jax.sharding import Mesh, PartitionSpec as P

    sc = _prism_field()
    poses = jnp.array([[0.0, 0.0, 0.0], [0.1, -0.2, 2.0]])
    mesh = Mesh(np.array(jax.devices()[:1]), ("robots",))
    for cam in (PRISM_CAMS[0], PRISM_CAMS[1], R.Ring(n_units=40)):
        f = jax.shard_map(lambda p, c=cam: jax.vmap(lambda q: R.render(sc, c, q).intensity)(p), mesh=mesh,
                          in_specs=P("robots"), out_specs=P("robots"))
        np.testing.assert_allclose(np.asarray(jax.jit(f)(poses)),
                                   np.asarray(jax.vmap(lambda q, c=cam: R.render(sc, c, q).intensity)(poses)),
                                   atol=1e-5)
        # render_depth's branch around the whole hit computation, too
        fd = jax.shard_map(lambda p, c=cam: jax.vmap(lambda q: R.render_depth(sc, c, q).depth)(p), mesh=mesh,
                           in_specs=P("robots"), out_specs=P("robots"))
        np.testing.assert_allclose(np.asarray(jax.jit(fd)(poses)),
                                   np.asarray(jax.vmap(lambda q, c=cam: R.render_depth(sc, c, q).depth)(poses)),
                                   rtol=1e-5)  # separate programs: float32 rounding


CAMERA_PARAMETERS = {
    "Ring.height": (lambda v: R.Ring(height=v), 0.15, 1e-3),  # its image varies at millimetres
    "Ring.acceptance": (lambda v: R.Ring(acceptance=v), 0.03, 1e-2),
    "Ring.elevation_band": (lambda v: R.Ring(elevation_band=v), 0.02, 1e-2),
    "Pinhole.mount_height": (lambda v: R.Pinhole(width=16, height=12, mount_height=v), 0.15, 1e-2),
    "Pinhole.fov": (lambda v: R.Pinhole(width=16, height=12, fov=v), 1.0, 1e-2),
    "ring_pair.separation": (lambda v: R.ring_pair(v, R.Ring()), 0.04, 1e-2),
    "paraxial_pair.baseline": (lambda v: R.paraxial_pair(v, R.Pinhole(width=16, height=12)), 0.02, 1e-2),
}


# the two that failed run by default (each parameter compiles three renders); the rest under -m slow
_FAST_CAMERA = {"Ring.height", "Pinhole.mount_height"}


@pytest.mark.parametrize("name", [n if n in _FAST_CAMERA else pytest.param(n, marks=pytest.mark.slow)
                                  for n in sorted(CAMERA_PARAMETERS)])
def test_every_camera_parameter_works_traced_batched_and_under_grad(name):
    """Measured before the fix: a traced ``Ring(height=h)`` or ``Pinhole(mount_height=h)``
    raised TracerArrayConversionError in its finite-value check."""
    make, v, step = CAMERA_PARAMETERS[name]
    # a lean capacity: unused primitive kinds cost compile time, not coverage
    scene = R.worlds.corridor(capacity=R.Capacity.only(walls=2, planes=1))
    pose = jnp.array([1.0, 0.0, 0.0])

    def f(x):
        return jnp.sum(jnp.sin(3 * R.render(scene, make(x), pose).intensity))

    assert float(jax.jit(f)(v)) == pytest.approx(float(f(v)), rel=1e-5)
    batched = jax.vmap(f)(jnp.array([v, 1.1 * v]))
    assert batched.shape == (2,) and float(batched[0]) == pytest.approx(float(f(v)), rel=1e-5)
    h = step * v
    fd = (float(f(v + h)) - float(f(v - h))) / (2 * h)
    assert float(jax.grad(f)(v)) == pytest.approx(fd, rel=0.15, abs=2e-2)


def _cap_scene(kind, z):
    b = R.SceneBuilder(R.Capacity(walls=1, boxes=1, cylinders=1, planes=1, spheres=0, quads=0, textures=4))
    t = tx.noise(0.05, seed=1)
    if kind == "box":
        b.add_box((0.0, 0.0), (0.3, 0.3), z=z, texture=t)
    elif kind == "cylinder":
        b.add_cylinder((0.0, 0.0), 0.3, z=z, texture=t)
    else:
        b.add_plane(z, texture=t)
    return b.build()


@pytest.mark.parametrize("kind", ["box", "cylinder"])
@pytest.mark.parametrize("where", ["over", "under"])
def test_caps_seen_from_inside_the_footprint(kind, where):
    """A camera standing over a box or cylinder (inside its footprint, above its top) sees
    the top, one under a floating one its bottom: the rays landing inside the footprint
    report the same depth as a plane at the cap's height. Measured before the fix: they
    saw through (the prism's entry distance had to be positive)."""
    (z, cap, mount, row) = ((0.0, 0.1), 0.1, 0.2, -1) if where == "over" else ((0.5, 0.7), 0.5, 0.4, 0)
    cam = R.Pinhole(width=32, height=24, fov=math.radians(90), mount_height=mount)
    pose = jnp.array([0.0, 0.0, 0.0])
    plane = np.asarray(R.render_depth(_cap_scene("plane", cap), cam, pose).depth)[row]
    for out in (R.render_depth(_cap_scene(kind, z), cam, pose), R.render(_cap_scene(kind, z), cam, pose)):
        np.testing.assert_allclose(np.asarray(out.depth)[row], plane, rtol=1e-4)
