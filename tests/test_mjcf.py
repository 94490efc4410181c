"""MuJoCo interop: depths against mujoco.mj_multiRay, round trips, imports."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import rendering as R
from rendering import mjcf
from rendering import textures as tx

CAP = R.Capacity(walls=4, boxes=3, cylinders=4, planes=1, spheres=2, quads=2, textures=8)


def random_scene(seed: int) -> R.Scene:
    rng = np.random.default_rng(seed)
    b = R.SceneBuilder(CAP)
    t = [tx.noise(0.05, seed=seed), tx.sine_grating(0.1), tx.checkerboard(0.2)]
    pick = lambda: t[rng.integers(len(t))]  # noqa: E731

    def away():  # object centres keep clear of the robots' region |x|, |y| < 0.3
        while True:
            p = rng.uniform(-1.8, 1.8, 2)
            if np.linalg.norm(p) > 0.9:
                return p

    for i in range(4):  # a room with jittered walls
        a = 2 * math.pi * i / 4 + rng.uniform(-0.1, 0.1)
        c = np.array([math.cos(a), math.sin(a)]) * 2.5
        d = np.array([-math.sin(a), math.cos(a)]) * 3.0
        b.add_wall(c - d, c + d, z=(0.0, rng.uniform(0.3, 1.0)), texture=pick())
    for _ in range(3):
        b.add_box(away(), rng.uniform(0.05, 0.3, 2), yaw=rng.uniform(0, math.pi),
                  z=(0.0, rng.uniform(0.05, 0.5)), texture=pick())
    for _ in range(4):
        b.add_cylinder(away(), rng.uniform(0.05, 0.2), z=(rng.uniform(0, 0.1), rng.uniform(0.12, 0.6)),
                       texture=pick())
    b.add_plane(0.0, texture=tx.constant(0.3))
    for _ in range(2):
        b.add_sphere(np.r_[away(), rng.uniform(0.1, 0.4)], rng.uniform(0.05, 0.15), texture=pick())
    for _ in range(2):
        au = rng.normal(size=3)
        au /= np.linalg.norm(au)
        av = np.cross(au, rng.normal(size=3))
        b.add_quad(np.r_[away(), rng.uniform(0.1, 0.4)], au, av, rng.uniform(0.05, 0.3, 2),
                   texture=pick())
    return b.build()


def _rays(camera, pose, jitter=(0.0, 0.0)):
    g = camera.grid()
    phi = pose[2] + np.asarray(g.azimuth, np.float64) + jitter[0]
    el = np.arctan(np.asarray(g.tan_el, np.float64)) + jitter[1]
    d = np.stack([np.cos(el) * np.cos(phi)[:, None], np.cos(el) * np.sin(phi)[:, None], np.sin(el)], -1)
    return np.ascontiguousarray(d.reshape(-1, 3))


def _mj_cast(model, data, origin, dirs):
    n = len(dirs)
    gid = np.zeros(n, np.int32)
    dist = np.zeros(n)
    mujoco.mj_multiRay(model, data, origin, dirs.reshape(-1), None, 1, -1, gid, dist, None, n, 1e3)
    return np.where(gid < 0, R.MAX_RANGE, dist), gid


@pytest.mark.parametrize("seed, prism_search", [(0, "columns")] + [
    pytest.param(s, "columns", marks=pytest.mark.slow) for s in range(1, 4)] + [
    pytest.param(s, "rays", marks=pytest.mark.slow) for s in range(2)], indirect=["prism_search"])
def test_depths_match_mj_ray(seed, prism_search):
    """Depths within 1e-4 m of mj_multiRay, rays near a silhouette left out, with either
    prism search; pinholes above the boxes and cylinders and below some cylinders see caps.

    A ray counts as near a silhouette when mj_multiRay hits a different geom for the ray
    turned by +-0.05 deg in azimuth or elevation (float32 grazing rays can be metres off).
    """
    scene = random_scene(seed)
    model, data, to_ours = _model(scene)
    rng = np.random.default_rng(100 + seed)
    checked = 0
    for cam in (R.Ring(n_units=250), R.Pinhole(width=32, height=24, fov=math.radians(90)),
                R.Pinhole(width=24, height=18, fov=math.radians(90), mount_height=0.8),
                R.Pinhole(width=24, height=18, fov=math.radians(90), mount_height=0.04)):
        h = cam.height if isinstance(cam, R.Ring) else cam.mount_height
        for _ in range(3):
            pose = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-math.pi, math.pi)])
            checked += _compare(scene, model, data, to_ours, cam, pose, h)
    assert checked > 2000


def _model(scene):
    model = mujoco.MjModel.from_xml_string(mjcf.dump(scene))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) for i in range(model.ngeom)]
    off = CAP.offsets()
    kind_of = {"wall": "walls", "box": "boxes", "cylinder": "cylinders", "plane": "planes", "sphere": "spheres",
               "quad": "quads"}
    to_ours = np.array([off[kind_of[n.rsplit("_", 1)[0]]] + int(n.rsplit("_", 1)[1]) for n in names] + [-1])
    return model, data, to_ours


def _compare(scene, model, data, to_ours, cam, pose, h) -> int:
    """Our depths and ids against mj_multiRay from ``pose`` at height ``h``, rays near a
    silhouette left out; the number of rays compared."""
    out = R.render(scene, cam, jnp.asarray(pose, jnp.float32))
    flat = (lambda a: np.asarray(a).reshape(-1)) if isinstance(cam, R.Ring) else (lambda a: np.asarray(a).T.reshape(-1))
    ours_d, ours_id = flat(out.depth), flat(out.object_id)
    origin = np.array([pose[0], pose[1], h])
    d0, g0 = _mj_cast(model, data, origin, _rays(cam, pose))
    stable = np.ones_like(g0, bool)
    e = math.radians(0.05)
    for jit in ((e, 0), (-e, 0), (0, e), (0, -e)):
        stable &= _mj_cast(model, data, origin, _rays(cam, pose, jit))[1] == g0
    np.testing.assert_allclose(ours_d[stable], d0[stable], atol=1e-4, rtol=0)
    np.testing.assert_array_equal(ours_id[stable], to_ours[g0[stable]])
    return int(stable.sum())


def _inside_other(scene, xy, h) -> bool:
    """Whether (xy, h) lies inside a box or cylinder (a camera there sees their insides)."""
    b = scene.boxes
    for c, half, yaw, z, m in zip(*(np.asarray(a) for a in (b.center, b.half, b.yaw, b.z, b.mask))):
        d = np.asarray(xy) - c
        lx, ly = math.cos(yaw) * d[0] + math.sin(yaw) * d[1], -math.sin(yaw) * d[0] + math.cos(yaw) * d[1]
        if m and abs(lx) <= half[0] and abs(ly) <= half[1] and z[0] <= h <= z[1]:
            return True
    cy = scene.cylinders
    for c, r, z, m in zip(*(np.asarray(a) for a in (cy.center, cy.radius, cy.z, cy.mask))):
        if m and np.hypot(*(np.asarray(xy) - c)) <= r and z[0] <= h <= z[1]:
            return True
    return False


def test_cameras_over_under_and_beside_every_box_and_cylinder_match_mj_ray():
    """Pinholes standing over each box and cylinder (inside its footprint), under the
    floating cylinders, and beside each, at heights from near the floor to above the
    tallest object: depths and ids as mj_multiRay's. (Measured before the fix: 4,783 of
    4,791 mismatches on random scenes came from cameras over or under an object, which
    saw through its top or bottom.)"""
    scene = random_scene(0)
    model, data, to_ours = _model(scene)
    rng = np.random.default_rng(7)
    cam = R.Pinhole(width=16, height=12, fov=math.radians(100))
    tops = [float(z) for z in np.asarray(scene.boxes.z)[np.asarray(scene.boxes.mask), 1]] + \
        [float(z) for z in np.asarray(scene.cylinders.z)[np.asarray(scene.cylinders.mask), 1]]
    checked = 0
    for kind in ("boxes", "cylinders"):
        prim = getattr(scene, kind)
        for c, z, m in zip(np.asarray(prim.center), np.asarray(prim.z), np.asarray(prim.mask)):
            if not m:
                continue
            reach = 0.55 if kind == "boxes" else 0.35  # beyond the largest box's corner, cylinder's radius
            places = [(c, z[1] + 0.05), (c, z[1] + 0.3), (c, max(tops) + 0.1),  # over
                      (c + reach * np.array([1.0, 0.0]), 0.03), (c + reach * np.array([0.0, -1.0]), 0.5 * (z[0] + z[1]))]
            if z[0] > 0.04:  # under a floating one
                places.append((c, 0.5 * z[0]))
            for xy, h in places:
                if _inside_other(scene, xy, h):
                    continue
                pose = np.array([xy[0], xy[1], rng.uniform(-math.pi, math.pi)])
                checked += _compare(scene, model, data, to_ours, R.Pinhole(width=16, height=12, fov=cam.fov,
                                                                           mount_height=float(h)), pose, h)
    assert checked > 1500


def test_cameras_over_under_and_beside_spheres_quads_and_walls_match_mj_ray():
    """The same for the other primitives: pinholes over and under each floating sphere and
    quad and beside it, over each wall's top and beside it, at heights up to above the
    tallest object (a camera inside a sphere, box or cylinder is skipped)."""
    scene = random_scene(0)
    model, data, to_ours = _model(scene)
    rng = np.random.default_rng(8)
    fov = math.radians(100)
    top = max([float(z) for z in np.asarray(scene.walls.z)[np.asarray(scene.walls.mask), 1]] +
              [float(c[2] + r) for c, r in zip(np.asarray(scene.spheres.center), np.asarray(scene.spheres.radius))])
    places = []
    for c, r, m in zip(np.asarray(scene.spheres.center), np.asarray(scene.spheres.radius), np.asarray(scene.spheres.mask)):
        if m:
            places += [(c[:2], c[2] + r + 0.05), (c[:2], top + 0.1), (c[:2] + np.array([r + 0.08, 0.0]), c[2])]
            if c[2] - r > 0.05:
                places.append((c[:2], c[2] - r - 0.03))
    for c, m in zip(np.asarray(scene.quads.center), np.asarray(scene.quads.mask)):
        if m:
            places += [(c[:2], c[2] + 0.15), (c[:2], max(0.03, c[2] - 0.08))]
    for p0, p1, z, m in zip(*(np.asarray(a) for a in (scene.walls.p0, scene.walls.p1, scene.walls.z, scene.walls.mask))):
        if m:
            mid, d = 0.5 * (p0 + p1), (p1 - p0) / np.linalg.norm(p1 - p0)
            inward = -np.sign(np.dot(mid, [-d[1], d[0]])) * np.array([-d[1], d[0]])
            places += [(mid, z[1] + 0.1), (mid + 0.1 * inward, 0.5 * z[1]), (mid + 0.1 * inward, z[1] + 0.05)]
    checked = 0
    for xy, h in places:
        in_sphere = any(m and np.linalg.norm(np.r_[xy, h] - c) <= r for c, r, m in
                        zip(np.asarray(scene.spheres.center), np.asarray(scene.spheres.radius), np.asarray(scene.spheres.mask)))
        if in_sphere or _inside_other(scene, xy, h):
            continue
        pose = np.array([xy[0], xy[1], rng.uniform(-math.pi, math.pi)])
        checked += _compare(scene, model, data, to_ours, R.Pinhole(width=16, height=12, fov=fov, mount_height=float(h)),
                            pose, h)
    assert checked > 3000, checked


def test_round_trip_keeps_geometry_and_textures():
    scene = random_scene(7)
    back = mjcf.load(mjcf.dump(scene), capacity=CAP)
    for kind in ("walls", "boxes", "cylinders", "planes", "spheres", "quads"):
        a, b = getattr(scene, kind), getattr(back, kind)
        np.testing.assert_array_equal(a.mask, b.mask)
        for f in a.__dataclass_fields__:
            if f not in ("mask", "tex"):
                x, y = np.asarray(getattr(a, f)), np.asarray(getattr(b, f))
                if kind == "boxes" and f == "yaw":
                    x, y = np.cos(2 * x), np.cos(2 * y)
                np.testing.assert_allclose(x, y, atol=3e-5, err_msg=f"{kind}.{f}")
    pose = jnp.array([0.1, 0.0, 0.3])
    a = R.render(scene, R.Ring(), pose)
    b = R.render(back, R.Ring(), pose)
    np.testing.assert_allclose(a.depth, b.depth, atol=1e-4)
    ok = np.asarray(a.object_id == b.object_id)
    np.testing.assert_allclose(np.asarray(a.intensity)[ok], np.asarray(b.intensity)[ok], atol=2e-3)


def test_materials_and_custom_attribute_import(tmp_path):
    xml = """
    <mujoco>
      <asset>
        <texture name="chk" type="2d" builtin="checker" rgb1="1 1 1" rgb2="0 0 0" width="64" height="64"/>
        <material name="m_chk" texture="chk" texrepeat="4 4" texuniform="true"/>
        <material name="grey" rgba="0.2 0.2 0.2 1"/>
      </asset>
      <worldbody>
        <geom name="floor" type="plane" size="0 0 1" material="grey"/>
        <geom name="crate" type="box" pos="1 0 0.2" size="0.1 0.2 0.2" material="m_chk"/>
        <geom name="post" type="cylinder" pos="0 1 0.25" size="0.05 0.25" rgba="0.9 0.9 0.9 1"/>
        <geom name="ball" type="sphere" pos="-1 0 0.3" size="0.1"/>
      </worldbody>
      <custom><text name="diffnav_texture:ball" data="kind=sine period=0.05 contrast=0.5"/></custom>
    </mujoco>"""
    scene = mjcf.load(xml)
    assert scene.count() == dict(walls=0, boxes=1, cylinders=1, planes=1, spheres=1, quads=0)
    kinds = [tx.KINDS[int(k)] for k in np.asarray(scene.textures.kind)]
    tex_of = lambda arr: kinds[int(np.asarray(arr.tex)[0])]  # noqa: E731
    assert tex_of(scene.boxes) == "image" and tex_of(scene.spheres) == "sine"
    assert tex_of(scene.planes) == "constant"
    np.testing.assert_allclose(float(np.asarray(scene.textures.mean)[int(np.asarray(scene.planes.tex)[0])]), 0.2, atol=1e-6)
    img = R.render(scene, R.Pinhole(width=16, height=12), jnp.array([0.6, 0.0, 0.0])).intensity
    assert float(jnp.std(img)) > 0.05


@pytest.mark.parametrize("geom, match", [
    ('<geom name="c" type="capsule" size="0.1 0.2"/>', "capsule"),
    ('<geom name="c" type="cylinder" size="0.1 0.2" euler="90 0 0"/>', "vertical axis"),
    ('<geom name="c" type="box" size="0.1 0.2 0.3" euler="30 0 0"/>', "rotated about z"),
])
def test_unsupported_geoms_are_named(geom, match):
    with pytest.raises(ValueError, match=match):
        mjcf.load(f"<mujoco><worldbody>{geom}</worldbody></mujoco>")


def test_bad_source_and_texture_attribute():
    with pytest.raises(ValueError, match="neither a file nor an XML string"):
        mjcf.load("no_such_world.xml")
    xml = ('<mujoco><worldbody><geom name="s" type="sphere" size="0.1"/></worldbody>'
           '<custom><text name="diffnav_texture:s" data="kind=sine colour=red"/></custom></mujoco>')
    with pytest.raises(ValueError, match="unknown texture attribute"):
        mjcf.load(xml)


@pytest.mark.parametrize("kind", ["sphere", "cylinder"])
def test_grazing_rays_are_as_precise_as_float32_allows(kind):
    """Depths at incidence angles up to 89.9 deg against float64 geometry (and MuJoCo's).
    Measured before the closest-approach form of the discriminant: 0.06 mm off at 89 deg
    and 4 m, a miss at 89.9 deg; now within 0.014 mm to 89.5 deg, 0.05 mm at 89.9 deg (the
    rest is the float32 ray direction: at grazing the depth changes by D^2 / sqrt(disc)
    per radian of direction)."""
    r = 0.2
    for dist in (1.0, 4.0):
        b = R.SceneBuilder(R.Capacity(walls=0, boxes=0, cylinders=1, planes=0, spheres=1, quads=0, textures=1))
        if kind == "sphere":
            b.add_sphere((dist, 0.0, 0.15), r, texture=tx.constant(0.5))
        else:
            b.add_cylinder((dist, 0.0), r, z=(0.0, 0.5), texture=tx.constant(0.5))
        scene = b.build()
        ring = R.Ring(n_units=4, height=0.15)
        depth = jax.jit(jax.vmap(lambda yaw: R.render_depth(scene, ring, jnp.stack([0.0, 0.0, yaw])).depth[0]))
        inc = np.array([0.0, 30.0, 60.0, 80.0, 85.0, 88.0, 89.0, 89.5, 89.9])
        yaw = np.asarray(jnp.asarray(np.arcsin(r * np.sin(np.radians(inc)) / dist), jnp.float32), np.float64)
        ours = np.asarray(depth(jnp.asarray(yaw, jnp.float32)), np.float64)
        exact = dist * np.cos(yaw) - np.sqrt(r * r - (dist * np.sin(yaw)) ** 2)
        err = np.abs(ours - exact)
        assert np.all(err[inc <= 60] <= 2e-6 * exact[inc <= 60]), err
        assert np.all(err[inc <= 89.5] < 2e-5), err
        assert np.all(err < 1e-4), err
