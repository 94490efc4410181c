"""An MP4 (OpenCV) of one robot's run: the world from above beside what the robot sees
(a forward pinhole view over its panoramic ring, bearings marked)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["write_video"]

_SIZE = 360  # px, the top-down panel (square)


def _views(scene, poses):
    import jax
    import jax.numpy as jnp

    import rendering as R

    cam, ring = R.Pinhole(width=240, height=180), R.Ring()

    @jax.jit
    def look(p):
        return R.render(scene, cam, p).intensity, R.render(scene, ring, p).intensity

    return [tuple(np.asarray(v) for v in look(jnp.asarray(p, jnp.float32))) for p in poses]


def _top(scene, xy, pose, lo, scale, collided):
    import cv2

    img = np.full((_SIZE, _SIZE, 3), 255, np.uint8)

    def px(p):
        return (int((p[0] - lo[0]) * scale), int(_SIZE - (p[1] - lo[1]) * scale))

    w = scene.walls
    for p0, p1, m in zip(np.asarray(w.p0), np.asarray(w.p1), np.asarray(w.mask)):
        if m:
            cv2.line(img, px(p0), px(p1), (40, 40, 40), 2)
    b = scene.boxes
    for c, h, yaw, m in zip(np.asarray(b.center), np.asarray(b.half), np.asarray(b.yaw), np.asarray(b.mask)):
        if m:
            Rm = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
            pts = np.array([px(c + q @ Rm.T) for q in np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * h], np.int32)
            cv2.fillPoly(img, [pts], (150, 150, 150))
    cy = scene.cylinders
    for c, r, m in zip(np.asarray(cy.center), np.asarray(cy.radius), np.asarray(cy.mask)):
        if m:
            cv2.circle(img, px(c), max(1, int(r * scale)), (150, 150, 150), -1)
    pts = np.array([px(p) for p in xy], np.int32)
    if len(pts) > 1:
        cv2.polylines(img, [pts], False, (200, 120, 30), 1)
    head = (pose[0] + 0.1 * math.cos(pose[2]), pose[1] + 0.1 * math.sin(pose[2]))
    colour = (40, 40, 220) if collided else (30, 150, 30)
    cv2.circle(img, px(pose), 5, colour, -1)
    cv2.line(img, px(pose), px(head), colour, 2)
    return img


def write_video(result, path: str, *, robot: int = 0, fps: float = 10.0, dt: float = 0.1) -> str:
    """Frames of robot ``robot``: the world from above and its views, one per step."""
    import cv2
    import jax

    from .render import ring_strip

    sig = result.signals
    pose = np.asarray(sig["pose"])[robot]
    if result.starts is not None:
        pose = np.concatenate([np.asarray(result.starts)[robot:robot + 1], pose])
    collided = np.asarray(sig["collided"])[robot] if "collided" in sig else np.zeros(len(pose), bool)
    collided = np.concatenate([[False], collided])[-len(pose):]
    scene = jax.tree_util.tree_map(lambda a: a[robot], result.worlds.scenes)
    lo, hi = pose[:, :2].min(0) - 0.5, pose[:, :2].max(0) + 0.5
    scale = _SIZE / float(max(hi - lo))
    views = _views(scene, pose)
    vw = 360
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), fps, (_SIZE + vw, _SIZE))
    if not writer.isOpened():
        raise OSError(f"OpenCV cannot write {path!r}")
    try:
        for k, (img, ring) in enumerate(views):
            top = _top(scene, pose[:k + 1, :2], pose[k], lo, scale, bool(collided[k]))
            cam = cv2.resize((np.clip(img, 0, 1) * 255).astype(np.uint8), (vw, vw * 3 // 4))
            right = np.full((_SIZE, vw, 3), 255, np.uint8)
            right[:vw * 3 // 4] = cv2.cvtColor(cam, cv2.COLOR_GRAY2BGR)
            right[vw * 3 // 4 + 10:vw * 3 // 4 + 60] = ring_strip(ring, vw, rows=28)
            frame = np.concatenate([top, right], axis=1)
            cv2.putText(frame, f"t = {k * dt:.1f} s", (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
            writer.write(frame)
    finally:
        writer.release()
    return path
