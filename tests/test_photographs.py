"""Real photographs on the walls (brick, grass, gravel: shipped in scikit-image's wheel).

Measured before the fix: the lateral image speeds gated a side out below an absolute
texture energy of 1e-5; photographs (RMS contrast 0.035 on the ring, against 0.1-0.3 for
the procedural textures) fell under it on the nearer wall, whose pattern looks coarser:
that side read 0.15-0.9 of its speed (5th percentile 0.22 on brick), the robot turned
towards it and 4 of 12 centring robots hit a wall. The gate now reads the texture energy
relative to the rings' contrast (``vision.relative_texture``).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rendering as R
import tasks
from diffnav import robot as rb
from diffnav import vision as V

pytest.importorskip("skimage")

CAP = R.Capacity(walls=2, boxes=0, cylinders=0, planes=1, spheres=0, quads=0, textures=3, images=1)


def test_photograph_textures_and_bad_names():
    spec = R.textures.photograph("brick", size=0.5)
    assert spec.kind == "image" and spec.size == (0.5, 0.5) and spec.image.shape == (512, 512)
    with pytest.raises(ValueError, match="photograph name must be one of"):
        R.textures.photograph("marble")
    with pytest.raises(ValueError, match="photograph size"):
        R.textures.photograph("grass", size=-1.0)
    with pytest.raises(ValueError, match="photograph must be one of"):
        tasks.get("odometry", photograph="marble")


def _ring_pair(texture, y):
    scene = R.worlds.corridor(8.0, 0.6, left=texture, right=texture, capacity=CAP)
    sensor = rb.RingSensor(n_units=250, acceptance=2.0)
    p = sensor.Params()
    look = jax.jit(lambda pose, t: sensor._look(p, {"scene": scene, "pose": pose, "t": t})["ring"])
    pose = jnp.array([1.0, y, 0.0])
    return look(pose, 0.0), look(pose + jnp.array([0.012, 0.0, 0.0]), 0.1)


@pytest.mark.slow
def test_relative_texture_does_not_change_with_contrast_and_shuts_a_blank_view():
    f0, f = _ring_pair(R.textures.photograph("gravel"), 0.0)
    w = V.ring_windows(250, (math.pi / 2, -math.pi / 2), math.radians(40), shape="hann")
    est = V.i2a_ring_local(f0, f, window=w)
    # a third of the photograph's contrast (RMS 1.2 %) about the same mean
    g0, g = 0.5 + 0.3 * (f0 - 0.5), 0.5 + 0.3 * (f - 0.5)
    weak = V.i2a_ring_local(g0, g, window=w)
    # the same motion (before the Lanczos taps were normalised the ring's mean leaked in: 2.5 %)
    assert np.allclose(est.value, weak.value, atol=1e-3)
    assert float(jnp.min(est.confidence / weak.confidence)) > 10  # the absolute energy falls 11-fold
    r, r_weak = V.relative_texture(est.confidence, f0, f), V.relative_texture(weak.confidence, g0, g)
    # the same relative energy, but for the floor (var 1e-6: RMS 0.1 %) that keeps a blank view finite
    assert np.allclose(r, r_weak, rtol=0.05) and float(jnp.min(r_weak)) > 1e-2
    assert float(jnp.min(V.texture_gate(weak.confidence, g0, g, 3e-4))) > 0.99
    blank = jnp.full(250, 0.5)
    g = V.texture_gate(V.i2a_ring_local(blank, blank, window=w).confidence, blank, blank, 3e-4)
    assert np.all(np.asarray(g) < 1e-6) and np.all(np.isfinite(np.asarray(g)))
    grad = jax.grad(lambda a: jnp.sum(V.texture_gate(V.i2a_ring_local(a * blank, a * blank, window=w).confidence,
                                                     a * blank, a * blank, 3e-4)))(1.0)
    assert np.isfinite(float(grad))


@pytest.mark.parametrize("name", [pytest.param(n, marks=() if n == "brick" else pytest.mark.slow)
                                  for n in R.textures.PHOTOGRAPHS])
def test_lateral_speeds_on_photographs_near_a_wall(name):
    """A robot 13 cm from the left wall (0.47 m from the right), 0.12 m/s: each side's
    speed over 31 places along the corridor within 2 % in the median and 10 % at the
    5th percentile (before the fix: 5th percentile 0.22 of the speed on brick)."""
    texture = R.textures.photograph(name)
    scene = R.worlds.corridor(8.0, 0.6, left=texture, right=texture, capacity=CAP)
    sensor, lateral = rb.RingSensor(n_units=250, acceptance=2.0), rb.LateralSpeeds(window="hann", window_deg=40.0)
    sp, lp = sensor.Params(), lateral.Params()

    @jax.jit
    def speeds(pose):
        r0 = sensor._look(sp, {"scene": scene, "pose": pose, "t": 0.0})["ring"]
        r1 = sensor._look(sp, {"scene": scene, "pose": pose + jnp.array([0.012, 0.0, 0.0]), "t": 0.1})["ring"]
        _, out = lateral.step(lp, r0, {"ring": r1, "turn": 0.0, "dt": 0.1, "t": 0.1})
        return jnp.stack([out["omega_left"], out["omega_right"]])

    est = np.array([speeds(jnp.array([x, 0.17, 0.0])) for x in np.linspace(0.3, 3.3, 31)])
    ratio = est / np.array([0.12 / 0.13, 0.12 / 0.47])
    assert np.all(np.abs(np.median(ratio, 0) - 1) < 0.02), np.median(ratio, 0)
    assert np.all(np.percentile(ratio, 5, axis=0) > 0.9), np.percentile(ratio, 5, axis=0)


@pytest.mark.slow
def test_centring_on_photographs():
    """Three photograph pairs (brick / grass / gravel), robots started a quarter width off
    the midline either side: settled within 2 % of the width, no wall touched (measured:
    at most 0.13 % started 1.5 m in, 0.3 % started 0.3 m in; with 0.3, 1 and 2 m tiles 0.5,
    0.7 and 1.8 %; before the fix 45 %, 4 of 12 robots in a wall)."""
    res = tasks.get("centring", photographs=True).run(n=6, seed=0)
    assert res.passed, res.summary()
    assert float(res.metrics["max_final_offset_over_width"]) < 0.02


@pytest.mark.slow
@pytest.mark.parametrize("name", R.textures.PHOTOGRAPHS)
def test_odometry_on_photographs(name):
    """Both walls one photograph, image and actuator noise: the odometers' stop distances
    spread under 0.5 % of the mean started centred, as on procedural noise (0.02 %), and
    Distance2 stays the more consistent off-centre (Table 1). Measured (seed 0, 24 runs,
    ring blur 0.8, SD %, Distance1 / Distance2; started 1.5 m in, 2026-12-21): brick
    0.03 / 0.05, grass 0.04 / 0.05, gravel 0.04 / 0.04 centred; off-centre Distance2
    0.29-0.42 (procedural 0.42); none touches a wall (with the default blur 1.5, gravel: 5
    of 24 did). Started 0.3 m in: centred 0.04-0.13."""
    res = tasks.get("odometry", photograph=name).run(seed=0)
    m = {k: float(v) for k, v in res.metrics.items()}
    assert res.passed, res.summary()
    assert m["started_centred_distance1_sd_pct"] < 0.5 and m["started_centred_distance2_sd_pct"] < 0.5, m
    assert m["started_off_centre_distance2_sd_pct"] < 1.0, m
    assert int(np.asarray(res.signals.collided[:, -1]).sum()) == 0
