"""Pictures of runs (matplotlib, off screen): the worlds from above with the robots'
paths, tuning's loss curves, and a task's own figure (or its metrics against the
reference when it has none)."""

from __future__ import annotations

import math

import numpy as np

from tasks._figures import draw_scene

__all__ = ["draw_scene", "loss_curve", "metrics_figure", "save_task_figure", "top_down"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _world(scenes, i):
    import jax

    return jax.tree_util.tree_map(lambda a: np.asarray(a)[i], scenes)


def _limits(scene, xy, *, pad: float = 0.3, reach: float = 1.5):
    """Axis limits: the path's box padded by ``pad`` m, grown to take in the walls and
    objects within ``reach`` m of it (a corridor's walls beside a short path)."""
    lo, hi = xy.min(0) - pad, xy.max(0) + pad
    pts = []
    w = scene.walls
    for p0, p1, m in zip(np.asarray(w.p0), np.asarray(w.p1), np.asarray(w.mask)):
        if m:
            pts.append(p0 + np.linspace(0, 1, 200)[:, None] * (p1 - p0))
    for kind in (scene.boxes, scene.cylinders):
        c, m = np.asarray(kind.center), np.asarray(kind.mask)
        if m.any():
            pts.append(c[m])
    if pts:
        pts = np.concatenate(pts)
        near = (pts[:, 0] >= lo[0]) & (pts[:, 0] <= hi[0]) & (pts[:, 1] >= lo[1] - reach) & (pts[:, 1] <= hi[1] + reach)
        if near.any():
            lo = np.minimum(lo, pts[near].min(0) - 0.05)
            hi = np.maximum(hi, pts[near].max(0) + 0.05)
    return lo, hi


def top_down(result, path: str, *, max_panels: int = 6) -> str | None:
    """One panel per robot (up to ``max_panels``): its world from above, its path (or, for
    open-loop tasks, its camera pose), start marked, a collision marked in red."""
    if result.worlds is None:
        return None
    plt = _plt()
    sig = result.signals
    pose = np.asarray(sig["pose"]) if "pose" in sig else None
    starts = np.asarray(result.starts) if result.starts is not None else None
    n = min(max_panels, (pose if pose is not None else starts).shape[0])
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    for i, ax in enumerate(axes.flat):
        if i >= n:
            ax.axis("off")
            continue
        draw_scene(ax, _world(result.worlds.scenes, i))
        if pose is not None:
            xy = pose[i, :, :2]
            if starts is not None:
                xy = np.concatenate([starts[i:i + 1, :2], xy])
            ax.plot(xy[:, 0], xy[:, 1], color="tab:blue", lw=1.5)
            ax.plot(xy[0, 0], xy[0, 1], "o", color="tab:green", ms=5, label="start")
            if "collided" in sig and bool(np.asarray(sig["collided"])[i, -1]):
                ax.plot(xy[-1, 0], xy[-1, 1], "x", color="tab:red", ms=10, mew=2, label="collision")
            lo, hi = _limits(_world(result.worlds.scenes, i), xy)
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
        elif starts is not None:
            x, y, yaw = starts[i]
            ax.annotate("", (x + 0.2 * math.cos(yaw), y + 0.2 * math.sin(yaw)), (x, y),
                        arrowprops=dict(arrowstyle="->", color="tab:blue"))
            ax.set_xlim(x - 1.5, x + 1.5)
            ax.set_ylim(y - 1.5, y + 1.5)
        ax.set_aspect("equal", adjustable="box")
        ax.set_title(f"robot {i}", fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    fig.suptitle(f"{result.task}: from above (seed {result.seed})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def metrics_figure(result):
    """Each checked metric against its allowed range (a task without a figure of its own)."""
    plt = _plt()
    checks = result.checks
    fig, ax = plt.subplots(figsize=(7, 0.5 + 0.55 * len(checks)))
    for k, c in enumerate(checks):
        ax.barh(k, c.measured, color="tab:green" if c.passed else "tab:red")
        ax.text(c.measured, k, f"  {c.measured:.4g} (allowed {c.allowed})", va="center", fontsize=8)
    ax.set_yticks(range(len(checks)), [c.name for c in checks], fontsize=8)
    ax.set_title(f"{result.task}: {'PASS' if result.passed else 'FAIL'}")
    fig.tight_layout()
    return fig


def save_task_figure(task, result, path: str) -> str:
    """The task's own figure (``task.figure(result)``), else ``metrics_figure``."""
    plt = _plt()
    fig = task.figure(result) or metrics_figure(result)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def loss_curve(history: dict, path: str, *, title: str = "", start: float | None = None) -> str:
    """Training loss per iteration and the validation loss where it was measured (log y);
    ``start``: the validation loss before tuning (iteration 0)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    loss = np.asarray(history["loss"], float)
    it = np.arange(1, len(loss) + 1)
    ax.plot(it, loss, color="tab:blue", lw=1, alpha=0.7, label="training loss (this iteration's worlds)")
    val = np.asarray(history["val_loss"], float)
    ok = np.isfinite(val)
    vi, vv = it[ok], val[ok]
    if start is not None:
        vi, vv = np.concatenate([[0], vi]), np.concatenate([[start], vv])
    ax.plot(vi, vv, "o-", color="tab:orange", ms=3, label="validation loss")
    skipped = np.asarray(history.get("skipped", []), bool)
    if skipped.any():
        ax.plot(it[skipped], np.where(np.isfinite(loss[skipped]), loss[skipped], np.nan), "x", color="tab:red",
                label="skipped step (gradient not finite)")
    rescaled = np.asarray(history.get("rescaled", []), bool)
    if rescaled.any():
        ax.plot(it[rescaled], loss[rescaled], "^", color="tab:purple", ms=4, label="gradient burst, scaled down")
    return _finish(fig, ax, path, loss, "iteration", "loss", title)


def _finish(fig, ax, path, y, xlabel, ylabel, title) -> str:
    """Log y if every finite ``y`` is positive, the labels and legend; saved to ``path``."""
    y = np.asarray(y, float)
    if np.all(y[np.isfinite(y)] > 0):
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path


def search_curve(history: dict, path: str, *, title: str = "", start: float | None = None) -> str:
    """A search's validation loss at each point and the best so far (log y); ``start``:
    the start's (point 0)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    val = np.asarray(history["val_loss"], float)
    i = np.arange(1, len(val) + 1)
    ax.plot(i, val, ".", color="tab:blue", ms=4, label="validation loss at the point")
    run = np.minimum.accumulate(np.concatenate([[start if start is not None else np.inf], val]))
    ax.plot(np.arange(len(run)), run, "-", color="tab:orange", drawstyle="steps-post", label="best so far")
    return _finish(fig, ax, path, val, "point", "validation loss", title)
