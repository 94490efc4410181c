"""Builders for the worlds of Srinivasan et al. 1999.

Each returns a ``Scene`` packed to ``capacity``, or without one to fit its content exactly
(unused capacity costs compile time); ``rendering.stack`` pads scenes of different
capacities to a common one, and one ``Capacity`` passed to every builder makes scenes
share a compiled program without padding. Corridors run along +x from ``x = 0`` to ``x = length``, centred
on ``y = 0``; wall texture coordinate ``u`` is ``x`` on both walls, so a texture's
``velocity`` moves it in the direction of travel.
"""

from __future__ import annotations

import math

import numpy as np

from . import textures as tx
from .checks import check_int, check_positive, check_finite
from .scene import Capacity, Scene, SceneBuilder

DEFAULT_LEFT = tx.square_grating(0.05)
DEFAULT_RIGHT = tx.noise(0.02, seed=1)
DEFAULT_FLOOR = tx.constant(0.3)


def _builder(capacity, **need):
    """A builder with ``capacity``, or (``None``) one large enough for ``need`` that
    ``_build`` packs to fit."""
    return SceneBuilder(capacity or Capacity(**{k: max(v, getattr(Capacity(), k)) for k, v in need.items()}))


def _build(b: SceneBuilder, capacity: Capacity | None) -> Scene:
    # without a capacity a world is packed to fit its content: unused capacity costs
    # compile time, most of all in gradients (a ring's image gradient in a corridor:
    # 21.7 s with the default capacity, 4.7 s fitted); ``stack`` pads to a common one
    return b.build(fit=capacity is None)


def _corridor_walls(b, length, y_left0, y_left1, y_right0, y_right1, z, left, right, floor,
                    closed):
    b.add_wall((0.0, y_left0), (length, y_left1), z=z, texture=left)
    b.add_wall((0.0, y_right0), (length, y_right1), z=z, texture=right)
    if closed:
        b.add_wall((length, y_right1), (length, y_left1), z=z, texture=tx.checkerboard(0.1))
    if floor is not None:
        b.add_plane(0.0, texture=floor)


def corridor(length: float = 4.0, width: float = 0.6, *, wall_height: float = 0.5,
             left: tx.TextureSpec = DEFAULT_LEFT, right: tx.TextureSpec = DEFAULT_RIGHT,
             floor: tx.TextureSpec | None = DEFAULT_FLOOR, closed: bool = False,
             capacity: Capacity | None = None) -> Scene:
    """A straight corridor; ``closed`` adds a (checkered) end wall across ``x = length``."""
    L = check_positive("length", length)
    W = check_positive("width", width)
    H = check_positive("wall_height", wall_height)
    b = _builder(capacity)
    _corridor_walls(b, L, W / 2, W / 2, -W / 2, -W / 2, (0.0, H), left, right, floor, closed)
    return _build(b, capacity)


def tapered_corridor(length: float = 4.0, width_start: float = 0.8, width_end: float = 0.3, *,
                     wall_height: float = 0.5, left: tx.TextureSpec = DEFAULT_LEFT,
                     right: tx.TextureSpec = DEFAULT_RIGHT,
                     floor: tx.TextureSpec | None = DEFAULT_FLOOR,
                     capacity: Capacity | None = None) -> Scene:
    """A corridor whose width changes linearly from ``width_start`` to ``width_end``."""
    L = check_positive("length", length)
    w0, w1 = check_positive("width_start", width_start), check_positive("width_end", width_end)
    H = check_positive("wall_height", wall_height)
    b = _builder(capacity)
    _corridor_walls(b, L, w0 / 2, w1 / 2, -w0 / 2, -w1 / 2, (0.0, H), left, right, floor, False)
    return _build(b, capacity)


def corridor_with_obstacle(length: float = 4.0, width: float = 0.6, *, obstacle_x: float = 2.0,
                           obstacle_side: str = "left", obstacle_depth: float = 0.2,
                           obstacle_length: float = 0.3, wall_height: float = 0.5,
                           left: tx.TextureSpec = DEFAULT_LEFT,
                           right: tx.TextureSpec = DEFAULT_RIGHT,
                           obstacle: tx.TextureSpec = tx.checkerboard(0.05),
                           floor: tx.TextureSpec | None = DEFAULT_FLOOR,
                           capacity: Capacity | None = None) -> Scene:
    """A straight corridor with a box against one wall, protruding ``obstacle_depth``.

    The free gap beside the obstacle is ``width - obstacle_depth`` wide.
    """
    L, W = check_positive("length", length), check_positive("width", width)
    dep = check_positive("obstacle_depth", obstacle_depth)
    olen = check_positive("obstacle_length", obstacle_length)
    H = check_positive("wall_height", wall_height)
    if obstacle_side not in ("left", "right"):
        raise ValueError(f"obstacle_side must be 'left' or 'right', got {obstacle_side!r}")
    if dep >= W:
        raise ValueError(f"obstacle_depth must be < width ({W}), got {dep}")
    ox = float(check_finite("obstacle_x", obstacle_x))
    if not 0 <= ox <= L:
        raise ValueError(f"obstacle_x must be within [0, length={L}], got {ox}")
    b = _builder(capacity)
    _corridor_walls(b, L, W / 2, W / 2, -W / 2, -W / 2, (0.0, H), left, right, floor, False)
    sgn = 1.0 if obstacle_side == "left" else -1.0
    b.add_box((ox, sgn * (W / 2 - dep / 2)), (olen / 2, dep / 2), z=(0.0, H), texture=obstacle)
    return _build(b, capacity)


def obstacle_field(n: int = 8, *, seed: int = 0, extent=(0.0, 4.0, -1.5, 1.5),
                   radius=(0.05, 0.12), height: float = 0.5, clear=((0.0, 0.0, 0.3),),
                   gap: float = 0.02, texture: tx.TextureSpec | None = None,
                   floor: tx.TextureSpec | None = DEFAULT_FLOOR,
                   capacity: Capacity | None = None) -> Scene:
    """``n`` non-overlapping textured cylinders placed at random (seeded) in ``extent``.

    ``extent = (xmin, xmax, ymin, ymax)``; ``clear`` lists discs ``(x, y, r)`` kept free
    (start and goal); ``gap`` (m): the least free space between two cylinders (or a
    cylinder and a clear disc). Each cylinder gets a noise texture of its own seed unless
    ``texture`` is given.
    """
    n = check_int("n", n)
    x0, x1, y0, y1 = (float(v) for v in check_finite("extent", extent))
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"extent must be (xmin, xmax, ymin, ymax) with max > min, got {extent}")
    r0, r1 = check_positive("radius[0]", radius[0]), check_positive("radius[1]", radius[1])
    if r1 < r0:
        raise ValueError(f"radius must be (min, max) with max >= min, got {radius}")
    H = check_positive("height", height)
    clear = [tuple(check_finite("clear", c)) for c in clear]
    gap = float(check_finite("gap", gap))
    if gap < 0:
        raise ValueError(f"gap must be >= 0 (m), got {gap}")
    b = _builder(capacity, cylinders=n, textures=n + 1)
    rng = np.random.default_rng(seed)
    placed: list[tuple[float, float, float]] = []
    tries = 0
    while len(placed) < n:
        tries += 1
        if tries > 10000 * max(n, 1):
            raise ValueError(f"could not place {n} obstacles in extent {extent}: too crowded")
        r = rng.uniform(r0, r1)
        x, y = rng.uniform(x0 + r, x1 - r), rng.uniform(y0 + r, y1 - r)
        if any(math.hypot(x - a, y - c) < r + rc + gap for a, c, rc in placed + clear):
            continue
        placed.append((x, y, r))
    for i, (x, y, r) in enumerate(placed):
        tex = texture or tx.noise(0.03, seed=seed * 1000 + i + 7)
        b.add_cylinder((x, y), r, z=(0.0, H), texture=tex)
    if floor is not None:
        b.add_plane(0.0, texture=floor)
    return _build(b, capacity)


def textured_room(size=(3.0, 3.0), *, n_objects: int = 4, seed: int = 0, height: float = 0.6,
                  floor: tx.TextureSpec | None = DEFAULT_FLOOR,
                  capacity: Capacity | None = None) -> Scene:
    """A closed rectangular room centred on the origin, noise-textured walls, and
    ``n_objects`` random boxes and cylinders (seeded) kept 0.5 m from the centre.

    For egomotion by panoramic image interpolation.
    """
    sx, sy = check_positive("size[0]", size[0]), check_positive("size[1]", size[1])
    n = check_int("n_objects", n_objects)
    H = check_positive("height", height)
    b = _builder(capacity, textures=4 + n + 1, boxes=n, cylinders=n)
    hx, hy = sx / 2, sy / 2
    corners = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
    for i in range(4):
        b.add_wall(corners[i], corners[(i + 1) % 4], z=(0.0, H),
                   texture=tx.noise(0.04, seed=seed * 100 + i))
    rng = np.random.default_rng(seed)
    placed = []
    while len(placed) < n:
        r = rng.uniform(0.08, 0.2)
        x, y = rng.uniform(-hx + r + 0.05, hx - r - 0.05), rng.uniform(-hy + r + 0.05, hy - r - 0.05)
        if math.hypot(x, y) < 0.5 + r or any(math.hypot(x - a, y - c) < r + rc + 0.05 for a, c, rc in placed):
            continue
        placed.append((x, y, r))
        tex = tx.noise(0.03, seed=seed * 100 + 10 + len(placed))
        if len(placed) % 2:
            b.add_cylinder((x, y), r, z=(0.0, H * 0.8), texture=tex)
        else:
            b.add_box((x, y), (r, r * 0.7), yaw=float(rng.uniform(0, math.pi)), z=(0.0, H * 0.6), texture=tex)
    if floor is not None:
        b.add_plane(0.0, texture=floor)
    return _build(b, capacity)


def textured_plane(range_: float = 0.4, *, slope: float = 0.0, tilt: float = 0.0,
                   height: float = 0.15, half_size=(0.5, 0.5),
                   texture: tx.TextureSpec = tx.noise(0.01, seed=3), background: float = 0.5,
                   capacity: Capacity | None = None) -> Scene:
    """A textured plane ahead of a camera at the origin looking along +x (peering target).

    In the camera frame (X right, Y up, Z forward) the plane is
    ``Z = range_ + X tan(slope) + Y tan(tilt)`` (angles in radians).
    """
    b = SceneBuilder(capacity or Capacity(walls=0, boxes=0, cylinders=0, planes=0, spheres=0,
                                          quads=1, textures=1),
                     background=background)
    b.add_plane_at(range_, slope=slope, tilt=tilt, height=height, half_size=half_size,
                   texture=texture)
    return _build(b, capacity)


BUILDERS = {
    "corridor": corridor,
    "tapered_corridor": tapered_corridor,
    "corridor_with_obstacle": corridor_with_obstacle,
    "obstacle_field": obstacle_field,
    "textured_room": textured_room,
    "textured_plane": textured_plane,
}


# a pose (x, y, yaw) from which each built-in world, built with its defaults, is seen
DEFAULT_POSES = {
    "corridor": (1.0, 0.0, 0.0),
    "tapered_corridor": (1.0, 0.0, 0.0),
    "corridor_with_obstacle": (1.0, 0.0, 0.0),
    "obstacle_field": (0.0, 0.0, 0.0),
    "textured_room": (0.0, 0.0, 0.0),
    "textured_plane": (0.0, 0.0, 0.0),  # the plane stands 0.4 m ahead of the origin
}


def default_pose(name: str) -> tuple[float, float, float]:
    """A pose (x m, y m, yaw rad) that sees the world ``name`` built with its defaults."""
    if name not in DEFAULT_POSES:
        raise ValueError(f"world name must be one of {sorted(DEFAULT_POSES)}, got {name!r}")
    return DEFAULT_POSES[name]


def build(name: str, **kwargs) -> Scene:
    """Build a world by name (one of ``BUILDERS``)."""
    if name not in BUILDERS:
        raise ValueError(f"world name must be one of {sorted(BUILDERS)}, got {name!r}")
    return BUILDERS[name](**kwargs)
