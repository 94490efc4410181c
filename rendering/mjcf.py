"""MuJoCo interop: load an MJCF world into a ``Scene`` and export a ``Scene`` to MJCF.

Geometry mapping (world poses after ``mj_forward``):
- ``plane``: horizontal with size 0 (infinite) -> ``Planes``; otherwise a ``Quad`` of the
  plane's half sizes (MuJoCo planes are one-sided; the quad is seen from both sides).
- ``box``: rotated only about z -> ``Boxes``; a box whose thinnest half size is at most
  ``THIN`` m -> a ``Wall`` (vertical) or a ``Quad`` (any pose). Other tilted boxes: error.
- ``cylinder`` with a vertical axis -> ``Cylinders`` (other axes: error).
- ``sphere`` -> ``Spheres``. Other geom types: error naming the geom.

Textures, in order of precedence:
1. the documented custom attribute: a ``<custom><text name="diffnav_texture:GEOM"
   data="kind=sine period=0.05 orientation=0 contrast=0.5 mean=0.5 phase=0 velocity=0
   seed=0"/></custom>`` element (the fields of ``TextureSpec``, raw values: ``contrast``
   is the amplitude of the pattern; for ``kind=image`` add ``file=PATH size=DU,DV``);
2. the geom's material texture (the pixels MuJoCo loaded or generated, as an image
   texture tiled ``1 / texrepeat`` metres);
3. the grey level of the geom's (or its material's) rgba, as a constant texture.

Export writes every valid primitive as a geom named ``KIND_INDEX`` (walls as boxes of
half thickness ``THIN``) together with its texture attribute, so a scene survives a
round trip.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET

import numpy as np

from . import textures as tx
from .scene import Capacity, Scene, SceneBuilder

THIN = 1e-6  # m: half thickness of exported walls and quads
TEXT_PREFIX = "diffnav_texture:"
_SPEC_FIELDS = ("kind", "period", "orientation", "contrast", "mean", "phase", "velocity", "seed")


def spec_to_text(spec: tx.TextureSpec, image_file: str | None = None) -> str:
    parts = [f"{f}={getattr(spec, f)!r}" if f != "kind" else f"kind={spec.kind}" for f in _SPEC_FIELDS]
    if spec.kind == "image":
        if not image_file:
            raise ValueError("exporting an image texture needs image_dir= (to write its pixels)")
        parts.append(f"file={image_file}")
        parts.append(f"size={spec.size[0]!r},{spec.size[1]!r}")
    return " ".join(parts)


def text_to_spec(text: str, *, where: str, base_dir: str = ".") -> tx.TextureSpec:
    kv = {}
    for tok in text.split():
        if "=" not in tok:
            raise ValueError(f"{where}: texture attribute token {tok!r} is not key=value")
        k, v = tok.split("=", 1)
        kv[k] = v
    unknown = set(kv) - set(_SPEC_FIELDS) - {"file", "size"}
    if unknown:
        raise ValueError(f"{where}: unknown texture attribute(s) {sorted(unknown)}; "
                         f"allowed: {list(_SPEC_FIELDS) + ['file', 'size']}")
    kind = kv.get("kind", "constant")
    if kind == "image":
        if "file" not in kv:
            raise ValueError(f"{where}: kind=image needs file=PATH")
        size = tuple(float(x) for x in kv.get("size", "1,1").split(","))
        path = kv["file"] if os.path.isabs(kv["file"]) else os.path.join(base_dir, kv["file"])
        spec = tx.image(path, size=size, contrast=float(kv.get("contrast", 1.0)),
                        mean=float(kv.get("mean", 0.5)), velocity=float(kv.get("velocity", 0.0)))
        return spec
    args = {}
    for f in _SPEC_FIELDS[1:]:
        if f in kv:
            args[f] = int(kv[f]) if f == "seed" else float(kv[f])
    return tx.TextureSpec(kind, **args)


def _grey(rgba) -> float:
    r, g, b = float(rgba[0]), float(rgba[1]), float(rgba[2])
    return 0.299 * r + 0.587 * g + 0.114 * b


def load(source: str, *, capacity: Capacity | None = None, background: float = 0.5) -> Scene:
    """Build a ``Scene`` from an MJCF file path or XML string (see the module docstring)."""
    import mujoco

    base_dir = "."
    if os.path.isfile(source):
        base_dir = os.path.dirname(os.path.abspath(source))
        model = mujoco.MjModel.from_xml_path(source)
    else:
        if source.lstrip().startswith("<"):
            model = mujoco.MjModel.from_xml_string(source)
        else:
            raise ValueError(f"MJCF source {source[:80]!r} is neither a file nor an XML string")
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)

    texts = {}
    for i in range(model.ntext):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_TEXT, i) or ""
        if name.startswith(TEXT_PREFIX):
            adr = model.text_adr[i]
            raw = bytes(model.text_data[adr: adr + model.text_size[i]]).split(b"\0")[0]
            texts[name[len(TEXT_PREFIX):]] = raw.decode()

    def texture_of(g: int, gname: str) -> tx.TextureSpec:
        where = f"geom {gname!r}"
        if gname in texts:
            return text_to_spec(texts[gname], where=where, base_dir=base_dir)
        mat = model.geom_matid[g]
        if mat >= 0:
            tid = int(model.mat_texid[mat, 1]) if model.mat_texid.ndim == 2 else int(model.mat_texid[mat])
            if tid >= 0 and model.tex_type[tid] == 0:  # 2-D texture
                h, w, c = model.tex_height[tid], model.tex_width[tid], model.tex_nchannel[tid]
                adr = model.tex_adr[tid]
                pix = np.asarray(model.tex_data[adr: adr + h * w * c], np.float32).reshape(h, w, c) / 255.0
                grey = pix[..., :3] @ np.array([0.299, 0.587, 0.114], np.float32) if c >= 3 else pix[..., 0]
                rep = model.mat_texrepeat[mat]
                size = (1.0 / max(float(rep[0]), 1e-6), 1.0 / max(float(rep[1]), 1e-6))
                return tx.image(grey, size=size)
            return tx.constant(_grey(model.mat_rgba[mat]))
        return tx.constant(_grey(model.geom_rgba[g]))

    items = []
    for g in range(model.ngeom):
        gname = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
        typ = int(model.geom_type[g])
        pos = np.array(data.geom_xpos[g], np.float64)
        R = np.array(data.geom_xmat[g], np.float64).reshape(3, 3)
        size = np.array(model.geom_size[g], np.float64)
        vertical = abs(abs(R[2, 2]) - 1.0) < 1e-6
        items.append((gname, typ, pos, R, size, vertical, g))

    G = mujoco.mjtGeom
    need = dict(walls=0, boxes=0, cylinders=0, planes=0, spheres=0, quads=0)
    plan = []
    for gname, typ, pos, R, size, vertical, g in items:
        if typ == G.mjGEOM_PLANE:
            if vertical and size[0] <= 0 and size[1] <= 0:
                plan.append(("plane", g, gname, (pos[2],)))
                need["planes"] += 1
            else:
                hx = size[0] if size[0] > 0 else 100.0
                hy = size[1] if size[1] > 0 else 100.0
                plan.append(("quad", g, gname, (pos, R[:, 0], R[:, 1], (hx, hy))))
                need["quads"] += 1
        elif typ == G.mjGEOM_BOX:
            thin_axis = int(np.argmin(size))
            if size[thin_axis] <= THIN * 1.0001:
                others = [a for a in range(3) if a != thin_axis]
                ax_v = [a for a in others if abs(abs(R[2, a]) - 1.0) < 1e-6]
                if ax_v and abs(R[2, thin_axis]) < 1e-6:
                    a_len = [a for a in others if a != ax_v[0]][0]
                    d = R[:2, a_len] * size[a_len]
                    zc, hz = pos[2], size[ax_v[0]]
                    plan.append(("wall", g, gname, (pos[:2] - d, pos[:2] + d, (zc - hz, zc + hz))))
                    need["walls"] += 1
                else:
                    plan.append(("quad", g, gname, (pos, R[:, others[0]], R[:, others[1]],
                                                    (size[others[0]], size[others[1]]))))
                    need["quads"] += 1
            elif vertical:
                yaw = math.atan2(R[1, 0], R[0, 0])
                plan.append(("box", g, gname, (pos[:2], size[:2], yaw, (pos[2] - size[2], pos[2] + size[2]))))
                need["boxes"] += 1
            else:
                raise ValueError(f"geom {gname!r}: boxes must be rotated about z only "
                                 "(or be thinner than THIN to become a quad)")
        elif typ == G.mjGEOM_CYLINDER:
            if not vertical:
                raise ValueError(f"geom {gname!r}: cylinders must have a vertical axis")
            plan.append(("cylinder", g, gname, (pos[:2], size[0], (pos[2] - size[1], pos[2] + size[1]))))
            need["cylinders"] += 1
        elif typ == G.mjGEOM_SPHERE:
            plan.append(("sphere", g, gname, (pos, size[0])))
            need["spheres"] += 1
        else:
            raise ValueError(f"geom {gname!r}: type {G(typ).name[7:].lower()!r} is not supported "
                             "(allowed: plane, box, cylinder, sphere)")

    specs = {}
    for kind, g, gname, _ in plan:
        specs[g] = texture_of(g, gname)
    if capacity is None:
        n_tex = len({s.key for s in specs.values()})
        n_img = sum(s.kind == "image" for s in {s.key: s for s in specs.values()}.values())
        capacity = Capacity(**need, textures=max(n_tex, 1), images=n_img)
    b = SceneBuilder(capacity, background=background)
    for kind, g, gname, a in plan:
        t = specs[g]
        if kind == "plane":
            b.add_plane(a[0], texture=t)
        elif kind == "quad":
            b.add_quad(a[0], a[1], a[2], a[3], texture=t)
        elif kind == "wall":
            b.add_wall(a[0], a[1], z=a[2], texture=t)
        elif kind == "box":
            b.add_box(a[0], a[1], yaw=a[2], z=a[3], texture=t)
        elif kind == "cylinder":
            b.add_cylinder(a[0], a[1], z=a[2], texture=t)
        else:
            b.add_sphere(a[0], a[1], texture=t)
    return b.build()


def _quat_from_matrix(R: np.ndarray) -> np.ndarray:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, np.float64).reshape(-1))
    return q


def dump(scene: Scene, *, image_dir: str | None = None, model_name: str = "diffnav") -> str:
    """The MJCF XML of ``scene``'s valid primitives (see the module docstring)."""
    A = lambda a: np.asarray(a, np.float64)  # noqa: E731
    root = ET.Element("mujoco", model=model_name)
    ET.SubElement(root, "visual").append(ET.Element("global", offwidth="64", offheight="48"))
    asset = ET.SubElement(root, "asset")
    ET.SubElement(asset, "material", name="diffnav_default", rgba="0.5 0.5 0.5 1")
    world = ET.SubElement(root, "worldbody")
    custom = ET.SubElement(root, "custom")
    tex = scene.textures
    written: dict[int, str] = {}

    def tex_text(i: int) -> str:
        spec = tx.spec_of(tex, i)
        fname = None
        if spec.kind == "image":
            if image_dir is None:
                raise ValueError("exporting an image texture needs image_dir= (to write its pixels)")
            import cv2

            if i not in written:
                os.makedirs(image_dir, exist_ok=True)
                fname = os.path.join(image_dir, f"texture{i}.png")
                cv2.imwrite(fname, (np.clip(spec.image, 0, 1) * 255).astype(np.uint8))
                written[i] = fname
            fname = written[i]
        return spec_to_text(spec, fname)

    def f(v):
        return " ".join(f"{x:.9g}" for x in np.ravel(v))

    def geom(name, tex_id, **attrs):
        grey = float(np.asarray(tex.mean)[tex_id])
        ET.SubElement(world, "geom", name=name, material="diffnav_default",
                      rgba=f"{grey:.4g} {grey:.4g} {grey:.4g} 1", **attrs)
        ET.SubElement(custom, "text", name=TEXT_PREFIX + name, data=tex_text(int(tex_id)))

    w = scene.walls
    for i in np.flatnonzero(A(w.mask)):
        p0, p1, z = A(w.p0)[i], A(w.p1)[i], A(w.z)[i]
        c, d = (p0 + p1) / 2, p1 - p0
        yaw = math.atan2(d[1], d[0])
        geom(f"wall_{i}", A(w.tex)[i].astype(int), type="box",
             pos=f([c[0], c[1], (z[0] + z[1]) / 2]), euler=f([0, 0, math.degrees(yaw)]),
             size=f([np.linalg.norm(d) / 2, THIN, (z[1] - z[0]) / 2]))
    b = scene.boxes
    for i in np.flatnonzero(A(b.mask)):
        c, h, z = A(b.center)[i], A(b.half)[i], A(b.z)[i]
        geom(f"box_{i}", A(b.tex)[i].astype(int), type="box",
             pos=f([c[0], c[1], (z[0] + z[1]) / 2]), euler=f([0, 0, math.degrees(A(b.yaw)[i])]),
             size=f([h[0], h[1], (z[1] - z[0]) / 2]))
    cy = scene.cylinders
    for i in np.flatnonzero(A(cy.mask)):
        c, z = A(cy.center)[i], A(cy.z)[i]
        geom(f"cylinder_{i}", A(cy.tex)[i].astype(int), type="cylinder",
             pos=f([c[0], c[1], (z[0] + z[1]) / 2]), size=f([A(cy.radius)[i], (z[1] - z[0]) / 2]))
    pl = scene.planes
    for i in np.flatnonzero(A(pl.mask)):
        zp = A(pl.z)[i]  # MuJoCo planes are one-sided: a plane above z = 0 faces down
        geom(f"plane_{i}", A(pl.tex)[i].astype(int), type="plane", pos=f([0, 0, zp]),
             euler="180 0 0" if zp > 0 else "0 0 0", size="0 0 1")
    sp = scene.spheres
    for i in np.flatnonzero(A(sp.mask)):
        geom(f"sphere_{i}", A(sp.tex)[i].astype(int), type="sphere", pos=f(A(sp.center)[i]),
             size=f([A(sp.radius)[i]]))
    q = scene.quads
    for i in np.flatnonzero(A(q.mask)):
        au, av = A(q.axis_u)[i], A(q.axis_v)[i]
        R = np.stack([au, av, np.cross(au, av)], 1)
        h = A(q.half)[i]
        geom(f"quad_{i}", A(q.tex)[i].astype(int), type="box", pos=f(A(q.center)[i]),
             quat=f(_quat_from_matrix(R)), size=f([h[0], h[1], THIN]))
    if not len(custom):
        root.remove(custom)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")
