"""The locust test of the peering rangefinder (Section 2; Sobel 1990, Wallace 1959).

A locust peers before it jumps and reads a target's range from the target's image motion
during the peer. Moved by the experimenter in phase with the peer (the same way, by a
fraction ``m`` of the peer's amplitude), the target moves less on the retina and is judged
farther, by ``1 / (1 - m)``; moved out of phase (``m < 0``), nearer. Here a camera peers
``baseline`` m to its left before the peering task's box and wall while the box moves
``m * baseline`` to the left too; each world's measured box range, divided by the same
world's range measured with a still box, is compared with ``1 / (1 - m)``. Open loop.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import rendering as R
from diffnav.robot import Bundle
from diffnav.vision import peering_range

from . import peering
from .base import OpenLoopTask, Ref, Worlds, check_flag, check_spreads, rng_from
from .surface import PeeringParams

MOTIONS = (-0.5, -0.25, 0.25, 0.5)  # the target's motion in units of the peer: + in phase


def _moved(scene: R.Scene, dy) -> R.Scene:
    """``scene`` with its box (box 0) moved ``dy`` m to the left (traced, differentiable)."""
    boxes = scene.boxes
    return dataclasses.replace(scene, boxes=dataclasses.replace(boxes, center=boxes.center.at[0, 1].add(dy)))


def _ranges(setup, params, scene, m):
    """Box-range maps with the box still and moving ``m`` peers, and the true depth.

    The three renders (before the peer; after it, the box still and moved) run one after
    another (``lax.map``: one compiled copy of the ray caster), and the two range readings
    are one vmapped ``peering_range``. Measured, one tuning step of 8 robots from an empty
    cache (``diffnav bench step --tasks locust``): compile 18.0 s, the step 0.50 s, cost
    1.87x the forward rollouts; with the renders vmapped 32.4 s, 0.77 s, 2.1x; with them
    apart 43.0 s, 0.65 s, 1.9x."""
    cam = setup.camera()
    b = params.peering.baseline
    scenes = jax.tree_util.tree_map(lambda *a: jnp.stack(a), scene, scene, _moved(scene, m * b))
    pose1 = jnp.stack([0.0, b, 0.0])  # after the peer: the camera moved to its left
    poses = jnp.stack([jnp.zeros(3), pose1, pose1])
    f0, still, moving = jax.lax.map(lambda a: R.render(a[0], cam, a[1]).intensity, (scenes, poses))
    kw = dict(baseline=b, focal=cam.focal, patch=setup.patch, iterations=setup.iterations, levels=setup.levels,
              blur=setup.blur)
    true = R.render_depth(scene, cam, jnp.zeros(3)).depth
    depth = jax.vmap(lambda f1: peering_range(f0, f1, **kw).depth)(jnp.stack([still, moving]))
    return depth[0], depth[1], true


@jax.jit
def _batch(setup, params, scenes, m):
    return jax.vmap(_ranges, (None, None, 0, 0))(setup, params, scenes, m)


class Locust(OpenLoopTask):
    name = "locust"
    description = "The locust test (Section 2): a target moved with the peer reads farther, against it nearer"
    reference = {"max_factor_error": Ref.at_most(0.05, "Section 2: range from the target's image motion, "
                                                      "factor 1 / (1 - m) (Sobel 1990)")}
    n_default, n_quick = 8, 4

    def __init__(self, *, motions=MOTIONS, box: float = 0.5, wall: float = 1.0, randomise: bool = False,
                 max_motion: float = 0.5, box_spread: float = 0.1):
        """``randomise``: each robot's box motion uniform within ``+-max_motion`` peers and
        its distance within ``+-box_spread`` m of ``box``, drawn from the key, so that each
        tuning iteration, and the validation, sees other targets; without it ``motions`` at
        ``box`` and 1.2 ``box`` (the reference's experiment)."""
        motions = tuple(float(m) for m in motions)
        if not motions or any(not (-0.8 <= m <= 0.8) for m in motions):
            raise ValueError(f"motions must be non-empty, each in [-0.8, 0.8] peers, got {motions}")
        self.motions, self.box, self.wall = motions, float(box), float(wall)
        self.randomise = check_flag("randomise", randomise)
        # the box at least 0.2 m from the camera and 0.1 m before the wall
        self.max_motion, self.box_spread = check_spreads(
            ("max_motion", max_motion, 0.8),
            ("box_spread", box_spread, max(round(min(self.box - 0.2, self.wall - 0.1 - self.box), 6), 0.0)))

    def worlds(self, key, n):
        """World i: the box ``box`` m (every other world 1.2x that) ahead, moving
        ``motions[i % len]`` peers (with ``randomise``: drawn from ``key``, see
        ``__init__``)."""
        if self.randomise:
            rng = rng_from(key)
            box = [float(b) for b in rng.uniform(self.box - self.box_spread, self.box + self.box_spread, n)]
            m = [float(v) for v in rng.uniform(-self.max_motion, self.max_motion, n)]
        else:
            box = [self.box * (1.0 if (i // len(self.motions)) % 2 == 0 else 1.2) for i in range(n)]
            m = [self.motions[i % len(self.motions)] for i in range(n)]
        return Worlds(R.stack([peering.box_before_wall(self.wall, b) for b in box]),
                      Bundle(box=jnp.asarray(box, jnp.float32), motion=jnp.asarray(m, jnp.float32)))

    def robot(self):
        """The peering rangefinder (128 x 96 px, two pyramid levels) with images low-passed
        1.5 px (at 64 x 48 px the box's texture was 2.7 px a period and, unfiltered, the
        judged ranges at m = 0.5 were 17 % short of 1 / (1 - m)), one peer (no pre-peers:
        the target's motion during the peer is the experiment). At 64 x 48 px and one
        level only two 8 px patches saw a 0.5 m box away from its silhouette and the
        gradient by the baseline was 15 / 0.7 / 19 % off central differences at 0.5 / 1 /
        2 cm; here 4.3 / 0.3 / 0.6 % (the worst factor error 2.8 -> 1.1 %; 0.8 % since the
        median took only the patches away from the box's silhouette, ``_interior``, and
        0.7 % as their mean: ``factors``)."""
        return (peering.PeeringRangefinder(width=128, height=96, iterations=8, levels=2, blur=1.5, step=1.0,
                                           prepeer=0.0),  # one peer: the target moves with it
                Bundle(peering=PeeringParams()))

    def simulate(self, setup, params, worlds, starts, key):
        still, moving, true = _batch(setup, params, worlds.scenes, worlds.info.motion)
        on = self._interior(setup, true, worlds.info.box)
        return Bundle(still=still, moving=moving, on_box=on, world=worlds.info, params=params)

    @staticmethod
    def _interior(setup, true, box):
        """(n, rows, cols) bool: the patches whose 3 x 3 patch neighbourhood sees the box's
        face (the true depth along the optical axis at each patch centre within 2 % of
        ``box``): away from its silhouette; in a world with none (a box beyond about
        0.9 m), the patches whose centre sees the face. A patch at the silhouette straddled
        the box and the wall behind, its coarse level's motion switched between the two,
        and the median (now the mean) over the box's patches jumped with it (the loss 2.27e-5 -> 2.05e-5
        between baselines 1e-5 m apart, random worlds: the gradient 25 % off at 1 cm, 444 %
        at 2 cm). A constant of the scene: no patch enters or leaves with the baseline."""
        cx, cy = peering.patch_centers(setup.height, setup.width, setup.patch)
        ix, iy = np.round(cx).astype(int), np.round(cy).astype(int)
        F = setup.focal
        x, y = ix - (setup.width - 1) / 2, iy - (setup.height - 1) / 2
        cos = F / np.sqrt(x[None, :] ** 2 + y[:, None] ** 2 + F * F)
        z = true[:, iy][:, :, ix] * jnp.asarray(cos, jnp.float32)[None]
        face = jnp.abs(z - box[:, None, None]) < 0.02 * box[:, None, None]
        r, c = face.shape[-2:]
        pad = jnp.pad(face, ((0, 0), (1, 1), (1, 1)), constant_values=False)
        inner = face
        for i in range(3):
            for j in range(3):
                inner &= pad[:, i:i + r, j:j + c]
        return jnp.where(jnp.any(inner, axis=(1, 2), keepdims=True), inner, face)

    def factors(self, signals):
        """(n,): each world's mean box range moving over its mean range still, over the
        patches away from the box's silhouette (``_interior``).

        The mean, not the median: the median's derivative switched from patch to patch as
        their ranges' order changed, a kink in the loss every few 1e-5 m of baseline
        (random worlds, 8 robots, 21 baselines within 1 % of 1 cm: the pathwise gradient
        -8.3e-3 to -2.3e-2, a standard deviation of 30 % of its mean, against 3 % with the
        mean). Without the silhouette's patches the mean is as accurate: the worst factor
        error 0.69 % against 0.81 % (the experiment), 1.00 % against 1.02 % (32 random
        worlds)."""
        on = signals.on_box.reshape(signals.on_box.shape[0], -1)
        count = jnp.maximum(jnp.sum(on, axis=1), 1)

        def mean(d):
            return jnp.sum(jnp.where(on, d.reshape(on.shape), 0.0), axis=1) / count

        return mean(signals.moving) / mean(signals.still)

    def predicted(self, signals):
        return 1.0 / (1.0 - signals.world.motion)

    def loss(self, signals):
        return jnp.mean((self.factors(signals) / self.predicted(signals) - 1.0) ** 2)

    def figure(self, result):
        """Judged range over the still target's against the target's motion, with 1 / (1 - m)."""
        from . import _figures

        s = result.signals
        m, f = np.asarray(s.world.motion), np.asarray(self.factors(s))
        fig, ax = _figures.plt().subplots(figsize=(5, 3.6))
        grid = np.linspace(min(m.min(), 0) - 0.05, max(m.max(), 0) + 0.05, 100)
        ax.plot(grid, 1 / (1 - grid), "k-", lw=1, label="1 / (1 - m): the changed image motion")
        ax.plot(m, f, "o", label="measured (mean over the box's patches)")
        ax.axhline(1, color="0.7", lw=0.5)
        ax.set_xlabel("target motion m (peers; + in phase, - out of phase)")
        ax.set_ylabel("judged range / range of a still target")
        ax.set_title("The locust test", fontsize=10)
        ax.legend(fontsize=8)
        fig.tight_layout()
        return fig

    def metrics(self, signals):
        f, p = self.factors(signals), self.predicted(signals)
        inphase = signals.world.motion > 0
        return {"max_factor_error": jnp.max(jnp.abs(f / p - 1.0)),
                "in_phase_reads_farther": jnp.all(jnp.where(inphase, f > 1.0, f < 1.0)).astype(jnp.float32)}
