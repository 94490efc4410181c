import math

import numpy as np
import pytest

import rendering as R
from rendering import textures as tx


def test_builders_count_objects():
    assert R.worlds.corridor().count()["walls"] == 2
    assert R.worlds.corridor(closed=True).count()["walls"] == 3
    assert R.worlds.tapered_corridor().count()["planes"] == 1
    assert R.worlds.corridor_with_obstacle().count()["boxes"] == 1
    assert R.worlds.obstacle_field(12, seed=3).count()["cylinders"] == 12
    room = R.worlds.textured_room(n_objects=5).count()
    assert room["walls"] == 4 and room["boxes"] + room["cylinders"] == 5
    assert R.worlds.textured_plane(0.4, slope=-math.pi / 3).count()["quads"] == 1


def test_obstacle_field_is_seeded_and_non_overlapping():
    a = R.worlds.obstacle_field(10, seed=5)
    b = R.worlds.obstacle_field(10, seed=5)
    c = R.worlds.obstacle_field(10, seed=6)
    np.testing.assert_array_equal(a.cylinders.center, b.cylinders.center)
    assert not np.allclose(a.cylinders.center, c.cylinders.center)
    cen, rad = np.asarray(a.cylinders.center)[:10], np.asarray(a.cylinders.radius)[:10]
    d = np.linalg.norm(cen[:, None] - cen[None], axis=-1) + np.eye(10) * 9
    assert np.all(d > rad[:, None] + rad[None])


def test_padding_shares_capacity_and_stacks():
    cap = R.Capacity(walls=4, boxes=2, cylinders=0, planes=1, spheres=0, quads=0)
    s1 = R.worlds.corridor(width=0.5, capacity=cap)
    s2 = R.worlds.corridor_with_obstacle(width=0.7, capacity=cap)
    st = R.stack([s1, s2])
    assert st.walls.p0.shape == (2, 4, 2)
    assert np.asarray(st.boxes.mask).sum() == 1


def test_worlds_fit_their_content_and_stack_pads_them():
    """Without a capacity a world is packed to fit (unused capacity costs compile time);
    ``stack`` pads scenes of different capacities to a common one (``pad``), which
    renders the same image and depth, its object ids following the padded offsets."""
    import jax.numpy as jnp

    a, b = R.worlds.corridor(closed=True), R.worlds.obstacle_field(3, seed=1)
    assert a.capacity == R.Capacity.only(walls=3, planes=1, textures=4)
    assert b.capacity == R.Capacity.only(cylinders=3, planes=1, textures=4)
    st = R.stack([a, b])
    cap = R.Capacity.only(walls=3, cylinders=3, planes=1, textures=4)
    assert st.capacity == cap and st.walls.p0.shape == (2, 3, 2) and st.cylinders.radius.shape == (2, 3)
    assert R.Capacity.union([a.capacity, b.capacity]) == cap
    ring = R.Ring(n_units=60)
    for i, (sc, pose) in enumerate(((a, [1.0, 0.0, 0.0]), (b, [0.0, 0.0, 0.0]))):
        own = R.render(sc, ring, jnp.array(pose))
        padded = R.render(R.pad(sc, cap), ring, jnp.array(pose))
        np.testing.assert_array_equal(np.asarray(own.intensity), np.asarray(padded.intensity))
        np.testing.assert_array_equal(np.asarray(own.depth), np.asarray(padded.depth))
        ids = np.asarray(own.object_id)
        for kind in ("walls", "cylinders", "planes"):  # the same object, renumbered by kind
            mine = (ids >= sc.capacity.offsets()[kind]) & (ids < sc.capacity.offsets()[kind] + getattr(sc.capacity, kind))
            np.testing.assert_array_equal(np.asarray(padded.object_id)[mine],
                                          ids[mine] - sc.capacity.offsets()[kind] + cap.offsets()[kind])
    assert R.pad(a, a.capacity) is a
    # a builder without a capacity keeps the default one (add_* return its ids); fit on request
    bld = R.SceneBuilder()
    bld.add_wall((0, 0), (1, 0), texture=tx.constant(0.2))
    assert bld.build().capacity == R.Capacity() and bld.fitted() == R.Capacity.only(walls=1, textures=1)
    assert bld.build(fit=True).capacity == bld.fitted()


@pytest.mark.parametrize("call, match", [
    (lambda: R.worlds.corridor(width=-1.0), "width must be a finite number > 0"),
    (lambda: R.worlds.corridor(length=float("nan")), "length must be"),
    (lambda: R.worlds.corridor(wall_height=0.0), "wall_height must be"),
    (lambda: R.worlds.build("maze"), "world name must be one of"),
    (lambda: tx.TextureSpec("plaid"), "texture kind must be one of"),
    (lambda: tx.sine_grating(-0.1), "texture period must be"),
    (lambda: tx.image("/nonexistent/brick.png"), "could not be read"),
    (lambda: R.Capacity(walls=-1), "capacity.walls must be an integer >= 0"),
    (lambda: R.worlds.obstacle_field(9, capacity=R.Capacity(cylinders=8)), "capacity.cylinders is 8"),
    (lambda: R.SceneBuilder().add_wall((0, 0), (0, 0), texture=tx.constant()), "wall length"),
    (lambda: R.SceneBuilder().add_cylinder((0, 0), 0.0, texture=tx.constant()), "cylinder radius"),
    (lambda: R.SceneBuilder().add_box((0, 0), (1, -1), texture=tx.constant()), "box half_size"),
    (lambda: R.SceneBuilder().add_wall((0, 0), (1, 0), z=(1, 0), texture=tx.constant()), "wall z"),
    (lambda: R.SceneBuilder().add_wall((0, 0), (1, 0), texture="brick"), "texture must be a TextureSpec"),
    (lambda: R.worlds.textured_plane(0.4, slope=math.radians(89)), "slope must be within"),
    (lambda: R.Ring(n_units=0), "n_units must be an integer >= 1"),
    (lambda: R.Pinhole(fov=4.0), "fov must be in"),
    (lambda: R.paraxial_pair(-0.1), "baseline must be"),
    (lambda: R.pad(R.worlds.obstacle_field(3), R.Capacity.only(walls=2, planes=1)), "capacity.cylinders is 0"),
])
def test_bad_input_is_named(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_too_many_textures():
    b = R.SceneBuilder(R.Capacity(textures=1))
    b.add_plane(0.0, texture=tx.constant(0.1))
    b.add_plane(1.0, texture=tx.constant(0.2))
    with pytest.raises(ValueError, match="capacity.textures is 1"):
        b.build()
