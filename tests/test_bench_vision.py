"""The NumPy baselines of ``diffnav bench vision`` compute what the project computes: the
ratios it reports compare like with like."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffnav as dn
import rendering as R
from diffnav.bench import vision as V
from tasks import peering


@pytest.fixture(scope="module")
def panels():
    setup = peering.PeeringRangefinder(width=64, height=48)
    vfov = math.atan((setup.height / 2) / setup.focal)
    scene = R.stack([peering.panels(focal=setup.focal, vfov=vfov, seed=3)])
    return setup, scene


def test_numpy_caster_matches_the_renderer(panels):
    setup, scene = panels
    s, table = V._np_scene(scene, 0)
    rays, F = V._np_rays(setup.width, setup.height, math.radians(setup.fov_deg))
    img, depth = V._np_render(s, table, rays, F, (0.0, 0.01, 0.0))
    one = jax.tree_util.tree_map(lambda a: a[0], scene)
    want = R.render(one, setup.camera(), jnp.array([0.0, 0.01, 0.0]))
    ok = np.asarray(want.depth) < R.MAX_RANGE
    np.testing.assert_allclose(depth[ok], np.asarray(want.depth)[ok], rtol=1e-5)
    # the same textures (the NumPy footprint filter is the renderer's, approximately)
    assert np.corrcoef(img[ok], np.asarray(want.intensity)[ok])[0, 1] > 0.95


@pytest.mark.slow  # 11 s (the default run's 10-minute budget): the bench's NumPy baseline, not the library
def test_numpy_peering_range_matches(panels):
    setup, scene = panels
    one = jax.tree_util.tree_map(lambda a: a[0], scene)
    cam = setup.camera()
    f0 = np.asarray(R.render(one, cam, jnp.zeros(3)).intensity, np.float64)
    f1 = np.asarray(R.render(one, cam, jnp.array([0.0, 0.03, 0.0])).intensity, np.float64)
    kw = dict(baseline=0.03, focal=setup.focal, patch=8, iterations=3, levels=3, blur=0.7, step=setup.step)
    d_np, *_ = V._np_peering_range(f0, f1, **kw)
    d = np.asarray(dn.peering_range(jnp.asarray(f0, jnp.float32), jnp.asarray(f1, jnp.float32), **kw).depth)
    ok = d < 5
    assert np.median(np.abs(d_np[ok] - d[ok]) / d[ok]) < 0.01
    # the task's pre-peer: one level started from a third of the baseline's motion times 3
    fs = R.render(one, cam, jnp.array([0.0, 0.01, 0.0])).intensity
    init = np.asarray(dn.peering_range(jnp.asarray(f0, jnp.float32), fs, **{**kw, "baseline": 0.01}).motion,
                      np.float64) * 3
    kw1 = {**kw, "levels": 1}
    d_np, *_ = V._np_peering_range(f0, f1, **kw1, initial=init)
    d = np.asarray(dn.peering_range(jnp.asarray(f0, jnp.float32), jnp.asarray(f1, jnp.float32), **kw1,
                                    initial=jnp.asarray(init, jnp.float32)).depth)
    ok = d < 5
    assert np.median(np.abs(d_np[ok] - d[ok]) / d[ok]) < 0.01
    # with no initial field one level cannot follow the near panels' 9 px: the start matters
    d0, *_ = V._np_peering_range(f0, f1, **kw1)
    assert np.median(np.abs(d0[ok] - d[ok]) / d[ok]) > 0.05


@pytest.mark.slow  # 12 s (the default run's 10-minute budget): the bench's NumPy baseline, not the library
def test_numpy_surface_and_egomotion_match():
    rng = np.random.default_rng(0)
    big = np.asarray(dn.blur_image(jnp.asarray(rng.random((60, 90)), jnp.float32), 1.5), np.float64)
    f0, f = big[:, 5:85], big[:, 4:84]  # moved 1 px right
    z, sl, tl = V._np_surface(f0, f, baseline=0.01, focal=50.0, iterations=4, levels=2)
    want = dn.surface_orientation(jnp.asarray(f0, jnp.float32), jnp.asarray(f, jnp.float32), baseline=0.01,
                                  focal=50.0, iterations=4, levels=2)
    np.testing.assert_allclose(z, float(want.depth), rtol=1e-3)
    np.testing.assert_allclose([sl, tl], [float(want.slope), float(want.tilt)], atol=1e-3)
    # egomotion: the front ring is the rear one moved by a translation-like field, the
    # current one halfway, turned 0.03 rad
    ego = dn.vision.egomotion
    ring = dn.blur_ring(jnp.asarray(rng.random(250), jnp.float32), 2.0)
    field = 1.5 * jnp.sin(2 * jnp.pi * jnp.arange(250) / 250)
    f1, now = ego.warp_ring(ring, field), ego.rotate_ring(ego.warp_ring(ring, 0.5 * field), 0.03)
    a, r = V._np_egomotion(*(np.asarray(x, np.float64) for x in (ring, f1, now)), separation=0.03,
                           rotation_step=0.04)
    e = ego.egomotion(ring, f1, now, separation=0.03, rotation_step=0.04)
    np.testing.assert_allclose([a, r], [float(e.distance), float(e.rotation)], atol=1e-4)
    np.testing.assert_allclose([a, r], [0.015, 0.03], atol=2e-3)


@pytest.mark.slow  # 43 s on a clean checkout (compiling the locust task), like its quick run
def test_numpy_locust_matches():
    """The bench's NumPy locust loop (three renders, two two-level range maps, the box moved
    during the peer) reads the task's factors within 3 % (measured: 0.1-2 %)."""
    task, setup, params, worlds, starts, key = V._task_batch("locust", 4)
    sig = task.simulate(setup, params, worlds, starts, key)
    b = float(np.asarray(params.peering.baseline))
    on = np.asarray(sig.on_box)
    for i in range(4):
        (still, *_), (moving, *_), _ = V._locust_numpy(*V._locust_scenes(worlds, i, b), setup, b)
        f_np = np.median(moving[on[i]]) / np.median(still[on[i]])
        np.testing.assert_allclose(f_np, float(task.factors(sig)[i]), rtol=0.03)
