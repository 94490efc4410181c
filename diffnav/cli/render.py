"""``diffnav render``: what a robot sees from a pose in a built-in world, as a picture."""

from __future__ import annotations

import math
import os

import numpy as np

from ._common import UsageError, finite_float, positive_int

__all__ = ["EXTENSIONS", "add_parser", "command", "ring_strip"]

EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")


def add_parser(sub, worlds):
    r = sub.add_parser("render", help="render what a robot sees and write a picture")
    r.add_argument("--world", default="corridor", choices=sorted(worlds), help="built-in world (default: corridor)")
    r.add_argument("--camera", default="pinhole", choices=["ring", "pinhole", "lateral", "paraxial"])
    r.add_argument("--x", type=finite_float("--x"), default=None, help="robot x (m; default: a pose that sees the world)")
    r.add_argument("--y", type=finite_float("--y"), default=None, help="robot y (m)")
    r.add_argument("--yaw", type=finite_float("--yaw"), default=None, help="robot heading (deg, counter-clockwise)")
    r.add_argument("--t", type=finite_float("--t"), default=0.0, help="time (s), for moving textures")
    r.add_argument("--width", type=positive_int("--width"), default=320, help="pinhole width (px, default 320)")
    r.add_argument("--height", type=positive_int("--height"), default=240, help="pinhole height (px, default 240)")
    r.add_argument("--out", default="view.png", help=f"output picture ({', '.join(EXTENSIONS)}; default: view.png)")
    return r


def ring_strip(ring, width: int, *, rows: int = 40) -> np.ndarray:
    """A ring (N,) as a BGR strip ``width`` px wide with bearings marked below: the robot's
    back at both ends, then its left, its front in the middle, its right."""
    import cv2

    n = ring.shape[0]
    # ring index i is azimuth 2 pi i / n counter-clockwise from ahead; shown left to right
    # from behind (pi) through the left (pi/2), ahead (0) and the right (-pi/2) to behind
    az = math.pi - 2 * math.pi * (np.arange(width) + 0.5) / width
    idx = np.round((az % (2 * math.pi)) / (2 * math.pi) * n).astype(int) % n
    strip = (np.clip(np.asarray(ring)[idx], 0, 1) * 255).astype(np.uint8)
    out = np.full((rows + 22, width, 3), 255, np.uint8)
    out[:rows] = cv2.cvtColor(np.repeat(strip[None], rows, 0), cv2.COLOR_GRAY2BGR)
    for label, a in (("back", math.pi), ("left", math.pi / 2), ("front", 0.0), ("right", -math.pi / 2)):
        x = int(round((math.pi - a) / (2 * math.pi) * width))
        x = min(max(x, 0), width - 1)
        cv2.line(out, (x, rows), (x, rows + 6), (0, 0, 255), 1)
        tx = min(max(x - 4 * len(label), 0), width - 8 * len(label))
        cv2.putText(out, label, (tx, rows + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    return out


def command(a) -> int:
    import cv2
    import jax.numpy as jnp

    import rendering as R

    ext = os.path.splitext(a.out)[1].lower()
    if ext not in EXTENSIONS:
        raise UsageError(f"--out must end in one of {', '.join(EXTENSIONS)}, got {a.out!r}")
    scene = R.worlds.build(a.world)
    pin = R.Pinhole(width=a.width, height=a.height)
    cams = {"ring": R.Ring(), "pinhole": pin, "lateral": R.lateral_pair(pin), "paraxial": R.paraxial_pair(0.02, pin)}
    x0, y0, yaw0 = R.worlds.default_pose(a.world)
    x = x0 if a.x is None else a.x
    y = y0 if a.y is None else a.y
    yaw = math.degrees(yaw0) if a.yaw is None else a.yaw
    out = R.render(scene, cams[a.camera], jnp.array([x, y, math.radians(yaw)]), a.t)
    img = np.asarray(out.intensity)
    if img.ndim == 1:  # a ring: a strip with bearings
        pic = ring_strip(img, 720)
        size = f"{img.shape[0]}-unit ring"
    else:
        if img.ndim == 3:  # a rig: views side by side
            img = np.concatenate(list(img), axis=1)
        scale = max(1, 640 // img.shape[1])
        pic = (np.kron(np.clip(img, 0, 1), np.ones((scale, scale))) * 255).astype(np.uint8)
        size = f"{img.shape[1]}x{img.shape[0]} px"
    d = os.path.dirname(os.path.abspath(a.out))
    if not os.path.isdir(d) or not cv2.imwrite(a.out, pic):
        raise UsageError(f"--out {a.out!r} cannot be written")
    print(f"wrote {a.out} ({size} view of {a.world!r} from x={x}, y={y}, yaw={yaw} deg with the {a.camera} camera; "
          f"nearest object {float(np.min(np.asarray(out.depth))):.3f} m)")
    return 0
