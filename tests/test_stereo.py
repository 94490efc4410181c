"""Disparities of tens of pixels (``diffnav.vision.stereo``): synthetic pairs with known
disparities, occlusions flagged, the contract on bad and non-finite input, and the real
stereo photograph that ships in scikit-image against OpenCV's SGBM."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffnav.vision import stereo


def _texture(H, W, seed, sigma=1.2):
    rng = np.random.default_rng(seed)
    ky, kx = np.fft.fftfreq(H)[:, None], np.fft.fftfreq(W)[None, :]
    g = np.exp(-2 * (np.pi * sigma) ** 2 * (kx**2 + ky**2))
    img = np.real(np.fft.ifft2(np.fft.fft2(rng.random((H, W))) * g))
    return ((img - img.min()) / (img.max() - img.min())).astype(np.float32)


@functools.lru_cache(maxsize=None)
def _layered(levels=2):
    """A background at disparity 8 and a nearer square at 30 (px): the right image is the
    left one's layers moved left by their disparities; the square hides background
    that only the left image sees (occlusion)."""
    H, W = 64, 160
    back, front = _texture(H, W + 64, 0), _texture(H, W + 64, 1)
    xs = np.arange(W)
    left = back[:, xs + 40].copy()
    right = back[:, xs + 40 + 8].copy()
    inside_l = (np.arange(H)[:, None] >= 16) & (np.arange(H)[:, None] < 48) & (xs[None] >= 80) & (xs[None] < 120)
    inside_r = (np.arange(H)[:, None] >= 16) & (np.arange(H)[:, None] < 48) & (xs[None] >= 50) & (xs[None] < 90)
    left = np.where(inside_l, front[:, xs], left)
    right = np.where(inside_r, front[:, xs + 30], right)
    truth = np.where(inside_l, 30.0, 8.0).astype(np.float32)
    # background the square hides in the right image: left columns whose match lies under it
    hidden = ~inside_l & (np.arange(H)[:, None] >= 16) & (np.arange(H)[:, None] < 48) & (xs[None] - 8 >= 50) & (
        xs[None] - 8 < 90)
    res = jax.jit(lambda a, b: stereo.disparity(a, b, max_disparity=48, levels=levels))(jnp.asarray(left),
                                                                                          jnp.asarray(right))
    return left, right, truth, hidden, np.asarray(res.disparity), np.asarray(res.confidence)


@pytest.mark.parametrize("levels", [1, 2], ids=lambda v: f"levels{v}")
def test_disparities_of_tens_of_pixels_are_found_and_occlusions_flagged(levels):
    """Every disparity matched at full size (``levels=1``), or coarse to fine: the
    half-size match refined in a band (``levels=2``)."""
    left, right, truth, hidden, disp, conf = _layered(levels)
    seen = conf > 0
    # away from the borders and the square's edges
    core = np.zeros_like(seen)
    core[6:-6, 54:-6] = True
    edges = np.zeros_like(seen)
    edges[:, 75:85] = edges[:, 115:125] = True
    edges[12:20] = edges[44:52] = True
    m = core & ~edges & ~hidden
    assert seen[m].mean() > 0.95
    err = np.abs(disp - truth)[m & seen]
    assert np.median(err) < 0.25 and np.mean(err > 1.0) < 0.01
    # most of the hidden background (seen by the left image alone) is flagged
    assert (~seen[hidden & core]).mean() > 0.8
    # the left border, where the background's match would lie outside the right image, is not trusted
    assert (~seen[:, :8]).mean() > 0.9


def test_disparity_batches_and_is_finite_on_flat_and_non_finite_images():
    left, right, *_ = _layered()
    f = jax.jit(jax.vmap(lambda a, b: stereo.disparity(a, b, max_disparity=48)))
    L = jnp.stack([jnp.asarray(left), jnp.zeros_like(left), jnp.asarray(left).at[3, 4].set(jnp.nan)])
    R = jnp.stack([jnp.asarray(right), jnp.zeros_like(right), jnp.asarray(right)])
    res = f(L, R)
    one = stereo.disparity(jnp.asarray(left), jnp.asarray(right), max_disparity=48)
    np.testing.assert_allclose(res.disparity[0], one.disparity, atol=1e-5)
    assert np.all(np.isfinite(np.asarray(res.disparity)))
    assert float(res.confidence[2].max()) == 0.0  # a NaN pixel: the flag, zero confidence everywhere
    assert float(res.confidence[0].mean()) > 0.5


@pytest.mark.parametrize("kw, name", [(dict(max_disparity=1), "max_disparity"), (dict(max_disparity=48.0), "max_disparity"),
                                      (dict(window=4), "window"), (dict(window=11), "window"), (dict(uniqueness=1.5), "uniqueness"),
                                      (dict(census_size=(4, 5)), "census size"), (dict(consistency=-1.0), "consistency")])
def test_bad_options_are_refused_naming_them(kw, name):
    a = jnp.zeros((16, 64))
    opts = dict(max_disparity=16) | kw
    with pytest.raises(ValueError, match=name):
        stereo.disparity(a, a, **opts)


@pytest.mark.parametrize("kw", [dict(levels=0), dict(levels=2.0), dict(levels=4), dict(radius=0), dict(radius=True)])
def test_bad_levels_and_radius_are_refused_naming_them(kw):
    a = jnp.zeros((64, 96))  # four levels would leave 8 x 12 px, under the census window's 9
    with pytest.raises(ValueError, match=next(iter(kw))):
        stereo.disparity(a, a, max_disparity=32, **kw)


def test_virtual_peering_by_census_is_the_disparitys_range():
    import diffnav as dn

    left, right, truth, *_ = _layered()
    views = jnp.stack([jnp.asarray(left), jnp.asarray(right)])
    r = jax.jit(lambda v: dn.virtual_peering(v, baseline=0.1, focal=100.0, method="census", max_disparity=48))(views)
    d = stereo.disparity(views[0], views[1], max_disparity=48)
    ok = np.asarray(d.confidence) > 0
    np.testing.assert_allclose(np.asarray(r.motion), np.asarray(d.disparity), atol=1e-5)
    np.testing.assert_allclose(np.asarray(r.depth)[ok], 10.0 / np.asarray(d.disparity)[ok], rtol=1e-5)
    assert np.array_equal(np.asarray(r.confidence) > 0, ok & (np.asarray(d.disparity) > 0.1))
    with pytest.raises(ValueError, match="method"):
        dn.virtual_peering(views, baseline=0.1, focal=100.0, method="sgbm")


def test_images_of_different_shapes_are_refused():
    with pytest.raises(ValueError, match="same shape"):
        stereo.disparity(jnp.zeros((16, 64)), jnp.zeros((16, 60)), max_disparity=16)


def test_the_penalties_work_traced():
    left, right, *_ = _layered()
    f = jax.jit(lambda p1, p2: stereo.disparity(jnp.asarray(left), jnp.asarray(right), max_disparity=48, p1=p1,
                                                p2=p2).disparity)
    a = np.asarray(f(25.0, 200.0))
    b = np.asarray(stereo.disparity(jnp.asarray(left), jnp.asarray(right), max_disparity=48).disparity)
    np.testing.assert_allclose(a, b, atol=1e-5)


@pytest.mark.slow
def test_the_motorcycle_pair_against_sgbm():
    """Issue 15's target at full size: at most 1.5x SGBM's mean error and bad-2-px rate,
    covering as many pixels (times are the benchmark's: ``diffnav bench stereo``)."""
    pytest.importorskip("skimage")
    from diffnav.bench import stereo as bench

    c = bench._case(1, 1)
    assert c["error_ratio"] <= 1.5 and c["bad2_ratio"] <= 1.5
    assert c["diffnav"]["coverage"] >= c["sgbm"]["coverage"] - 0.05
