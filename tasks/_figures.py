"""The tasks' own figures (matplotlib, imported only when a figure is drawn)."""

from __future__ import annotations

import math

import numpy as np


def plt():
    """``matplotlib.pyplot``, leaving the backend to the caller (the command line chooses
    Agg; a notebook keeps its inline backend, which shows the figures)."""
    import matplotlib.pyplot as p

    return p


def _time(sig, dt=0.1):
    return dt * np.arange(1, np.asarray(sig.pose).shape[1] + 1)


def lateral(result, *, title: str, width=None, ax=None):
    """Lateral position over time per robot (in widths when ``width`` (n,) is given)."""
    sig = result.signals
    y = np.asarray(sig.pose)[..., 1]
    label = "lateral position (m)"
    if width is not None:
        y = y / np.asarray(width)[:, None]
        label = "lateral position / width"
    fig = None
    if ax is None:
        fig, ax = plt().subplots(figsize=(6.5, 3.8))
    t = _time(sig)
    for i in range(y.shape[0]):
        ax.plot(t, y[i], lw=1.2, label=f"robot {i}" if y.shape[0] <= 8 else None)
    ax.axhline(0, color="0.4", lw=0.8, ls="--")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(label)
    ax.set_title(title, fontsize=10)
    if y.shape[0] <= 8:
        ax.legend(fontsize=7, ncol=2)
    if fig is not None:
        fig.tight_layout()
    return fig


def measured_vs_true(pairs: dict, *, title: str):
    """One panel per quantity: measured against true values, with the identity line."""
    p = plt()
    fig, axes = p.subplots(1, len(pairs), figsize=(4 * len(pairs), 3.6), squeeze=False)
    for ax, (name, (true, meas)) in zip(axes[0], pairs.items()):
        true, meas = np.ravel(true), np.ravel(meas)
        lo, hi = min(true.min(), meas.min()), max(true.max(), meas.max())
        pad = 0.05 * (hi - lo + 1e-9)
        ax.plot([lo - pad, hi + pad], [lo - pad, hi + pad], color="0.5", lw=0.8, ls="--")
        ax.plot(true, meas, "o", ms=5)
        ax.set_xlabel(f"true {name}")
        ax.set_ylabel(f"measured {name}")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def table(text: str, *, title: str):
    """A monospace text table as a figure (Table 1)."""
    lines = text.splitlines()
    fig = plt().figure(figsize=(0.11 * max(len(line) for line in lines) + 0.5, 0.3 * len(lines) + 0.8))
    ax = fig.add_axes((0, 0, 1, 1))  # an axes of its own: viewers (IPython) skip figures without
    ax.axis("off")
    ax.text(0.02, 0.98, title, va="top", fontsize=10, transform=ax.transAxes)
    ax.text(0.02, 0.9, text, va="top", family="monospace", fontsize=8, transform=ax.transAxes)
    return fig


def draw_scene(ax, scene) -> None:
    """Walls (lines), boxes (rectangles) and cylinders (circles) of one scene from above."""
    from matplotlib.patches import Circle, Polygon

    w = scene.walls
    for p0, p1, m in zip(np.asarray(w.p0), np.asarray(w.p1), np.asarray(w.mask)):
        if m:
            ax.plot([p0[0], p1[0]], [p0[1], p1[1]], color="0.2", lw=2)
    b = scene.boxes
    for c, h, yaw, m in zip(np.asarray(b.center), np.asarray(b.half), np.asarray(b.yaw), np.asarray(b.mask)):
        if m:
            R = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
            corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * h
            ax.add_patch(Polygon(c + corners @ R.T, closed=True, fc="0.6", ec="0.2"))
    cy = scene.cylinders
    for c, r, m in zip(np.asarray(cy.center), np.asarray(cy.radius), np.asarray(cy.mask)):
        if m:
            ax.add_patch(Circle(c, r, fc="0.6", ec="0.2"))
