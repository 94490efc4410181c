"""Image-motion algorithms on smooth random textures under known motions."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import diffnav as dn

N = 250


def smooth_ring(seed, sigma=2.5):
    rng = np.random.default_rng(seed)
    return dn.blur_ring(jnp.asarray(rng.random(N), jnp.float32), sigma)


def periodic_image(seed, shape=(48, 64), kmax=0.12, shift=(0.0, 0.0), field=None):
    """Sum of random sinusoids sampled exactly at moved positions (no border artefacts)."""
    rng = np.random.default_rng(seed)
    H, W = shape
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    k = rng.uniform(-kmax, kmax, (24, 2))
    ph = rng.uniform(0, 2 * np.pi, 24)
    ux, uy = shift
    if field is not None:  # forward affine flow u = field(x, y) about the centre: invert it
        A, t = field
        c = np.array([(W - 1) / 2, (H - 1) / 2])
        pts = np.stack([xx - c[0], yy - c[1]], -1) - t
        src = pts @ np.linalg.inv(np.eye(2) + A).T
        xx, yy = src[..., 0] + c[0], src[..., 1] + c[1]
        ux = uy = 0.0
    img = sum(np.cos(2 * np.pi * (k[i, 0] * (xx - ux) + k[i, 1] * (yy - uy)) + ph[i]) for i in range(24))
    return jnp.asarray(0.5 + img / 24, jnp.float32)


# ------------------------------------------------------------------ rings

@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), s=st.floats(-2.0, 2.0))
def test_i2a_ring_iterated_is_accurate_up_to_two_units(seed, s):
    f0 = smooth_ring(seed)
    f = dn.shift_ring(f0, s)
    est = dn.i2a_ring(f0, f, iterations=3, levels=2)
    assert abs(float(est.value) - s) < 0.02
    assert float(est.confidence) > 0


def test_plain_i2a_is_exact_at_the_step_biased_between_and_iteration_removes_it():
    f0 = smooth_ring(3)
    err = lambda s, **kw: abs(float(dn.i2a_ring(f0, dn.shift_ring(f0, s), **kw).value) - s)  # noqa: E731
    assert err(1.0) < 1e-3
    assert err(0.5) > 5 * err(1.0) and err(0.5) > 0.005
    assert err(0.5, iterations=3) < 1e-3
    assert err(1.7) > 0.05  # beyond the step plain I2A collapses...
    assert err(1.7, iterations=3) < 0.02  # ...and iteration recovers it


def test_sector_windows_give_per_sector_estimates():
    f0 = smooth_ring(4)
    f = dn.shift_ring(f0, 0.6)
    w = dn.ring_windows(N, (math.pi / 2, -math.pi / 2), math.radians(60))
    est = dn.i2a_ring(f0, f, window=w, iterations=3)
    assert est.value.shape == (2,)
    np.testing.assert_allclose(est.value, 0.6, atol=0.01)


LATERAL = np.asarray(dn.ring_windows(N, (math.pi / 2, -math.pi / 2), math.radians(30), shape="box"))


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), s=st.floats(-2.0, 2.0), rot=st.floats(-5.0, 5.0))
def test_local_sector_i2a_agrees_with_the_fft_version(seed, s, rot):
    """The Lanczos-interpolated sector I2A recovers shifts (plus a known rotation start)."""
    f0 = smooth_ring(seed, sigma=1.5)
    f = dn.shift_ring(f0, s + rot)
    est = dn.vision.i2a_ring_local(f0, f, window=LATERAL, iterations=4, initial=rot)
    assert est.value.shape == (2,)
    np.testing.assert_allclose(np.asarray(est.value), s + rot, atol=0.02)
    fft = dn.i2a_ring(f0, f, window=LATERAL, iterations=4)
    if abs(s + rot) <= 2:
        np.testing.assert_allclose(np.asarray(est.value), np.asarray(fft.value), atol=0.02)
        np.testing.assert_allclose(np.asarray(est.confidence), np.asarray(fft.confidence), rtol=0.05)


ESTIMATORS = {  # one window's shift with a prior of no motion: the local I2A and the FFT one, coarse to fine
    "local": lambda a, b, floor: dn.vision.i2a_ring_local(a, b, window=LATERAL[0], energy_floor=floor),
    "fft": lambda a, b, floor: dn.i2a_ring(a, b, window=LATERAL[0], iterations=4, energy_floor=floor),
    "fft levels=2": lambda a, b, floor: dn.i2a_ring(a, b, window=LATERAL[0], iterations=4, levels=2,
                                                     energy_floor=floor),
}


@pytest.mark.parametrize("method", ["local", pytest.param("fft", marks=pytest.mark.slow), "fft levels=2"])
def test_sector_i2a_energy_floor_shrinks_faint_texture_only(method):
    """A prior of no motion worth ``energy_floor``: on a textured ring one of 1 % of the
    window's energy changes nothing measurable; on a faint one (amplitude 1e-3, energy
    under a tenth of the floor) the shift shrinks toward 0 and its sensitivity
    to the image (a noise ring added at ``c``) falls with it, where ``num / den`` read the
    noise as motion. Traced and batched floors work."""
    est = ESTIMATORS[method]
    f0 = smooth_ring(11, sigma=1.5)
    f = dn.shift_ring(f0, 1.2)
    e = float(est(f0, f, 0.0).confidence)
    run = jax.jit(lambda a, b, floor: est(a, b, floor).value)
    np.testing.assert_allclose(float(run(f0, f, 0.01 * e)), float(run(f0, f, 0.0)), atol=0.01)
    faint0 = 0.5 + 1e-3 * (f0 - 0.5)
    noise = smooth_ring(12, sigma=1.5) - 0.5
    faint = dn.shift_ring(faint0, 1.2)
    ef = float(est(faint0, faint, 0.0).confidence)
    floor = 10 * ef
    sens = jax.jit(jax.grad(lambda c, fl: run(faint0, faint + c * noise, fl)))
    g0, gf = float(sens(0.0, 0.0)), float(sens(0.0, floor))
    assert abs(float(run(faint0, faint, 0.0)) - 1.2) < 0.05  # noise-free, num / den is right
    assert 0.0 < float(run(faint0, faint, floor)) < 0.7  # shrunk toward 0
    # measured (local): the shift 1.2 -> 0.38 and the sensitivity 712 -> 234, both by the
    # four iterations' 1 - (10 / 11)^4; two levels: 0.48 and 377 (the fine level's four
    # iterations start from the coarse level's estimate, 2 x 0.05)
    assert np.isfinite(gf) and abs(gf) < (0.6 if method == "fft levels=2" else 0.5) * abs(g0)
    floors = jnp.asarray([0.0, floor, 100 * floor])
    batched = np.asarray(jax.vmap(run, (None, None, 0))(faint0, faint, floors))
    assert batched[0] > batched[1] > batched[2] > 0
    with pytest.raises(ValueError, match="energy_floor must be a finite number >= 0"):
        est(f0, f, -1.0)
    with pytest.raises(ValueError, match="energy_floor must be a finite number >= 0"):
        dn.gradient_ring(f0, f, window=LATERAL[0], energy_floor=float("nan"))


def test_local_sector_i2a_gradients_batching_and_bad_input():
    f0 = smooth_ring(11, sigma=1.5)
    g, fd = _rel_fd(jax.jit(lambda s: dn.vision.i2a_ring_local(f0, dn.shift_ring(f0, s), window=LATERAL[0]).value), 0.4, 1e-2)
    assert abs(g - fd) < 0.02 * abs(fd) and abs(g - 1) < 0.05
    g, fd = _rel_fd(jax.jit(lambda st_: dn.vision.i2a_ring_local(f0, dn.shift_ring(f0, 0.7), window=LATERAL[0], step=st_,
                                                               iterations=1).value), 0.8, 1e-2)
    assert np.isfinite(g) and abs(g - fd) < 0.05 * max(abs(fd), 0.05)
    # through the reference ring (its taps' custom derivative) and a traced initial shift
    f1 = dn.shift_ring(f0, 1.1)
    g, fd = _rel_fd(jax.jit(lambda s: dn.vision.i2a_ring_local(dn.shift_ring(f0, s), f1, window=LATERAL[0],
                                                             initial=0.5 * s).value), 0.3, 1e-2)
    assert abs(g - fd) < 0.02 * abs(fd) and abs(g + 1) < 0.05
    f0s = jnp.stack([smooth_ring(s, sigma=1.5) for s in range(3)])
    sh = jnp.array([0.3, -0.9, 1.4])
    fs = jax.vmap(dn.shift_ring)(f0s, sh)
    run = lambda a, b, r: dn.vision.i2a_ring_local(a, b, window=LATERAL, initial=r).value  # noqa: E731
    batched = jax.jit(jax.vmap(run))(f0s, fs, sh - 0.2)
    one = jax.jit(run)  # compiled once for the three (op by op it took most of the test's time)
    looped = np.stack([np.asarray(one(f0s[i], fs[i], sh[i] - 0.2)) for i in range(3)])
    np.testing.assert_allclose(batched, looped, atol=1e-5)
    flat = jnp.full((N,), 0.5)
    est = jax.jit(lambda a: dn.vision.i2a_ring_local(a, a, window=LATERAL))(flat)
    assert np.all(np.abs(np.asarray(est.value)) < 1e-6) and np.all(np.asarray(est.confidence) < 1e-10)
    g = jax.jit(jax.grad(lambda c: jnp.sum(dn.vision.i2a_ring_local(flat, flat + c, window=LATERAL).value)))
    assert np.isfinite(float(g(0.0)))
    with pytest.raises(ValueError, match="contiguous"):
        dn.vision.i2a_ring_local(f0, f0, window=np.asarray(LATERAL[0] + LATERAL[1]))
    with pytest.raises(ValueError, match="concrete window"):
        jax.jit(lambda w: dn.vision.i2a_ring_local(f0, f0, window=w).value)(jnp.asarray(LATERAL))
    with pytest.raises(ValueError, match="max_shift"):
        dn.vision.i2a_ring_local(f0, f0, window=LATERAL, max_shift=-1.0)


@pytest.mark.parametrize("derivative", dn.vision.ring.DERIVATIVES)
def test_local_sector_i2a_derivative_options_match_differences(derivative):
    """Both derivatives of the local I2A, by the motion and by the reference step, in
    reverse and forward mode, against central differences over shifts of -2 to 2 units
    (a closed loop's per-step shifts: 1.1-2.0 units, the median over the ring tasks);
    batched under vmap as one by one."""
    f0 = smooth_ring(11, sigma=1.5)
    est = lambda a, b, **k: dn.vision.i2a_ring_local(a, b, window=LATERAL, derivative=derivative, **k).value  # noqa: E731
    motion = lambda x: jnp.sum(est(f0, dn.shift_ring(f0, x)))  # noqa: E731 (one function: compiled once)
    fwd = jax.jit(lambda x: jax.jvp(motion, (x,), (jnp.ones_like(x),))[1])
    for s in (-2.0, -0.4, 0.9, 1.7):
        g, fd = _rel_fd(motion, jnp.float32(s), 1e-2)
        assert abs(g - fd) < 0.01 * abs(fd), (s, g, fd)
        assert float(fwd(jnp.float32(s))) == pytest.approx(g, rel=1e-5)
    g, fd = _rel_fd(lambda st_: jnp.sum(est(f0, dn.shift_ring(f0, 0.7), step=st_)), 0.8, 1e-2)
    assert abs(g - fd) < 0.05 * max(abs(fd), 0.05), (g, fd)
    sh = jnp.array([0.3, -0.9, 1.4])
    d = jax.jit(jax.vmap(jax.grad(lambda x: jnp.sum(est(f0, dn.shift_ring(f0, x))))))(sh)
    one = jax.jit(jax.grad(lambda x: jnp.sum(est(f0, dn.shift_ring(f0, x)))))
    np.testing.assert_allclose(d, [float(one(x)) for x in sh], rtol=1e-5)
    with pytest.raises(ValueError, match="derivative must be one of exact, linearised"):
        dn.vision.i2a_ring_local(f0, f0, window=LATERAL, derivative="implicit")


def test_linearised_local_i2a_derivative_is_the_exact_one_where_the_iterates_converge():
    """``derivative="linearised"`` (the last iteration's Jacobian for every iteration's):
    the same value, and within 1 % of the exact derivative by the motion and 3 % by the
    reference ring (measured: 1.9 %; by the step both under 1 % of the motion's), on 12 random
    blurred rings and shifts of up to 2 units; under an energy floor on faint texture,
    where the iterates hardly move, bounded as the exact one is. Measured (10 rings a
    shift, the largest error by the motion): 7e-4 at 0.5 units, 5e-3 at 1, 0.029 at 2
    (median 6e-4), 0.21 at 3 (median 0.012): beyond 2-3 units, where I2A with a reference
    step of 1 is far from converged after four iterations, it is not the exact one."""
    def jac(der):
        def f(x, r, q, f0):
            return dn.vision.i2a_ring_local(r, dn.shift_ring(f0, x), window=LATERAL, step=q, derivative=der).value

        return jax.jit(lambda x, r, q, f0: (f(x, r, q, f0), jax.jacfwd(f, argnums=(0, 1, 2))(x, r, q, f0)))

    exact, linearised = jac("exact"), jac("linearised")  # each compiled once
    rng = np.random.default_rng(5)
    ratios = []
    for i in range(12):
        f0 = smooth_ring(100 + i, sigma=float(rng.uniform(1.0, 2.5)))
        args = (jnp.float32(rng.uniform(-2, 2)), f0, jnp.float32(rng.uniform(0.5, 1.5)), f0)
        (ve, (dxe, dre, dqe)), (vl, (dxl, drl, dql)) = exact(*args), linearised(*args)
        np.testing.assert_allclose(vl, ve, atol=1e-5)
        np.testing.assert_allclose(dxl, dxe, rtol=1e-2)
        ratios.append(float(np.abs(drl - dre).max() / np.abs(dre).max()))
        assert ratios[-1] < 3e-2, (i, ratios)
        # by the step both are a few 1e-3 of the motion's, the exact one from the early
        # iterations' bias, which the last iteration's Jacobian does not see (one ring:
        # -7e-4 against -2.5e-3): small, not the same
        assert max(np.abs(dql).max(), np.abs(dqe).max()) < 1e-2 * np.abs(dxe).max(), i
    faint = 0.5 + 1e-3 * (smooth_ring(3, sigma=1.5) - 0.5)
    d = {der: float(jax.jit(jax.grad(lambda x: jnp.sum(dn.vision.i2a_ring_local(
        faint, dn.shift_ring(faint, x), window=LATERAL, energy_floor=1e-2, derivative=der).value)))(0.5))
        for der in dn.vision.ring.DERIVATIVES}
    assert all(np.isfinite(v) and abs(v) < 0.1 for v in d.values()), d


def test_a_warm_guess_converges_and_makes_the_linearised_derivative_hold_at_large_shifts():
    """``guess`` (a warm start): started 0.3 units from shifts of 3-4 units, where four
    iterations from 0 have not converged (the linearised derivative 0.46-3.4 off there),
    the estimate is the motion within 2e-3 units and the linearised derivative by the
    motion within 1 % of the exact one (measured: 9e-4); the guess moves no integer
    choice (the estimate is continuous across a guess of 0.5 units); a guess of the wrong
    shape is refused."""
    def jac(der):
        def f(x, g, f0):
            return dn.vision.i2a_ring_local(f0, dn.shift_ring(f0, x), window=LATERAL, max_shift=6.0, guess=g,
                                            derivative=der).value

        return jax.jit(lambda x, g, f0: (f(x, g, f0), jax.jacfwd(f)(x, g, f0)))

    exact, linearised = jac("exact"), jac("linearised")
    for i, s in enumerate((3.0, -3.5, 4.0)):
        f0 = smooth_ring(40 + i, sigma=1.5)
        args = (jnp.float32(s), jnp.float32(s + 0.3), f0)
        (ve, de), (vl, dl) = exact(*args), linearised(*args)
        np.testing.assert_allclose(ve, s, atol=2e-3)
        np.testing.assert_allclose(vl, ve, atol=1e-5)
        np.testing.assert_allclose(dl, de, rtol=1e-2)
    f0 = smooth_ring(44, sigma=1.5)
    v = [float(exact(jnp.float32(0.8), jnp.float32(g), f0)[0][0]) for g in (0.499, 0.501)]
    assert abs(v[0] - v[1]) < 1e-4, v
    with pytest.raises(ValueError, match="guess"):
        dn.vision.i2a_ring_local(f0, f0, window=LATERAL, guess=jnp.zeros(3))


def test_lanczos_taps_match_the_kernel_and_have_finite_gradients():
    taps = np.arange(-9, 10)
    s = np.array([[0.0], [0.37], [-2.5], [1e-4]], np.float32)
    x = taps[None, :] - s.astype(np.float64)
    a = dn.vision.LANCZOS_RADIUS
    ref = np.where(np.abs(x) < a, np.sinc(x) * np.sinc(x / a), 0.0)
    np.testing.assert_allclose(np.asarray(dn.vision._kernels._lanczos_taps(taps, jnp.asarray(s))), ref, atol=2e-6)
    g = jax.grad(lambda v: jnp.sum(dn.vision._kernels._lanczos_taps(taps, v.reshape(1, 1)) * jnp.arange(19.0)[None, :]))
    assert all(np.isfinite(float(g(jnp.float32(v)))) for v in (0.0, 1.0, 0.5, -3.0))


def test_blur_ring_is_the_circular_gaussian_and_differentiable_in_sigma():
    f = jnp.asarray(np.random.default_rng(0).random((2, N)), jnp.float32)
    k = np.asarray(dn.gaussian_kernel(1.5, 6))
    ref = sum(k[i + 6] * np.roll(np.asarray(f), i, -1) for i in range(-6, 7))
    np.testing.assert_allclose(np.asarray(dn.blur_ring(f, 1.5, radius=6)), ref, atol=1e-6)
    g, fd = _rel_fd(lambda sg: dn.blur_ring(f[0], sg, radius=6)[7], 1.5, 1e-2)
    assert abs(g - fd) < 0.02 * max(abs(fd), 1e-3)


def test_gradient_ring_small_shifts():
    f0 = smooth_ring(5, sigma=4.0)
    for s in (0.1, -0.2, 0.3):
        assert abs(float(dn.gradient_ring(f0, dn.shift_ring(f0, s)).value) - s) < 0.02


# ------------------------------------------------------------------ 2-D

@pytest.mark.parametrize("motion", [(0.4, -0.3), (1.0, 0.5), (3.0, -2.0)])
def test_i2a_translation_2d(motion):
    f0, f = periodic_image(1), periodic_image(1, shift=motion)
    est = dn.i2a(f0, f, iterations=4, levels=2)
    np.testing.assert_allclose(est.value, motion, atol=0.02)


_I2A_T = {s: jax.jit(lambda a, b, s=s: dn.i2a_translation(a, b, iterations=3, stride=s)) for s in (1, 3)}


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10_000), tx=st.floats(-1.8, 1.8), ty=st.floats(-1.8, 1.8), stride=st.sampled_from([1, 3]))
def test_i2a_translation_is_accurate_to_a_hundredth_of_a_pixel(seed, tx, ty, stride):
    """Separable-Lanczos Gauss-Newton refinement: exact periodic motions of smooth textures."""
    f0 = periodic_image(seed, shape=(64, 80))
    f = periodic_image(seed, shape=(64, 80), shift=(tx, ty))
    est = _I2A_T[stride](f0, f)
    np.testing.assert_allclose(np.asarray(est.value), [tx, ty], atol=0.01)
    assert float(est.confidence) > 0


def test_i2a_translation_refinement_removes_plain_i2a_bias_and_handles_hard_input():
    f0 = periodic_image(5, shape=(64, 80))
    f = periodic_image(5, shape=(64, 80), shift=(0.5, -0.3))
    e1 = np.abs(np.asarray(jax.jit(lambda a, b: dn.i2a_translation(a, b, iterations=1).value)(f0, f)) - [0.5, -0.3]).max()
    e2 = np.abs(np.asarray(jax.jit(lambda a, b: dn.i2a_translation(a, b, iterations=2).value)(f0, f)) - [0.5, -0.3]).max()
    assert e1 > 0.005 and e2 < e1 / 5
    flat = jnp.full((40, 40), 0.3)
    est = dn.i2a_translation(flat, flat)
    assert np.all(np.asarray(est.value) == 0) and float(est.confidence) < 1e-12  # round-off of the interpolation
    g = jax.jit(jax.grad(lambda c: jnp.sum(dn.i2a_translation(flat, flat + c).value)))(0.0)
    assert np.isfinite(float(g))
    for kw, match in ((dict(max_shift=0.0), "max_shift"), (dict(stride=0), "stride"), (dict(radius=0), "radius"),
                      (dict(window=jnp.ones((3, 3))), "window must have")):
        with pytest.raises(ValueError, match=match):
            dn.i2a_translation(f0, f, **kw)
    with pytest.raises(ValueError, match="too small"):
        dn.i2a_translation(jnp.zeros((12, 12)), jnp.zeros((12, 12)))


def test_i2a_translation_gradient_and_batching():
    f0 = periodic_image(6, shape=(48, 64))
    f1 = periodic_image(6, shape=(48, 64), shift=(0.6, 0.2))
    g, fd = _rel_fd(jax.jit(lambda m: dn.i2a_translation(f0, f0 + m * (f1 - f0)).value[0]), 0.5, 1e-2)
    assert abs(g - fd) < 0.03 * abs(fd)
    a = jnp.stack([periodic_image(s, shape=(48, 64)) for s in range(3)])
    b = jnp.stack([periodic_image(s, shape=(48, 64), shift=(0.3 * s, -0.2)) for s in range(3)])
    batched = jax.jit(jax.vmap(lambda x, y: dn.i2a_translation(x, y, stride=2).value))(a, b)
    looped = np.stack([np.asarray(dn.i2a_translation(a[i], b[i], stride=2).value) for i in range(3)])
    np.testing.assert_allclose(batched, looped, atol=1e-5)


def test_i2a_three_parameter_deformation():
    A = np.array([[0.03, -0.02], [0.0, 0.0]])  # du/dx = 0.03, du/dy = -0.02
    t = np.array([1.2, 0.0])
    f0, f = periodic_image(2), periodic_image(2, field=(A, t))
    est = dn.i2a(f0, f, deformations=("tx", "compression", "shear"), iterations=4)
    np.testing.assert_allclose(est.value[0], 1.2, atol=0.02)
    np.testing.assert_allclose(est.value[1:], [0.03, -0.02], atol=1e-3)


def test_flow_field_follows_an_affine_field():
    A = np.array([[0.03, 0.0], [0.0, 0.0]])
    f0, f = periodic_image(3), periodic_image(3, field=(A, np.array([1.0, 0.0])))
    est = dn.flow_field(f0, f, patch=16, iterations=3, deformations=("tx", "compression"))
    cx, _ = dn.vision.patch_centers(48, 64, 16)
    want = 1.0 + 0.03 * (cx - 31.5)
    np.testing.assert_allclose(est.value[..., 0], np.broadcast_to(want, est.value.shape[:2]), atol=0.05)


@pytest.mark.parametrize("levels", [1, 2])
def test_flow_field_patches_stay_in_their_trust_region(levels):
    """Next to an occlusion edge (two textures moving apart) and a textureless strip, every
    patch stays within the trust region's bound and well-posed patches keep their motion.
    (These patches stay inside the bound even without the trust region; the rendered field
    below is the case that needs it.)"""
    iterations = 3
    a, b = periodic_image(5), periodic_image(6)
    f0 = np.concatenate([a[:, :32], b[:, 32:]], 1)
    f = np.concatenate([np.roll(a, 1, 1)[:, :32], np.roll(b, -1, 1)[:, 32:]], 1)  # +1 / -1 px
    f0[:, 24:28] = f[:, 24:28] = 0.5
    est = dn.flow_field(f0, f, patch=8, iterations=iterations, levels=levels)
    v = np.asarray(est.value)
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(np.asarray(est.confidence)))
    assert np.abs(v).max() <= 2 * iterations * (2**levels - 1) + 1e-4
    left, right = v[1:-1, :2, 0], v[1:-1, -2:, 0]  # interior patches away from the edge
    np.testing.assert_allclose(left, 1.0, atol=0.1)
    np.testing.assert_allclose(right, -1.0, atol=0.1)


@pytest.mark.parametrize("shift", [12, 16])
def test_flow_field_carries_large_motions_down_its_pyramid(shift):
    """A noise image moved 12 or 16 px: four levels recover it on 8 px patches. On coarse
    levels the window keeps the finest level's width (it was a 2**level-th of it: 2 x 2 px
    on the coarsest, where 90 / 69 % of the patches came within 0.1 px)."""
    rng = np.random.default_rng(0)
    big = np.asarray(dn.blur_image(jnp.asarray(rng.random((96, 160)), jnp.float32), 1.2))
    f0, f = big[:, 16:144], big[:, 16 - shift:144 - shift]  # the pattern moved right
    u = np.asarray(dn.flow_field(f0, f, patch=8, deformations=("tx",), iterations=3, levels=4).value[..., 0])
    inner = u[1:-1, 2:-2]  # away from the borders the shift brings in new pixels
    assert np.mean(np.abs(inner - shift) < 0.1) >= 0.98


@pytest.mark.parametrize("method", ["flow_translation", "flow_field"])
@pytest.mark.parametrize("shift", [9, 14])
def test_dense_flow_carries_a_photographs_large_shift(method, shift):
    """Issue 15's controlled case: a quarter-size photograph (scikit-image's motorcycle,
    125 x 185) moved by whole pixels; 8 px patches, 4 levels (3 had read 2.9 px for 9 px
    and 1.6 px for 14)."""
    pytest.importorskip("skimage")
    from diffnav.bench.stereo import _pair

    img = _pair(4)[0].astype(np.float32) / 255
    f0, f = img[:, 24:176], img[:, 24 - shift:176 - shift]  # the pattern moved right
    kw = dict(deformations=("tx",), iterations=3) if method == "flow_field" else dict(iterations=2)
    u = np.asarray(getattr(dn, method)(f0, f, patch=8, levels=4, **kw).value[..., 0])[1:-1, 3:-3]
    assert np.median(np.abs(u - shift)) < 0.01
    assert np.mean(np.abs(u - shift) < 0.5) >= 0.97  # a few patches by the left edge, where new content enters


def test_flow_translation_takes_any_patch_grid_on_coarse_levels():
    """Patches and strides need not divide by 2**(levels-1) (6 px patches, 4 px apart, four
    levels: windows at uneven places on coarse levels); a 9 px shift is still found."""
    rng = np.random.default_rng(1)
    big = np.asarray(dn.blur_image(jnp.asarray(rng.random((80, 130)), jnp.float32), 1.2))
    u = np.asarray(dn.flow_translation(big[:, 15:115], big[:, 6:106], patch=6, stride=4, levels=4).value)
    inner = u[2:-2, 3:-2, 0]
    np.testing.assert_allclose(np.median(inner), 9.0, atol=0.05)
    assert np.mean(np.abs(inner - 9.0) < 0.2) > 0.95
    with pytest.raises(ValueError, match="levels=5 is too many"):
        dn.flow_translation(big[:64, :64], big[:64, :64], levels=5)


@pytest.mark.slow  # 10-20 s: the default run's 10-minute budget
def test_flow_field_is_bounded_on_a_rendered_obstacle_field():
    """A rendered peering pair (true motion <= 1.2 px) where, without the trust region, a
    patch on an occlusion edge ran off to 32 px (at 320x240: 5528 px)."""
    import rendering as R

    cam = R.Pinhole(width=96, height=72, fov=math.radians(70))
    scene = R.worlds.obstacle_field(12, seed=4, extent=(0.4, 3.0, -1.2, 1.2), clear=((0.0, 0.0, 0.35),),
                                    floor=R.textures.noise(0.03, seed=99))
    f0 = R.render(scene, cam, jnp.array([0.0, 0.0, 0.0])).intensity
    f1 = R.render(scene, cam, jnp.array([0.0, 0.004, 0.0])).intensity
    v = np.asarray(dn.flow_field(f0, f1, patch=8, iterations=3, levels=2).value)
    assert np.all(np.isfinite(v)) and np.abs(v).max() <= 2 * 3 * (2**2 - 1) + 1e-4
    assert np.median(np.abs(v[..., 1])) < 0.2


@pytest.mark.parametrize("levels", [1, 2])
def test_flow_translation_follows_a_smooth_field(levels):
    """Per-patch translations of an expansion field (0 at the centre, ~1.6 px at the edges)."""
    A = ((0.05, 0.0), (0.0, 0.05))
    f0 = periodic_image(3, shape=(64, 64), kmax=0.1)
    f = periodic_image(3, shape=(64, 64), kmax=0.1, field=(np.array(A), np.zeros(2)))
    est = dn.flow_translation(f0, f, patch=8, levels=levels, iterations=2)
    cx, cy = dn.vision.patch_centers(64, 64, 8)
    tu = (cx[None, :] - 31.5) * 0.05 + 0 * cy[:, None]
    tv = (cy[:, None] - 31.5) * 0.05 + 0 * cx[None, :]
    v = np.asarray(est.value)
    inner = (slice(1, -1), slice(1, -1))  # border patches lose their outer references
    assert np.median(np.abs(v[..., 0] - tu)[inner]) < 0.1 and np.median(np.abs(v[..., 1] - tv)[inner]) < 0.1
    assert np.all(np.isfinite(v))


def _flow_translation_reference(f0, f, patch, stride, iterations):
    """flow_translation (levels=1, no median) written patch by patch in NumPy (float64)."""
    f0, f = np.asarray(f0, np.float64), np.asarray(f, np.float64)
    H, W = f0.shape
    oy, ox = dn.vision.patch_origins(H, W, patch, stride)
    out = np.zeros((len(oy), len(ox), 2))
    # with more iterations to come, the first one uses every other row and column (odd
    # pixels) when the patch grid is even
    sub = iterations > 1 and patch % 2 == 0 and (oy % 2 == 0).all() and (ox % 2 == 0).all()
    for a, y0 in enumerate(oy):
        for b, x0 in enumerate(ox):
            p = np.zeros(2)
            for it in range(iterations):
                k = np.round(p).astype(int)
                A, rhs = np.zeros((2, 2)), np.zeros(2)
                for y in range(y0, y0 + patch):
                    for x in range(x0, x0 + patch):
                        if it == 0 and sub and (y % 2 == 0 or x % 2 == 0):
                            continue
                        ys, xs = y - k[1], x - k[0]  # the reference pixel and its 4 neighbours
                        if not (1 <= ys < H - 1 and 1 <= xs < W - 1):
                            continue
                        # a window row whose run of pixels would start before the image's first
                        # pixel or end after its last is dropped (the corners; documented)
                        runs = [r * W + x0 - k[0] - 1 for r in (ys - 1, ys, ys + 1)]
                        if not all(0 <= r0 and r0 + patch + 2 <= H * W for r0 in runs):
                            continue
                        d = np.array([f0[ys, xs - 1] - f0[ys, xs + 1], f0[ys - 1, xs] - f0[ys + 1, xs]])
                        A += np.outer(d, d)
                        rhs += 2 * d * (f[y, x] - f0[ys, xs])
                lam = 1e-6 * np.trace(A) / 2 + 1e-20
                delta = np.linalg.solve(A + lam * np.eye(2), rhs) if np.trace(A) > 0 else np.zeros(2)
                p = k + np.clip(delta, -1.5, 1.5)
            out[a, b] = p
    return out


# the odd shape with overlapping patches in the default run; the others behind -m slow
# (each shape compiles its own programs: about 6 s each)
@pytest.mark.parametrize("shape, patch, stride", [pytest.param((48, 64), 8, 8, marks=pytest.mark.slow), ((45, 61), 8, 4),
                                                  pytest.param((40, 40), 6, 5, marks=pytest.mark.slow)])
def test_flow_translation_matches_a_patch_by_patch_reference(shape, patch, stride):
    """The fast paths (whole-image first iteration, row-run gathers, separable weights) are
    the plain per-patch algorithm, border patches and motions beyond a pixel included."""
    A = ((0.06, 0.02), (-0.03, 0.05))
    f0 = periodic_image(5, shape=shape, kmax=0.1)
    f = periodic_image(5, shape=shape, kmax=0.1, field=(np.array(A), np.array([0.8, -0.6])))
    est = dn.flow_translation(f0, f, patch=patch, stride=stride, iterations=3, post=None)
    ref = _flow_translation_reference(f0, f, patch, stride, 3)
    assert np.abs(ref).max() > 1.5  # some patches needed integer realignment
    np.testing.assert_allclose(np.asarray(est.value), ref, atol=2e-3)


def test_median3x3_matches_numpy_and_is_differentiable():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(5, 7, 2)).astype(np.float32)
    xp = np.pad(x, ((1, 1), (1, 1), (0, 0)), mode="edge")
    want = np.median(np.stack([xp[i:i + 5, j:j + 7] for i in range(3) for j in range(3)]), axis=0)
    np.testing.assert_allclose(np.asarray(dn.median3x3(x)), want, rtol=1e-6)
    wts = jnp.arange(70.0).reshape(5, 7, 2)
    loss = lambda v: jnp.sum(dn.median3x3(v) * wts)  # noqa: E731
    g = jax.grad(loss)(jnp.asarray(x))
    assert np.all(np.isfinite(np.asarray(g))) and float(jnp.sum(jnp.abs(g))) > 0
    d = jnp.asarray(rng.normal(size=x.shape), jnp.float32)  # piecewise linear: exact away from ties
    fd = (float(loss(jnp.asarray(x) + 1e-3 * d)) - float(loss(jnp.asarray(x) - 1e-3 * d))) / 2e-3
    assert abs(float(jnp.sum(g * d)) - fd) < 1e-2 * abs(fd) + 1e-3
    batched = jax.vmap(dn.median3x3)(jnp.stack([x, -x]))
    np.testing.assert_allclose(np.asarray(batched[1]), np.asarray(dn.median3x3(-x)), rtol=1e-6)
    with pytest.raises(ValueError, match="field"):
        dn.median3x3(jnp.zeros(4))


def test_median_removes_an_isolated_outlier_patch():
    f0 = periodic_image(2, shape=(48, 64), kmax=0.1)
    f = periodic_image(2, shape=(48, 64), kmax=0.1, shift=(0.6, 0.2))
    f = f.at[16:24, 24:32].set(0.5)  # one patch goes blank: its estimate is garbage
    raw = np.asarray(dn.flow_translation(f0, f, post=None).value)
    med = np.asarray(dn.flow_translation(f0, f).value)
    assert np.hypot(*(raw[2, 3] - (0.6, 0.2))) > 0.2
    assert np.hypot(*(med[2, 3] - (0.6, 0.2))) < 0.05


@pytest.mark.slow  # 10-12 s: the default run's 10-minute budget (a fresh clone: 9 m 21 s)
def test_flow_translation_hard_input_gradient_and_batching():
    flat = jnp.full((32, 32), 0.4)
    est = dn.flow_translation(flat, flat)
    assert np.all(np.asarray(est.value) == 0) and np.all(np.asarray(est.confidence) == 0)
    assert np.isfinite(float(jax.jit(jax.grad(lambda c: jnp.sum(dn.flow_translation(flat, flat + c).value)))(0.0)))
    # patches need not divide by 2**(levels-1) (e16822e); a coarsest level under 8 px is refused
    assert dn.flow_translation(flat, flat, patch=6, levels=3).value.shape[-1] == 2
    with pytest.raises(ValueError, match="levels=4 is too many"):
        dn.flow_translation(flat, flat, patch=6, levels=4)
    with pytest.raises(ValueError, match="patch"):
        dn.flow_translation(flat, flat, patch=64)
    with pytest.raises(TypeError, match="post"):
        dn.flow_translation(flat, flat, post="median")
    a = jnp.stack([periodic_image(s, shape=(32, 32)) for s in range(2)])
    b = jnp.stack([periodic_image(s, shape=(32, 32), shift=(0.4, -0.3)) for s in range(2)])
    batched = jax.jit(jax.vmap(lambda x, y: dn.flow_translation(x, y).value))(a, b)
    for i in range(2):
        np.testing.assert_allclose(batched[i], dn.flow_translation(a[i], b[i]).value, atol=1e-5)
    g, fd = _rel_fd(jax.jit(lambda m: dn.flow_translation(a[0], a[0] + m * (b[0] - a[0])).value[1, 1, 0]), 0.5, 0.05)
    assert abs(g - fd) < 0.05 * abs(fd) + 1e-3


def test_gradient_flow_global_and_local():
    f0, f = periodic_image(4, kmax=0.08), periodic_image(4, kmax=0.08, shift=(0.3, -0.2))
    np.testing.assert_allclose(dn.gradient_flow(f0, f).value, (0.3, -0.2), atol=0.02)
    loc = dn.gradient_flow(f0, f, local=True)
    assert loc.value.ndim == 3 and loc.value.shape[-1] == 2
    np.testing.assert_allclose(np.median(np.asarray(loc.value), axis=(0, 1)), (0.3, -0.2), atol=0.03)


# ------------------------------------------------------------------ hard input

def test_textureless_and_motionless_views_are_finite_with_zero_confidence():
    flat = jnp.full((N,), 0.5)
    est = dn.i2a_ring(flat, flat)
    assert float(est.value) == 0 and float(est.confidence) < 1e-12  # FFT round-off
    g = jax.jit(jax.grad(lambda s: dn.i2a_ring(flat, flat + s).value))(0.0)  # jitted: op by op compiles more
    assert np.isfinite(float(g))
    img = jnp.full((24, 32), 0.3)
    for fn in (lambda a, b: dn.i2a(a, b, deformations=("tx", "compression", "shear")).value,
               lambda a, b: dn.gradient_flow(a, b).value,
               lambda a, b: dn.flow_field(a, b, patch=8).value):
        v = jax.jit(fn)(img, img)
        assert np.all(np.isfinite(np.asarray(v))) and np.allclose(np.asarray(v), 0)
        g = jax.jit(jax.grad(lambda c, fn=fn: jnp.sum(fn(img, img + c))))(0.0)
        assert np.isfinite(float(g))
    e = dn.egomotion.egomotion(flat, flat, flat, separation=0.05)
    assert float(e.distance) == 0 and float(e.confidence) == 0


@pytest.mark.parametrize("call, match", [
    (lambda: dn.i2a_ring(jnp.zeros(10), jnp.zeros(11)), "same shape"),
    (lambda: dn.i2a_ring(jnp.zeros(10, jnp.int32), jnp.zeros(10, jnp.int32)), "floating-point"),
    (lambda: dn.i2a_ring(jnp.zeros((3, 10)), jnp.zeros((3, 10))), "dimensions"),
    (lambda: dn.i2a_ring(jnp.zeros(10), jnp.zeros(10), step=0.0), "step must be a finite number > 0"),
    (lambda: dn.i2a_ring(jnp.zeros(10), jnp.zeros(10), step=-1.0), "step must be"),
    (lambda: dn.i2a(jnp.zeros((8, 8)), jnp.zeros((8, 8)), deformations=("twist",)), "unknown deformation"),
    (lambda: dn.flow_field(jnp.zeros((8, 8)), jnp.zeros((8, 8)), patch=16), "patch"),
    (lambda: dn.i2a(jnp.zeros((8, 8)), jnp.zeros((8, 8)), window=jnp.ones((4, 4))), "window must have"),
    (lambda: dn.ring_windows(10, (0.0,), -1.0), "width must be"),
    (lambda: dn.i2a_ring(jnp.zeros(10), jnp.zeros(10), iterations=0), "iterations must be"),
])
def test_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()


# ------------------------------------------------------------------ gradients and batching

def _rel_fd(f, x, eps):
    # jitted: run op by op, a gradient through I2A's iterations dispatches thousands of
    # small programs (test_gradients_match_finite_differences: 13.5 s -> 5.2 s)
    g = float(jax.jit(jax.grad(f))(x))
    f = jax.jit(f)
    fd = (f(x + eps) - f(x - eps)) / (2 * eps)
    return g, float(fd)


def test_gradients_match_finite_differences():
    f0 = smooth_ring(7)
    g, fd = _rel_fd(lambda s: dn.i2a_ring(f0, dn.shift_ring(f0, s), iterations=2).value, 0.4, 1e-2)
    assert abs(g - fd) < 0.02 * abs(fd) and abs(g - 1) < 0.05
    g, fd = _rel_fd(lambda sig: dn.i2a_ring(dn.blur_ring(f0, sig, radius=8), dn.blur_ring(dn.shift_ring(f0, 0.7), sig, radius=8)).value, 1.5, 1e-2)
    assert abs(g - fd) < 0.02 * max(abs(fd), 1e-2)
    img0 = periodic_image(8)
    g, fd = _rel_fd(lambda m: dn.i2a(img0, periodic_image(8, shift=(0.5, 0.0)) + m * img0, iterations=2).value[0], 0.0, 1e-2)
    assert abs(g - fd) < 0.05 * max(abs(fd), 0.1)


def test_batched_matches_looped():
    f0s = jnp.stack([smooth_ring(s) for s in range(4)])
    shifts = jnp.array([0.3, -0.7, 1.2, 0.0])
    fs = jax.vmap(dn.shift_ring)(f0s, shifts)
    batched = jax.jit(jax.vmap(lambda a, b: dn.i2a_ring(a, b, iterations=3).value))(f0s, fs)
    looped = [float(dn.i2a_ring(f0s[i], fs[i], iterations=3).value) for i in range(4)]
    np.testing.assert_allclose(batched, looped, atol=1e-5)
    imgs0 = jnp.stack([periodic_image(s) for s in range(3)])
    imgs = jnp.stack([periodic_image(s, shift=(0.5 * s, 0.2)) for s in range(3)])
    b2 = jax.jit(jax.vmap(lambda a, b: dn.i2a(a, b, iterations=3).value))(imgs0, imgs)
    l2 = np.stack([np.asarray(dn.i2a(imgs0[i], imgs[i], iterations=3).value) for i in range(3)])
    np.testing.assert_allclose(b2, l2, atol=1e-4)


def test_i2a_traces_once():
    n = []

    @jax.jit
    def f(a, b):
        n.append(1)
        return dn.i2a_ring(a, b, iterations=2).value

    f0 = smooth_ring(9)
    for s in (0.1, 0.2, 0.3):
        f(f0, dn.shift_ring(f0, s)).block_until_ready()
    assert len(n) == 1


def test_flow_field_and_gradient_flow_batched_and_differentiable():
    f0s = jnp.stack([periodic_image(s, kmax=0.08) for s in range(2)])
    fs = jnp.stack([periodic_image(s, kmax=0.08, shift=(0.3 * (s + 1), 0.1)) for s in range(2)])
    ff = jax.jit(jax.vmap(lambda a, b: dn.flow_field(a, b, patch=16, iterations=2).value))(f0s, fs)
    for i in range(2):
        np.testing.assert_allclose(ff[i], dn.flow_field(f0s[i], fs[i], patch=16, iterations=2).value, atol=1e-4)
    gf = jax.jit(jax.vmap(lambda a, b: dn.gradient_flow(a, b).value))(f0s, fs)
    for i in range(2):
        np.testing.assert_allclose(gf[i], dn.gradient_flow(f0s[i], fs[i]).value, atol=1e-5)
    # d u / d (mix towards the moved image) ~ the motion itself
    mix = lambda m: dn.gradient_flow(f0s[0], f0s[0] + m * (fs[0] - f0s[0])).value[0]  # noqa: E731
    g, fd = _rel_fd(mix, 0.5, 0.05)
    assert abs(g - fd) < 0.05 * abs(fd)


def test_flow_field_median_filters_coarse_levels():
    """Fine noise (blur sigma 0.9 px) moved 9 / 15 px, 8 px patches, 4 levels: coarse
    levels, where the texture is blurred away, send some patches astray; with each coarse
    field median-filtered before it is carried down (``coarse_median``, the default) they
    start from their neighbours' motion. Measured over 8 images: patches off by over
    0.5 px 3.8 / 4.9 / 11.8 % without at 9 / 12 / 15 px, 1.8 / 1.3 / 6.8 % with."""
    import cv2

    # compiled once a setting (op by op, the 16 calls took 32 s on a clean checkout)
    field = jax.jit(lambda a, b, cm: dn.flow_field(a, b, patch=8, deformations=("tx",), iterations=3, levels=4,
                                                    coarse_median=cm), static_argnums=2)
    bad = {False: [], True: []}
    for shift in (9, 15):
        for seed in range(4):
            big = cv2.GaussianBlur(np.random.default_rng(seed).random((136, 188)).astype(np.float32), (0, 0), 0.875)
            a, b = jnp.asarray(big[20:-20, 20:148]), jnp.asarray(big[20:-20, 20 + shift:148 + shift])
            for cm in (False, True):
                e = field(a, b, cm)
                bad[cm].append(float(np.mean(np.abs(np.asarray(e.value[..., 0]) + shift) > 0.5)))
    assert np.mean(bad[True][:4]) < 0.03 and np.mean(bad[True]) < 0.6 * np.mean(bad[False]), bad
    with pytest.raises(ValueError, match="coarse_median must be a bool"):
        dn.flow_field(a, b, coarse_median=1)


def test_flow_field_starts_from_an_initial_field():
    """``initial``: a field in the finest level's units that the interpolation starts
    from. Fine noise moved 9 px: one level from zero cannot reach it (each iteration
    moves at most two reference steps), one level from a prediction 0.4 px off does;
    a field of the wrong shape is refused."""
    import cv2

    big = cv2.GaussianBlur(np.random.default_rng(0).random((96, 160)).astype(np.float32), (0, 0), 1.0)
    a, b = jnp.asarray(big[10:-10, 10:138]), jnp.asarray(big[10:-10, 19:147])
    cold = dn.flow_field(a, b, patch=8, deformations=("tx",), iterations=3)
    warm = dn.flow_field(a, b, patch=8, deformations=("tx",), iterations=3, initial=jnp.full((1, 1, 1), -8.6))
    assert np.median(np.abs(np.asarray(cold.value[..., 0]) + 9)) > 2
    assert np.median(np.abs(np.asarray(warm.value[..., 0]) + 9)) < 0.05
    # two levels: the coarse level starts from the field halved, and ends where one level does
    two = dn.flow_field(a, b, patch=8, deformations=("tx",), iterations=3, levels=2, initial=-8.6)
    assert np.median(np.abs(np.asarray(two.value[..., 0]) + 9)) < 0.05
    with pytest.raises(ValueError, match="initial must broadcast to the field's shape"):
        dn.flow_field(a, b, patch=8, deformations=("tx",), initial=jnp.zeros((3, 5, 1)))


def test_flow_field_measures_only_the_patches_in_a_region():
    """``region``: only the grid's patches wholly inside (top, bottom, left, right) px,
    each exactly what the whole image's grid gives it (they read the image around them);
    a region holding no whole patch, or not 4 ints, is refused."""
    rng = np.random.default_rng(1)
    a = jnp.asarray(rng.random((24, 32)), jnp.float32)
    b = jnp.roll(a, 1, axis=1) * 0.8 + 0.2 * a
    full = dn.flow_field(a, b, patch=8, deformations=("tx",), iterations=2)
    sub = dn.flow_field(a, b, patch=8, deformations=("tx",), iterations=2, region=(0, 16, 6, 25))  # cols 8-23
    assert full.value.shape == (3, 4, 1) and sub.value.shape == (2, 2, 1)
    np.testing.assert_array_equal(np.asarray(sub.value), np.asarray(full.value[0:2, 1:3]))
    np.testing.assert_array_equal(np.asarray(sub.confidence), np.asarray(full.confidence[0:2, 1:3]))
    with pytest.raises(ValueError, match="holds no whole patch"):
        dn.flow_field(a, b, patch=8, region=(0, 7, 0, 32))
    with pytest.raises(ValueError, match="region must be 4 static ints"):
        dn.flow_field(a, b, patch=8, region=(0, 16))


_COMPILES = []
jax.monitoring.register_event_duration_secs_listener(
    lambda name, _, **kw: _COMPILES.append(name) if name == "/jax/core/compile/backend_compile_duration" else None)


@pytest.mark.parametrize("method", ["i2a_ring", "flow_translation"])
def test_eager_calls_run_one_compiled_program_per_options(method):
    """Called eagerly an estimator runs compiled, once per image shape and options, with
    the traced program's numbers; numbers swept past ``EAGER_PROGRAMS`` values run op by op,
    and bad options are refused before compiling, as when traced."""
    from diffnav.vision._kernels import EAGER_PROGRAMS
    rng = np.random.default_rng(5)
    if method == "i2a_ring":  # 97 units, 39 x 41 px: shapes no other test uses
        f0 = dn.blur_ring(jnp.asarray(rng.random(97), jnp.float32), 2.0)
        f, fn, opts, number = dn.shift_ring(f0, 0.4), dn.i2a_ring, {"iterations": 2}, "step"
        bad = {"iterations": 0}
    else:
        f0 = dn.blur_image(jnp.asarray(rng.random((39, 41)), jnp.float32), 1.5)
        f, fn, opts, number = jnp.roll(f0, 1, axis=1), dn.flow_translation, {"patch": 8}, None
        bad = {"patch": 0}
    np0, np1 = np.asarray(f0), np.asarray(f)
    n0 = len(_COMPILES)
    a = fn(f0, f, **opts)
    b = fn(np0, np1, **opts)  # NumPy images: the same program
    assert len(_COMPILES) == n0 + 1
    traced = jax.jit(lambda x, y: fn(x, y, **opts))(f0, f)
    for u, v, w in zip(a, b, traced):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
        np.testing.assert_allclose(np.asarray(u), np.asarray(w), rtol=1e-6, atol=1e-6)
    n1 = len(_COMPILES)
    with pytest.raises(ValueError, match=next(iter(bad))):
        fn(f0, f, **bad)
    assert len(_COMPILES) == n1
    if number is not None:
        programs = fn._compiled._cache_size()
        outs = [fn(f0, f, **opts, **{number: 1.0 + 0.05 * k}) for k in range(EAGER_PROGRAMS + 3)]
        assert fn._compiled._cache_size() == programs + EAGER_PROGRAMS  # then op by op
        eager = fn.__wrapped__(f0, f, **opts, **{number: 1.0 + 0.05 * (EAGER_PROGRAMS + 2)})
        np.testing.assert_allclose(np.asarray(outs[-1].value), np.asarray(eager.value), rtol=1e-5, atol=1e-6)
