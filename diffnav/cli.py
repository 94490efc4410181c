"""The ``diffnav`` command line."""

from __future__ import annotations

import argparse
import math
import sys


def _render(a) -> int:
    import jax.numpy as jnp
    import numpy as np

    import rendering as R

    scene = R.worlds.build(a.world)
    cams = {
        "ring": R.Ring(),
        "pinhole": R.Pinhole(width=a.width, height=a.height),
        "lateral": R.lateral_pair(R.Pinhole(width=a.width, height=a.height)),
        "paraxial": R.paraxial_pair(0.02, R.Pinhole(width=a.width, height=a.height)),
    }
    cam = cams[a.camera]
    x0, y0, yaw0 = R.worlds.default_pose(a.world)
    x = x0 if a.x is None else a.x
    y = y0 if a.y is None else a.y
    yaw = math.degrees(yaw0) if a.yaw is None else a.yaw
    pose = jnp.array([x, y, math.radians(yaw)])
    out = R.render(scene, cam, pose, a.t)
    img = np.asarray(out.intensity)
    if img.ndim == 1:  # a ring: stretch to a strip
        img = np.repeat(img[None, :], 20, axis=0)
    elif img.ndim == 3:  # a rig: views side by side
        img = np.concatenate(list(img), axis=1)
    import cv2

    scale = max(1, 512 // img.shape[1])
    big = np.kron(np.clip(img, 0, 1), np.ones((scale, scale)))
    if not cv2.imwrite(a.out, (big * 255).astype(np.uint8)):
        print(f"error: could not write {a.out!r}", file=sys.stderr)
        return 2
    print(f"wrote {a.out} ({img.shape[1]}x{img.shape[0]} px view of {a.world!r} from "
          f"x={x}, y={y}, yaw={yaw} deg with the {a.camera} camera; "
          f"nearest object {float(np.min(np.asarray(out.depth))):.3f} m)")
    return 0


def _task(a) -> int:
    import json

    import tasks

    try:
        task = tasks.get(a.name)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"running {task.name}: {task.description}", file=sys.stderr, flush=True)
    res = task.run(quick=a.quick, seed=a.seed)
    if a.json:
        print(json.dumps({"task": res.task, "metrics": res.metrics, "checks": [c.as_dict() for c in res.checks],
                          "pass": res.passed, "seed": res.seed}, indent=2))
    else:
        print(res.summary())
    return 0 if res.passed else 1


def main(argv=None) -> int:
    from rendering.worlds import BUILDERS

    ap = argparse.ArgumentParser(prog="diffnav", description="Differentiable robot navigation by insect vision.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("render", help="render what a robot sees and write a picture")
    r.add_argument("--world", default="corridor", choices=sorted(BUILDERS), help="built-in world (default: corridor)")
    r.add_argument("--camera", default="pinhole", choices=["ring", "pinhole", "lateral", "paraxial"])
    r.add_argument("--x", type=float, default=None, help="robot x (m; default: a pose that sees the world)")
    r.add_argument("--y", type=float, default=None, help="robot y (m)")
    r.add_argument("--yaw", type=float, default=None, help="robot heading (deg, counter-clockwise)")
    r.add_argument("--t", type=float, default=0.0, help="time (s), for moving textures")
    r.add_argument("--width", type=int, default=64)
    r.add_argument("--height", type=int, default=48)
    r.add_argument("--out", default="view.png", help="output picture (default: view.png)")
    b = sub.add_parser("bench", help="benchmarks (ratios against a baseline in the same run)")
    b.add_argument("what", choices=["render", "flow", "rollout", "tune"])
    b.add_argument("rest", nargs=argparse.REMAINDER)
    t = sub.add_parser("task", help="run one of the paper's experiments and check it against the paper")
    t.add_argument("name", help="task name (see 'diffnav tasks')")
    t.add_argument("--quick", action="store_true", help="fewer robots and steps (about a minute)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    sub.add_parser("tasks", help="list the paper's experiments")
    a = ap.parse_args(argv)
    if a.cmd == "tasks":
        import tasks

        for name in tasks.list_tasks():
            print(f"{name:16s} {tasks.get(name).description}")
        return 0
    if a.cmd == "task":
        return _task(a)
    if a.cmd == "render":
        return _render(a)
    if a.cmd == "bench":
        import importlib

        return importlib.import_module(f"diffnav.bench.{a.what}").main(a.rest)
    return 1


if __name__ == "__main__":
    sys.exit(main())
