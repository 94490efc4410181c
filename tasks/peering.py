"""The peering rangefinder (Section 2, Fig. 1): a range map from a camera's sideways peer.

A level pinhole peers ``baseline`` m to its left in front of a textured box standing
before a textured wall; each patch's image motion gives its range. Reference: the wall's
and the box's median ranges within 10 % (patches of 8 px, 1 cm baseline). Open loop.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

import rendering as R
from diffnav.robot import Bundle
from diffnav.vision import patch_centers, peering_range

from .base import OpenLoopTask, Ref, Worlds
from .surface import PeeringParams

CAPACITY = R.Capacity(walls=0, boxes=1, cylinders=0, planes=0, spheres=0, quads=1, textures=2)


@dataclasses.dataclass(frozen=True)
class PeeringRangefinder:
    """The open-loop setup: a level pinhole and the patch I2A's ``patch``, ``iterations``
    and low-pass ``blur`` (px, ``peering_range``'s prefilter)."""

    width: int = 64
    height: int = 48
    fov_deg: float = 70.0
    patch: int = 8
    iterations: int = 3
    blur: float = 1.5

    def camera(self) -> R.Pinhole:
        return R.Pinhole(width=self.width, height=self.height, fov=math.radians(self.fov_deg))


jax.tree_util.register_static(PeeringRangefinder)


def world(wall: float = 1.0, box: float = 0.5) -> R.Scene:
    """A wall ``wall`` m ahead and a box (its face ``box`` m ahead) to the camera's left."""
    b = R.SceneBuilder(CAPACITY)
    b.add_plane_at(wall, half_size=(3, 3), texture=R.textures.noise(0.08, seed=1))
    b.add_box((box + 0.05, 0.2), (0.05, 0.12), z=(0.0, 0.4), texture=R.textures.noise(0.03, seed=2))
    return b.build()


def _map(setup, params, scene):
    cam = setup.camera()
    b = params.peering.baseline
    f0 = R.render(scene, cam, jnp.zeros(3)).intensity
    f1 = R.render(scene, cam, jnp.stack([0.0, b, 0.0])).intensity
    true = R.render_depth(scene, cam, jnp.zeros(3)).depth
    rm = peering_range(f0, f1, baseline=b, focal=cam.focal, patch=setup.patch, iterations=setup.iterations,
                       blur=setup.blur)
    return rm.depth, rm.confidence, true


@jax.jit
def _batch(setup, params, scenes):
    return jax.vmap(_map, (None, None, 0))(setup, params, scenes)


class Peering(OpenLoopTask):
    name = "peering"
    description = "Peering rangefinder (Fig. 1): a range map separating a near box from the wall behind"
    reference = {"wall_range_error": Ref.at_most(0.10, "Section 2: range from image motion"),
                 "box_range_error": Ref.at_most(0.10, "the near object")}
    n_default, n_quick = 2, 1

    def __init__(self, *, walls=(1.0, 1.2), boxes=(0.5, 0.6)):
        self.walls, self.boxes = tuple(walls), tuple(boxes)

    def worlds(self, key, n):
        w = [self.walls[i % len(self.walls)] for i in range(n)]
        bx = [self.boxes[i % len(self.boxes)] for i in range(n)]
        return Worlds(R.stack([world(a, b) for a, b in zip(w, bx)]),
                      Bundle(wall=jnp.asarray(w, jnp.float32), box=jnp.asarray(bx, jnp.float32)))

    def robot(self):
        return PeeringRangefinder(), Bundle(peering=PeeringParams())

    def simulate(self, setup, params, worlds, starts, key):
        depth, conf, true = _batch(setup, params, worlds.scenes)
        # the true depth (along the optical axis, as peering measures it) at each patch's
        # centre: the rendered Euclidean range times the ray's cosine to the axis
        cx, cy = patch_centers(setup.height, setup.width, setup.patch)
        ix, iy = np.round(cx).astype(int), np.round(cy).astype(int)
        F = float(setup.camera().focal)
        x, y = ix - (setup.width - 1) / 2, iy - (setup.height - 1) / 2
        cos = F / np.sqrt(x[None, :] ** 2 + y[:, None] ** 2 + F * F)
        true_p = true[:, iy][:, :, ix] * jnp.asarray(cos, jnp.float32)[None]
        return Bundle(depth=depth, confidence=conf, true_depth=true_p, world=worlds.info, params=params)

    def _errors(self, signals):
        rel = jnp.abs(signals.depth - signals.true_depth) / signals.true_depth
        out = {}
        for name in ("wall", "box"):
            d = signals.world[name][:, None, None]
            on = jnp.abs(signals.true_depth - d) < 0.02 * d  # patches whose centre sees it
            out[name] = jnp.nanmedian(jnp.where(on, rel, jnp.nan).reshape(rel.shape[0], -1), axis=1)
        return out

    def loss(self, signals):
        rel = (signals.depth - signals.true_depth) / signals.true_depth
        return jnp.mean(jnp.minimum(rel**2, 1.0))

    def figure(self, result):
        """Fig. 1: the range map of robot 0 beside the true one; confidence below."""
        import numpy as np

        from . import _figures

        s = result.signals
        fig, axes = _figures.plt().subplots(1, 3, figsize=(12, 3.6))
        true = np.asarray(s.true_depth)[0]
        lo, hi = float(true.min()), float(true.max())
        for ax, img, name in zip(axes, (np.asarray(s.depth)[0], true, np.asarray(s.confidence)[0]),
                                 ("measured range (m)", "true range (m)", "confidence")):
            im = ax.imshow(img, vmin=lo if "range" in name else None, vmax=hi if "range" in name else None)
            ax.set_title(name, fontsize=9)
            fig.colorbar(im, ax=ax, fraction=0.046)
        fig.suptitle("Peering rangefinder (Fig. 1)", fontsize=10)
        fig.tight_layout()
        return fig

    def metrics(self, signals):
        e = self._errors(signals)
        return {"wall_range_error": jnp.nanmax(e["wall"]), "box_range_error": jnp.nanmax(e["box"])}
