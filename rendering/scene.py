"""Scenes: fixed-capacity arrays of primitives with validity masks.

Frame and units: world x forward (along a corridor), y to the left, z up; metres, radians,
yaw counter-clockwise from +x. Every primitive kind is padded to its capacity with masked
entries, so scenes with different numbers of objects share one compiled program and can be
stacked and batched with ``vmap`` (see ``stack``).

Texture coordinates ``(u, v)`` in metres, per primitive:
- ``Walls`` (vertical segments ``p0 -> p1`` from ``z[0]`` to ``z[1]``): ``u`` is the
  distance from ``p0`` along the segment, ``v`` the height ``z``.
- ``Boxes`` (vertical prisms with a yaw): sides ``u`` along the face (box-local y for the
  +-x faces, box-local x for the +-y faces), ``v = z``; top and bottom ``(u, v) = (x, y)``.
- ``Cylinders`` (vertical): ``u = radius * atan2`` of the hit around the axis, ``v = z``;
  caps ``(x, y)``.
- ``Planes`` (horizontal, infinite, at height ``z``: floor and ceiling): ``(u, v) = (x, y)``.
- ``Spheres``: ``u = radius * longitude``, ``v = z``.
- ``Quads`` (rectangles of any pose, centre ``c``, unit axes ``a_u``, ``a_v``, half sizes):
  ``(u, v)`` are the local coordinates along ``a_u`` and ``a_v`` from the centre.

Object ids: each kind occupies a contiguous id range in the order walls, boxes, cylinders,
planes, spheres, quads (``Capacity.offsets``); -1 means no hit.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from . import textures as tx
from .checks import check_finite, check_int, check_positive, pytree_dataclass, to_device

KIND_NAMES = ("walls", "boxes", "cylinders", "planes", "spheres", "quads")


@dataclasses.dataclass(frozen=True)
class Capacity:
    """Static sizes of a scene: how many of each primitive, textures and sinusoids."""

    walls: int = 8
    boxes: int = 4
    cylinders: int = 8
    planes: int = 2
    spheres: int = 1
    quads: int = 1
    textures: int = 8
    components: int = 16
    images: int = 0
    image_size: int = 128

    def __post_init__(self):
        for f in dataclasses.fields(self):
            check_int(f"capacity.{f.name}", getattr(self, f.name),
                      minimum=1 if f.name in ("textures", "components", "image_size") else 0)

    @classmethod
    def only(cls, *, textures: int = 4, **kinds: int) -> "Capacity":
        """A capacity with only the primitive kinds named (``only(walls=2, planes=1)``),
        every other kind 0: unused kinds cost compile time (most in gradients)."""
        unknown = set(kinds) - set(KIND_NAMES)
        if unknown:
            raise ValueError(f"unknown primitive kinds {sorted(unknown)}; kinds: {list(KIND_NAMES)}")
        return cls(**{k: kinds.get(k, 0) for k in KIND_NAMES}, textures=textures)

    @classmethod
    def union(cls, capacities) -> "Capacity":
        """The smallest capacity that holds every one of ``capacities`` (the largest of
        each field); image textures need one ``image_size``."""
        caps = list(capacities)
        sizes = {c.image_size for c in caps if c.images > 0}
        if len(sizes) > 1:
            raise ValueError(f"scenes with image textures of different capacity.image_size {sorted(sizes)} "
                             "cannot share a capacity; build them with one Capacity")
        fields = {f.name: max(getattr(c, f.name) for c in caps) for f in dataclasses.fields(cls)}
        fields["image_size"] = sizes.pop() if sizes else caps[0].image_size
        return cls(**fields)

    def offsets(self) -> dict[str, int]:
        """First object id of each primitive kind."""
        out, o = {}, 0
        for k in KIND_NAMES:
            out[k] = o
            o += getattr(self, k)
        return out

    @property
    def n_objects(self) -> int:
        return sum(getattr(self, k) for k in KIND_NAMES)


@pytree_dataclass
class Walls:
    p0: jax.Array  # (W, 2)
    p1: jax.Array  # (W, 2)
    z: jax.Array  # (W, 2) bottom, top
    tex: jax.Array  # (W,) int32
    mask: jax.Array  # (W,) bool


@pytree_dataclass
class Boxes:
    center: jax.Array  # (B, 2)
    half: jax.Array  # (B, 2) half sizes along box-local x, y
    yaw: jax.Array  # (B,)
    z: jax.Array  # (B, 2)
    tex: jax.Array
    mask: jax.Array


@pytree_dataclass
class Cylinders:
    center: jax.Array  # (C, 2)
    radius: jax.Array  # (C,)
    z: jax.Array  # (C, 2)
    tex: jax.Array
    mask: jax.Array


@pytree_dataclass
class Planes:
    z: jax.Array  # (P,)
    tex: jax.Array
    mask: jax.Array


@pytree_dataclass
class Spheres:
    center: jax.Array  # (S, 3)
    radius: jax.Array  # (S,)
    tex: jax.Array
    mask: jax.Array


@pytree_dataclass
class Quads:
    center: jax.Array  # (Q, 3)
    axis_u: jax.Array  # (Q, 3) unit
    axis_v: jax.Array  # (Q, 3) unit, perpendicular to axis_u
    half: jax.Array  # (Q, 2)
    tex: jax.Array
    mask: jax.Array


@pytree_dataclass(static=("capacity",))
class Scene:
    """A world: primitives, texture table and sky intensity; ``capacity`` is static."""

    walls: Walls
    boxes: Boxes
    cylinders: Cylinders
    planes: Planes
    spheres: Spheres
    quads: Quads
    textures: tx.Textures
    background: jax.Array
    capacity: Capacity

    def count(self) -> dict[str, int]:
        """Number of valid objects of each kind (needs concrete values)."""
        return {k: int(np.asarray(getattr(self, k).mask).sum()) for k in KIND_NAMES}


def stack(scenes: Sequence[Scene]) -> Scene:
    """Stack scenes along a new leading axis (for ``vmap``). Scenes of different
    capacities are first padded (``pad``) to the largest capacity of each kind; object ids
    then follow the padded capacity's offsets (``Capacity.offsets``)."""
    if not scenes:
        raise ValueError("stack needs at least one scene")
    caps = {s.capacity for s in scenes}
    if len(caps) != 1:
        cap = Capacity.union(caps)
        scenes = [pad(s, cap) for s in scenes]
    # concrete scenes are stacked by numpy: jnp.stack compiles once per leaf shape (46
    # compilations, 4 s of the egomotion task's 128 validation rooms' 10 s); traced ones by jnp
    def _stack(*xs):
        if any(isinstance(x, jax.core.Tracer) for x in xs):
            return jnp.stack(xs)
        return to_device(np.stack([np.asarray(x) for x in xs]))

    return jax.tree_util.tree_map(_stack, *scenes)


@functools.lru_cache(maxsize=16)
def _empty(capacity: Capacity) -> Scene:
    """A scene of ``capacity`` with nothing in it: ``pad``'s filler (built once a capacity:
    ``stack`` pads every scene to the same one)."""
    return SceneBuilder(capacity, background=0.0).build()


def pad(scene: Scene, capacity: Capacity) -> Scene:
    """``scene`` padded with masked entries to ``capacity`` (at least the scene's own
    capacity in every field), so that it can be stacked or share a compiled program with
    scenes of that capacity. Object ids follow ``capacity``'s offsets."""
    own = scene.capacity
    if own == capacity:
        return scene
    small = [f.name for f in dataclasses.fields(Capacity) if f.name not in ("image_size", "components")
             and getattr(capacity, f.name) < getattr(own, f.name)]
    if small:
        raise ValueError(f"capacity.{small[0]} is {getattr(capacity, small[0])} but the scene's is "
                         f"{getattr(own, small[0])}: pad to a capacity at least the scene's")
    if own.images > 0 and own.image_size != capacity.image_size:
        raise ValueError(f"capacity.image_size is {capacity.image_size} but the scene's image textures are "
                         f"{own.image_size}")
    empty = _empty(capacity)
    traced = any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(scene))
    xp = jnp if traced else np

    def fill(full, part):
        part, full = xp.asarray(part), np.asarray(full)
        put = jnp.asarray if traced else to_device
        if part.shape == full.shape:
            return put(part)
        if full.ndim == part.ndim == 4 and own.images == 0:  # an image-free atlas: all zeros
            return put(full)
        n = part.shape[0]
        return put(xp.concatenate([part, xp.asarray(full[n:], part.dtype)], 0))

    out = {}
    for f in dataclasses.fields(Scene):
        if f.name in ("capacity", "background"):
            continue
        a, b = getattr(empty, f.name), getattr(scene, f.name)
        out[f.name] = jax.tree_util.tree_map(fill, a, b)
    return Scene(**out, background=scene.background, capacity=capacity)


def _zrange(name, z):
    z = check_finite(name, z)
    if z.shape != (2,) or not z[1] > z[0]:
        raise ValueError(f"{name} must be (bottom, top) with top > bottom, got {z.tolist()}")
    return z


def _point(name, p, n):
    p = check_finite(name, p)
    if p.shape != (n,):
        raise ValueError(f"{name} must have {n} coordinates, got shape {p.shape}")
    return p


class SceneBuilder:
    """Collects primitives with Python values, validates them, and packs a ``Scene``.

    Each ``add_*`` method checks its arguments at once (before any compilation) and
    returns the object id the primitive will have in the built scene.
    """

    def __init__(self, capacity: Capacity | None = None, *, background: float = 0.5):
        self.capacity = capacity or Capacity()
        self.background = float(check_finite("background", background))
        self._items: dict[str, list] = {k: [] for k in KIND_NAMES}
        self._tex: list[tx.TextureSpec] = []
        self._tex_index: dict = {}

    def _texture(self, spec: tx.TextureSpec) -> int:
        if not isinstance(spec, tx.TextureSpec):
            raise ValueError(f"texture must be a TextureSpec (see rendering.textures), got {spec!r}")
        if spec.key not in self._tex_index:
            self._tex_index[spec.key] = len(self._tex)
            self._tex.append(spec)
        return self._tex_index[spec.key]

    def _add(self, kind: str, item) -> int:
        items = self._items[kind]
        items.append(item)
        return self.capacity.offsets()[kind] + len(items) - 1

    def add_wall(self, p0, p1, *, z=(0.0, 0.5), texture: tx.TextureSpec) -> int:
        """A vertical wall from ``p0 = (x, y)`` to ``p1``, from height ``z[0]`` to ``z[1]``."""
        a, b = _point("wall p0", p0, 2), _point("wall p1", p1, 2)
        if np.linalg.norm(b - a) <= 0:
            raise ValueError(f"wall length must be > 0, got p0 == p1 == {a.tolist()}")
        return self._add("walls", (a, b, _zrange("wall z", z), self._texture(texture)))

    def add_box(self, center, half_size, *, yaw: float = 0.0, z=(0.0, 0.5),
                texture: tx.TextureSpec) -> int:
        """A vertical box: footprint centre ``(x, y)``, half sizes ``(hx, hy)``, ``yaw``."""
        c = _point("box center", center, 2)
        h = _point("box half_size", half_size, 2)
        if not np.all(h > 0):
            raise ValueError(f"box half_size must be > 0, got {h.tolist()}")
        yaw = float(check_finite("box yaw", yaw))
        return self._add("boxes", (c, h, yaw, _zrange("box z", z), self._texture(texture)))

    def add_cylinder(self, center, radius: float, *, z=(0.0, 0.5), texture: tx.TextureSpec) -> int:
        """A vertical cylinder with axis at ``(x, y)``."""
        c = _point("cylinder center", center, 2)
        r = check_positive("cylinder radius", radius)
        return self._add("cylinders", (c, r, _zrange("cylinder z", z), self._texture(texture)))

    def add_plane(self, z: float, *, texture: tx.TextureSpec) -> int:
        """An infinite horizontal plane (floor, ceiling) at height ``z``."""
        return self._add("planes", (float(check_finite("plane z", z)), self._texture(texture)))

    def add_sphere(self, center, radius: float, *, texture: tx.TextureSpec) -> int:
        c = _point("sphere center", center, 3)
        return self._add("spheres", (c, check_positive("sphere radius", radius), self._texture(texture)))

    def add_quad(self, center, axis_u, axis_v, half_size, *, texture: tx.TextureSpec) -> int:
        """A textured rectangle of any pose; the axes are normalised and must be perpendicular."""
        c = _point("quad center", center, 3)
        au, av = _point("quad axis_u", axis_u, 3), _point("quad axis_v", axis_v, 3)
        nu, nv = np.linalg.norm(au), np.linalg.norm(av)
        if nu == 0 or nv == 0:
            raise ValueError("quad axis_u and axis_v must be non-zero")
        au, av = au / nu, av / nv
        if abs(au @ av) > 1e-6:
            raise ValueError(f"quad axis_u and axis_v must be perpendicular, dot = {au @ av:.3g}")
        h = _point("quad half_size", half_size, 2)
        if not np.all(h > 0):
            raise ValueError(f"quad half_size must be > 0, got {h.tolist()}")
        return self._add("quads", (c, au, av, h, self._texture(texture)))

    def add_plane_at(self, range_: float, *, slope: float = 0.0, tilt: float = 0.0,
                     height: float = 0.15, half_size=(1.0, 1.0), heading: float = 0.0,
                     origin=(0.0, 0.0), texture: tx.TextureSpec) -> int:
        """A textured rectangle facing a camera at ``origin`` looking along ``heading``.

        Its centre lies ``range_`` ahead at ``height``. In the camera frame (X right,
        Y up, Z forward) the plane is ``Z = range_ + X tan(slope) + Y tan(tilt)``:
        ``slope`` turns it about the vertical axis, ``tilt`` about the horizontal one.
        """
        r = check_positive("plane range", range_)
        for name, a in (("slope", slope), ("tilt", tilt)):
            if not (math.isfinite(a) and abs(a) < math.radians(85)):
                raise ValueError(f"plane {name} must be within +/-85 deg, got {math.degrees(a):.1f} deg")
        ch, sh = math.cos(heading), math.sin(heading)
        fwd = np.array([ch, sh, 0.0])
        right = np.array([sh, -ch, 0.0])
        up = np.array([0.0, 0.0, 1.0])
        ox, oy = _point("plane origin", origin, 2)
        c = np.array([ox, oy, height]) + r * fwd
        # points on the plane: X axis direction (1, 0, tan slope), Y axis (0, 1, tan tilt)
        au = right + math.tan(slope) * fwd
        av = up + math.tan(tilt) * fwd
        av = av - (av @ au) / (au @ au) * au
        return self.add_quad(c, au, av, half_size, texture=texture)

    def fitted(self) -> Capacity:
        """The smallest capacity that holds what has been added (kinds not used: 0;
        ``components`` and ``image_size`` as the builder's)."""
        c = self.capacity
        return Capacity(**{k: len(self._items[k]) for k in KIND_NAMES}, textures=max(1, len(self._tex)),
                        components=c.components, images=sum(t.kind == "image" for t in self._tex),
                        image_size=c.image_size)

    def build(self, *, fit: bool = False) -> Scene:
        """Pack into a ``Scene``; raises if any kind exceeds its capacity. ``fit``: pack
        into ``fitted()`` instead (object ids then follow its offsets, not those ``add_*``
        returned)."""
        cap = self.fitted() if fit else self.capacity
        for k in KIND_NAMES:
            if len(self._items[k]) > getattr(cap, k):
                raise ValueError(f"capacity.{k} is {getattr(cap, k)} but the scene has "
                                 f"{len(self._items[k])} {k}")

        def cols(kind, shapes):
            n, items = getattr(cap, kind), self._items[kind]
            out = []
            for j, shape in enumerate(shapes):
                a = np.zeros((n,) + shape, np.float32)
                for i, it in enumerate(items):
                    a[i] = it[j]
                out.append(a)
            tex = np.zeros(n, np.int32)
            mask = np.zeros(n, bool)
            for i, it in enumerate(items):
                tex[i] = it[-1]
                mask[i] = True
            return out + [tex, mask]

        def pad_default(arrs, kind, index, value):
            arrs[index][len(self._items[kind]):] = value
            return arrs

        w = cols("walls", [(2,), (2,), (2,)])
        w = pad_default(w, "walls", 1, np.array([1.0, 0.0]))  # non-degenerate padding
        w = pad_default(w, "walls", 2, np.array([0.0, 1.0]))
        b = cols("boxes", [(2,), (2,), (), (2,)])
        b = pad_default(pad_default(b, "boxes", 1, 1.0), "boxes", 3, np.array([0.0, 1.0]))
        c = cols("cylinders", [(2,), (), (2,)])
        c = pad_default(pad_default(c, "cylinders", 1, 1.0), "cylinders", 2, np.array([0.0, 1.0]))
        p = cols("planes", [()])
        s = cols("spheres", [(3,), ()])
        s = pad_default(s, "spheres", 1, 1.0)
        q = cols("quads", [(3,), (3,), (3,), (2,)])
        q = pad_default(q, "quads", 1, np.array([1.0, 0.0, 0.0]))
        q = pad_default(q, "quads", 2, np.array([0.0, 1.0, 0.0]))
        q = pad_default(q, "quads", 3, 1.0)
        # packed in numpy, converted once (jnp updates dispatched one by one: 1.4 of the 2.2 ms
        # a room took to build)
        w, b, c, p, s, q = ([to_device(a) for a in arrs] for arrs in (w, b, c, p, s, q))
        table = tx.build_table(self._tex, capacity=cap.textures, components=cap.components,
                               images=cap.images, image_size=cap.image_size)
        return Scene(Walls(*w), Boxes(*b), Cylinders(*c), Planes(*p), Spheres(*s), Quads(*q),
                     table, to_device(np.float32(self.background)), cap)
