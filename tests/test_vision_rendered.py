"""The vision algorithms on images from the renderer (the paper's Fig. 3 and Fig. 9 cases)."""

import functools
import math

import jax

import jax.numpy as jnp
import numpy as np
import pytest

import diffnav as dn
import rendering as R


@pytest.mark.parametrize("slope, tilt", [(-60.0, 0.0), (0.0, -60.0), (0.0, 0.0), (25.0, 15.0)])
def test_fig3_range_slope_tilt_from_peering(slope, tilt):
    """Fig. 3: a plane at 40 cm, slope -60 / tilt 0 and tilt -60 / slope 0, within 2 deg, 2 %."""
    cam = R.Pinhole(width=64, height=48, fov=math.radians(60))
    sc = R.worlds.textured_plane(0.4, slope=math.radians(slope), tilt=math.radians(tilt), half_size=(2, 2),
                                 texture=R.textures.noise(0.05, seed=3))
    b = 0.01  # the camera peers 1 cm to its left (world +y for a robot facing +x)
    f0 = R.render(sc, cam, jnp.array([0.0, 0.0, 0.0])).intensity
    f1 = R.render(sc, cam, jnp.array([0.0, b, 0.0])).intensity
    s = dn.surface_orientation(f0, f1, baseline=b, focal=float(cam.focal), iterations=5)
    assert abs(float(s.depth) - 0.4) < 0.02 * 0.4
    assert abs(math.degrees(float(s.slope)) - slope) < 2.0
    assert abs(math.degrees(float(s.tilt)) - tilt) < 2.0
    assert float(s.confidence) > 0


def _photo(tmp_path):
    import cv2

    rng = np.random.default_rng(11)
    img = np.zeros((256, 256), np.float32)
    for s, a in ((16, 1.0), (6, 0.6), (2, 0.3)):  # brick-like mixture of scales
        img += a * cv2.GaussianBlur(rng.random((256, 256)).astype(np.float32), (0, 0), s)
    img = (img - img.min()) / (img.max() - img.min())
    path = tmp_path / "wall.png"
    cv2.imwrite(str(path), (img * 255).astype(np.uint8))
    return path


@pytest.mark.slow  # 10-20 s: the default run's 10-minute budget
def test_virtual_peering_range_on_a_photograph_with_large_motion(tmp_path):
    cam = R.Pinhole(width=160, height=120, fov=math.radians(60))
    tex = R.textures.image(_photo(tmp_path), size=(0.6, 0.6))
    sc = R.worlds.textured_plane(0.5, half_size=(2, 2), texture=tex,
                                 capacity=R.Capacity(walls=0, boxes=0, cylinders=0, planes=0, spheres=0, quads=1,
                                                     textures=1, images=1, image_size=256))
    b = 0.04
    motion = float(cam.focal) * b / 0.5
    assert motion > 10  # tens of pixels between the views
    views = R.render(sc, R.paraxial_pair(b, cam), jnp.zeros(3)).intensity
    rm = dn.virtual_peering(views, baseline=b, focal=float(cam.focal), patch=32, stride=16, levels=4, iterations=3)
    inner = np.asarray(rm.depth)[1:-1, 1:-1]
    assert np.median(np.abs(inner - 0.5)) < 0.01
    assert np.all(np.asarray(rm.confidence) >= 0)


def test_peering_range_map_separates_near_and_far():
    cam = R.Pinhole(width=64, height=48, fov=math.radians(70))
    b = R.SceneBuilder(R.Capacity(walls=0, boxes=1, cylinders=0, planes=0, spheres=0, quads=1, textures=2))
    b.add_plane_at(1.0, half_size=(3, 3), texture=R.textures.noise(0.08, seed=1))
    b.add_box((0.5, 0.2), (0.05, 0.12), z=(0.0, 0.4), texture=R.textures.noise(0.03, seed=2))
    sc = b.build()
    f0 = R.render(sc, cam, jnp.array([0.0, 0.0, 0.0])).intensity
    f1 = R.render(sc, cam, jnp.array([0.0, 0.01, 0.0])).intensity
    rm = dn.peering_range(f0, f1, baseline=0.01, focal=float(cam.focal), patch=8, iterations=3)
    d = np.asarray(rm.depth)
    assert d.shape == (6, 8)
    assert np.median(d[:, -2:]) == pytest.approx(1.0, rel=0.1)  # the far plane on the right
    assert d[2:5, 1:3].min() < 0.6  # the box on the left (+y) is near


@pytest.mark.slow
def test_peering_prefilter_is_traceable_differentiable_and_checked():
    """``blur`` low-passes both images: concrete or traced (jit, grad), one clear error out
    of range; with it the far plane's median range is within 5 % (measured 3 %)."""
    import jax

    cam = R.Pinhole(width=64, height=48, fov=math.radians(70))
    sc = R.worlds.textured_plane(1.0, texture=R.textures.noise(0.08, seed=1), half_size=(3, 3))
    f0 = R.render(sc, cam, jnp.array([0.0, 0.0, 0.0])).intensity
    f1 = R.render(sc, cam, jnp.array([0.0, 0.01, 0.0])).intensity
    kw = dict(baseline=0.01, focal=float(cam.focal))
    d = np.asarray(dn.peering_range(f0, f1, blur=1.5, **kw).depth)
    assert np.median(d) == pytest.approx(1.0, rel=0.05)
    traced = jax.jit(lambda b: dn.peering_range(f0, f1, blur=b, **kw).depth)(1.5)
    assert np.allclose(np.asarray(traced), d, rtol=1e-3, atol=1e-4)
    g = jax.grad(lambda b: jnp.median(dn.peering_range(f0, f1, blur=b, **kw).depth))(1.5)
    assert np.isfinite(float(g))
    with pytest.raises(ValueError, match="blur must be in"):
        dn.peering_range(f0, f1, blur=-1.0, **kw)


@pytest.mark.parametrize("step, turn", [(0.04, 1.0), (0.03, -5.0), (0.04, 10.0)])
def test_egomotion_on_rendered_rings(step, turn):
    """Steps of 3/4 and one ring separation: distance within 3.5 %, rotation within 0.5 deg.

    (Measured over rooms of seeds 1-4 and steps/turns (0.04, 1), (0.03, -5), (0.04, 10),
    (0.03, 3): distance errors up to 3.0 % both with the noise textures of before and after
    the fixed-comb noise of 2026-12; this room: 0.9 / 2.8 / 1.2 %.)

    The rings' acceptance (2 units FWHM, 4 rays per unit) keeps them nearly free of
    aliasing: with the default 1 unit, texture detail beyond the rings' resolution moves
    erratically as the robot turns by fractions of a unit, and no blur after rendering
    removes it (measured: 2.5-4 % distance errors at one separation)."""
    sc = R.worlds.textured_room(n_objects=4, seed=1)
    L = 0.04
    rig = R.ring_pair(L, R.Ring(n_units=250, samples=4, acceptance=2 * (2 * math.pi / 250)))
    p0 = np.array([0.1, -0.2, 0.3])
    refs = R.render(sc, rig, jnp.asarray(p0, jnp.float32)).intensity
    blur = lambda x: dn.blur_ring(x, 1.0)  # noqa: E731
    p = jnp.array([p0[0] + step * math.cos(p0[2]), p0[1] + step * math.sin(p0[2]), p0[2] + math.radians(turn)],
                  jnp.float32)
    cur = R.render(sc, rig, p).intensity[0]
    e = dn.egomotion.egomotion(blur(refs[0]), blur(refs[1]), blur(cur), separation=L, iterations=4)
    assert abs(float(e.distance) - step) < 0.035 * step
    assert abs(math.degrees(float(e.rotation)) - turn) < 0.5


def test_coarse_motion_is_not_misled_by_a_near_object():
    """The interpolation's starting turn, 18 cm from each cylinder of a room (3 cm steps
    along the tangent, 3 deg turns): the correlation with the rear reference alone
    (``coarse_rotation``) reads the cylinder's parallax as turns of -5 to +181 deg
    (measured: 7 of 9 poses more than 1 deg off); the turn that best explains the view as
    the references turned and moved (``coarse_motion``) is within 0.1 deg at every pose,
    and the step's estimate within 0.2 deg and 2 %."""
    from diffnav.robot import check_clearance
    from diffnav.vision.egomotion import coarse_motion, coarse_rotation

    L, turn = 0.03, math.radians(3.0)
    rig = R.ring_pair(L, R.Ring(n_units=250, samples=4, acceptance=2 * (2 * math.pi / 250)))
    sc = R.worlds.textured_room(n_objects=6, seed=1)
    cyl = sc.cylinders
    view = jax.jit(lambda p: dn.blur_ring(R.render(sc, rig, p).intensity, 2.0))
    poses, wrong = 0, 0
    for j in np.flatnonzero(np.asarray(cyl.mask)):
        c, rad = np.asarray(cyl.center)[j], float(np.asarray(cyl.radius)[j])
        for ang in (0.0, 1.5, 3.0, 4.5):
            p0 = np.array([c[0] + (rad + 0.18) * math.cos(ang), c[1] + (rad + 0.18) * math.sin(ang), ang + math.pi / 2])
            try:
                check_clearance(sc, p0, 0.1)
            except ValueError:
                continue
            p1 = np.array([p0[0] + L * math.cos(p0[2]), p0[1] + L * math.sin(p0[2]), p0[2] + turn])
            refs, cur = view(jnp.asarray(p0, jnp.float32)), view(jnp.asarray(p1, jnp.float32))[0]
            poses += 1
            wrong += abs(float(coarse_rotation(refs[0], cur)) - turn) > math.radians(1.0)
            assert abs(float(coarse_motion(refs[0], refs[1], cur)) - turn) < math.radians(0.1), (j, ang)
            e = dn.egomotion.egomotion(refs[0], refs[1], cur, separation=L, rotation_step=0.044)
            assert abs(float(e.rotation) - turn) < math.radians(0.2) and abs(float(e.distance) - L) < 0.02 * L
    assert poses >= 8 and wrong >= poses // 2  # the case is one where the correlation alone fails


def _plane_pair(slope_deg=-30.0):
    cam = R.Pinhole(width=32, height=24, fov=math.radians(60))
    sc = R.worlds.textured_plane(0.4, slope=math.radians(slope_deg), half_size=(2, 2),
                                 texture=R.textures.noise(0.08, seed=3))
    f0 = R.render(sc, cam, jnp.array([0.0, 0.0, 0.0])).intensity
    f1 = R.render(sc, cam, jnp.array([0.0, 0.01, 0.0])).intensity
    return cam, f0, f1


def test_surface_orientation_gradient_and_batching():
    import jax

    cam, f0, f1 = _plane_pair()
    F = float(cam.focal)
    depth = lambda b: dn.surface_orientation(f0, f1, baseline=b, focal=F, iterations=3).depth  # noqa: E731
    g = float(jax.grad(depth)(0.01))
    fd = float((depth(0.0101) - depth(0.0099)) / 0.0002)
    assert abs(g - fd) < 0.01 * abs(fd) and g > 0  # depth = F b / u0: linear in the baseline
    _, g0, g1 = _plane_pair(10.0)
    both = jax.jit(jax.vmap(lambda a, b: dn.surface_orientation(a, b, baseline=0.01, focal=F, iterations=3).slope))(
        jnp.stack([f0, g0]), jnp.stack([f1, g1]))
    loop = [float(dn.surface_orientation(a, b, baseline=0.01, focal=F, iterations=3).slope) for a, b in ((f0, f1), (g0, g1))]
    np.testing.assert_allclose(np.asarray(both), loop, atol=1e-4)


def test_egomotion_gradient_and_batching():
    import jax

    rng = np.random.default_rng(0)
    base = dn.blur_ring(jnp.asarray(rng.random(250), jnp.float32), 3.0)
    front = dn.shift_ring(base, 1.5)  # a stand-in for the front ring
    cur = 0.5 * (base + front)
    dist = lambda c: dn.egomotion.egomotion(base, front, c, separation=0.04).distance  # noqa: E731
    v = jnp.asarray(rng.normal(size=250), jnp.float32)
    g = float(jax.grad(lambda e: dist(cur + e * v))(0.0))
    fd = float((dist(cur + 1e-3 * v) - dist(cur - 1e-3 * v)) / 2e-3)
    assert np.isfinite(g) and abs(g - fd) < 0.03 * abs(fd) + 1e-4
    curs = jnp.stack([cur, 0.25 * base + 0.75 * front])
    batched = jax.jit(jax.vmap(dist))(curs)
    np.testing.assert_allclose(np.asarray(batched), [float(dist(c)) for c in curs], atol=1e-5)


@functools.cache
def _frontal_read():
    """The frontal task's end wall 3 m ahead through ``ParaxialSensor`` and ``FrontalRange``:
    a jitted ``read(pose, agreement) -> (frontal_range, frontal_confidence)`` (one program
    for both frontal-range tests)."""
    from diffnav.robot import FrontalRange, ParaxialSensor
    from tasks.frontal import world

    scene = world(3.0)
    sensor, part = ParaxialSensor(), FrontalRange()

    @jax.jit
    def read(pose, agreement):
        bus = sensor.step((), (), {"scene": scene, "pose": pose, "t": 0.0})[1]
        out = part.step(part.default_params().replace(agreement=agreement), (), bus)[1]
        return out["frontal_range"], out["frontal_confidence"]

    return read


def test_frontal_range_does_not_read_an_aliased_far_wall_as_near():
    """The frontal task's checkered end wall through the robot's 32 x 24 px paraxial pair
    (``FrontalRange``, batched over distances under jit): beyond 1.1 m the squares are
    under 1.5 px; unfiltered the wall 2 m away read 0.44-0.56 m and 0.25 m read 1.12 m.
    With the part's low-pass (1.5 px) no far wall reads nearer than 0.8 m, and 0.25-1 m
    read within 3 %."""
    from diffnav.robot import FrontalRange

    ranges = np.array([2.5, 2.0, 1.75, 1.5, 1.2, 1.0, 0.7, 0.5, 0.4, 0.3, 0.25])
    poses = jnp.asarray([[3.0 - r, 0.0, 0.0] for r in ranges], jnp.float32)
    got = np.asarray(jax.vmap(_frontal_read(), (0, None))(poses, FrontalRange().default_params().agreement)[0])
    far = ranges > 1.1
    assert np.all(got[far] > 0.8), dict(zip(ranges, got))
    assert np.allclose(got[~far], ranges[~far], rtol=0.03), dict(zip(ranges, got))


def test_frontal_range_reads_nothing_near_where_its_patches_disagree():
    """Beyond about 1.1 m the end wall's squares are unresolved and the four central
    patches disagree: without the agreement check, 2 cm off the midline, the wall 2.2-2.7 m
    away read 0.87-0.95 m (the median of 0.29-0.93 m and 100 m). With it (``agreement``
    0.15, the default), off the midline and turned, no wall at 1.2 m or beyond reads nearer
    than 1.05 m (measured at 0.2: 1.11 m at 1.2 m, else 1.5 m and more), and 0.25-1 m still
    read within 3 % at a confidence of at least 0.9; the check off (``agreement`` 0) gives
    the plain median, confidence 1."""
    read = _frontal_read()
    ranges = np.array([2.7, 2.5, 2.2, 2.0, 1.9, 1.75, 1.5, 1.3, 1.2, 1.0, 0.7, 0.5, 0.3, 0.25])
    offsets = [(0.0, 0.0), (0.02, 0.0), (0.0, 0.03), (-0.03, -0.02)]
    poses = jnp.asarray([[3.0 - r, dy, yaw] for dy, yaw in offsets for r in ranges], jnp.float32)
    got, conf = (np.asarray(a).reshape(len(offsets), -1) for a in jax.vmap(read, (0, None))(poses, 0.15))
    far, near = ranges >= 1.2, ranges <= 1.0
    assert np.all(got[:, far] > 1.05), got
    assert np.allclose(got[:, near], ranges[near], rtol=0.03), got
    assert np.all(conf[:, near] >= 0.9) and np.mean(conf[:, ranges >= 1.3]) < 0.2, conf
    plain, c0 = (np.asarray(a).reshape(len(offsets), -1) for a in jax.vmap(read, (0, None))(poses, 0.0))
    assert np.all(c0 == 1.0) and np.min(plain[1, ranges >= 2.2]) < 1.0  # the false near reading, unchecked
