"""The peering rangefinder (Section 2, Fig. 1): a range map from a camera's sideways peer.

A level pinhole peers ``baseline`` m to its left before six textured panels at 0.3, 0.5,
0.8, 1.2, 2 and 3 m (a 3 x 2 layout, in a random order per world) with a textureless
wall far behind the band above them; each patch's image motion gives its range, coarse
to fine (motions from 6 px at 0.3 m to 0.6 px at 3 m with the 2 cm default). Virtual
peering (two paraxial views ``baseline`` apart at once) measures the same map. Each
panel's noise texture is 3.5 to 6 px a period at its distance (texture the camera
resolves; a 3 cm texture at 3 m would be 0.9 px a period: no texture at this size).
Reference: the median range error within 3 % at every distance, by both methods; the
confidence on the textureless wall under a twentieth of the panels'. Open loop.

Finer texture (``periods``): with a single peer (``PeeringRangefinder(prepeer=0)``,
measured, 4 worlds, blur 0.7 / 1.0) 3 px a period holds (worst 2.4 / 1.7 %); at 2.5 px
the 9 px motion of the 0.3 m panel and the 1.2 m panel fail (190-250 %, 40-75 %) and at
1.8 px all but 0.5 and 2 m fail: a texture of a few pixels a period moved by several
periods matches at many shifts, and the pyramid's coarse levels, where it is blurred
away, cannot choose. The default setup samples the peer on the way (pre-peers at a
ninth and a third of the baseline, each started from the last): 2.5 and 1.8 px a period
hold within 2.4 % at every distance (``PeeringRangefinder``).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

import rendering as R
from rendering.checks import to_device
from diffnav.robot import Bundle
from diffnav.vision import patch_centers, peering_range, virtual_peering

from .base import OpenLoopTask, Ref, Worlds, rng_from
from .surface import PeeringParams

DISTANCES = (0.3, 0.5, 0.8, 1.2, 2.0, 3.0)  # m: the panels'
BACKGROUND = 6.0  # m: the textureless wall behind
CAPACITY = R.Capacity(walls=0, boxes=6, cylinders=0, planes=0, spheres=0, quads=1, textures=7)
BOX_CAPACITY = R.Capacity(walls=0, boxes=1, cylinders=0, planes=0, spheres=0, quads=1, textures=2)


@dataclasses.dataclass(frozen=True)
class PeeringRangefinder:
    """The open-loop setup: a level pinhole (``width`` x ``height`` px, ``fov_deg``) and
    ``peering_range``'s ``patch``, ``iterations``, pyramid ``levels``, low-pass ``blur``
    (px) and I2A reference ``step`` (px).

    Measured over the six panels (texture 3 to 5 px a period), median errors worst over
    the distances: 128 x 96 px, 2 cm, 3 levels, blur 0.7: 1.3 % (5 px a period) and 2.5 %
    (3 px); one level fails at 0.3 m (6 px of motion: 300 %+), four levels at 3 cm fail at
    3 m (the coarsest level's estimate is lost: 90 %); 1 cm: 3.5-4 % at 2 and 3 m (0.3 to
    0.6 px of motion). Those were single peers (``prepeer=0``). **Pre-peers** (the
    default): the camera also samples its peer at ``baseline / prepeer**j`` for j =
    ``prepeers``, ..., 1; the shortest runs ``prepeer_levels`` pyramid levels from zero
    (0: ``levels``), each longer one (and the full peer) one level started from the last
    motion times ``prepeer``, so each interpolation starts within a fraction of a pixel
    and no coarse level, where fine texture is blurred away, has to choose among
    aliases. The default 3 cm peer, sampled at 1/9 and 1/3 of it: at most 1 px of
    motion at 0.3 m to begin with (one level reaches 2 ``iterations`` ``step``s: 1.5
    px; raise ``prepeers`` or ``prepeer_levels`` for longer peers or nearer things).
    Measured, three seeds' 4 worlds, worst median error by peering / virtual peering:
    texture 3.5-6 px a period 1.3 / 1.2, 1.6 / 1.8, 1.1 / 1.0 % (one peer, 4 levels:
    1.3 / 1.9 / 1.5 %); 2.5 px 1.2 / 1.1, 1.7 / 1.1, 1.7 / 1.5 %; 1.8 px 1.2 / 1.5,
    2.4 / 1.3, 1.5 / 1.2 % (one peer: the 0.3 and 0.5 m panels 19x and 199x off; one
    pre-peer of a third, at 4 levels: 4.4 % and virtual peering lost, its coarse levels
    sent patches astray); 39 ms a frame with 16 worlds against 57 ms for one 4-level
    peer (one-level interpolations are cheaper than a pyramid)."""

    width: int = 128
    height: int = 96
    fov_deg: float = 70.0
    patch: int = 8
    iterations: int = 3
    levels: int = 4
    blur: float = 0.7
    step: float = 0.25  # I2A's reference shift (px): small against the texture's period
    prepeer: float = 3.0  # 0: one peer; > 1: pre-peers of baseline / prepeer**j (see above)
    prepeers: int = 2  # how many pre-peers (baseline / prepeer, ..., / prepeer**prepeers)
    prepeer_levels: int = 1  # pyramid levels of the shortest pre-peer (0: ``levels``)

    def __post_init__(self):
        p = self.prepeer
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not (p == 0 or 1 < p <= 100):
            raise ValueError(f"prepeer must be 0 (one peer) or a number in (1, 100], got {p!r}")
        for name, v, lo in (("prepeers", self.prepeers, 1), ("prepeer_levels", self.prepeer_levels, 0)):
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= 8:
                raise ValueError(f"{name} must be an integer in [{lo}, 8], got {v!r}")

    def camera(self) -> R.Pinhole:
        return R.Pinhole(width=self.width, height=self.height, fov=math.radians(self.fov_deg))

    @property
    def focal(self) -> float:
        return (self.width / 2) / math.tan(math.radians(self.fov_deg) / 2)


jax.tree_util.register_static(PeeringRangefinder)


def panels(distances=DISTANCES, *, focal: float, vfov: float, periods=None, seed: int = 0) -> R.Scene:
    """Six panels at ``distances`` (m; row-major in a 3 x 2 layout filling the width of a
    70 deg camera at the origin looking along +x), each with noise of ``periods[i]`` px a
    period at ``focal`` px (default 4), the top row reaching 0.7 of the vertical half
    field ``vfov`` (rad) above the camera (0.15 m), the rest of the view the textureless
    wall ``BACKGROUND`` m ahead."""
    if len(distances) != 6:
        raise ValueError(f"distances must hold 6 panel distances, got {len(distances)}")
    periods = [4.0] * 6 if periods is None else list(periods)
    b = R.SceneBuilder(CAPACITY)
    b.add_plane_at(BACKGROUND, half_size=(10, 10), texture=R.textures.constant(0.5))
    col = math.radians(70.0 / 3)
    for i, (z, per) in enumerate(zip(distances, periods)):
        r, c = divmod(i, 3)
        az = (c - 1) * col
        hy = z * math.tan(col / 2) / math.cos(az) ** 2
        height = (0.15, 0.15 + z * math.tan(0.7 * vfov)) if r == 0 else (0.15 - z * math.tan(1.2 * vfov), 0.15)
        b.add_box((z + 0.01, z * math.tan(az)), (0.01, hy), z=height,
                  texture=R.textures.noise(per * z / focal, seed=seed + i))
    return b.build()


def box_before_wall(wall: float = 1.0, box: float = 0.5) -> R.Scene:
    """A wall ``wall`` m ahead and a box (its face ``box`` m ahead) to the camera's left
    (the locust test's scene)."""
    b = R.SceneBuilder(BOX_CAPACITY)
    b.add_plane_at(wall, half_size=(3, 3), texture=R.textures.noise(0.08, seed=1))
    b.add_box((box + 0.05, 0.2), (0.05, 0.12), z=(0.0, 0.4), texture=R.textures.noise(0.03, seed=2))
    return b.build()


def _offsets(setup) -> list[float]:
    """The pre-peers' fractions of the baseline, shortest first (none for one peer)."""
    if setup.prepeer <= 1:
        return []
    return [setup.prepeer ** -j for j in range(setup.prepeers, 0, -1)]


def _chain(setup, kw, b, views, f0, f1):
    """The range map of reference ``f0`` against ``f1`` (``b`` apart), with the setup's
    pre-peers: ``views[j]`` is the view ``_offsets(setup)[j] * b`` from the reference; the
    shortest pre-peer runs ``prepeer_levels`` levels from zero, each longer one (and the
    full peer) one level, started from the previous motion times ``prepeer``."""
    if setup.prepeer <= 1:
        return peering_range(f0, f1, **kw)
    k = setup.prepeer
    motion, levels = None, setup.prepeer_levels or setup.levels
    for t, f in zip(_offsets(setup) + [1.0], list(views) + [f1]):  # baselines b / k**n, ..., b / k, b
        est = peering_range(f0, f, **{**kw, "baseline": b * t, "levels": levels},
                            initial=None if motion is None else motion * k)
        motion, levels = est.motion, 1
    return est


def _map(setup, params, scene):
    cam = setup.camera()
    b = params.peering.baseline
    kw = dict(baseline=b, focal=cam.focal, patch=setup.patch, iterations=setup.iterations, levels=setup.levels,
              blur=setup.blur, step=setup.step)
    ts = _offsets(setup)
    n = len(ts)
    # every view is the pinhole moved sideways: per chain, its reference, its peer and
    # the pre-peers on the way; peering from 0 to b, virtual peering from the right view
    # (-b / 2, the reference) to the left one (b / 2), its pre-peers between them (a
    # multi-view rig). Rendered one after another (``render_each``: one compiled copy of
    # the ray caster for all 2 n + 4 views). Measured, one tuning step of 8 robots from an
    # empty cache (``diffnav bench step --tasks peering``): compile 13.8 s against 36-57 s
    # with a render per view, cost 2.03x against 1.84x the forward rollouts (the step
    # 0.44 s against 0.39 s). The two chains of range maps one after the other as well
    # (lax.map) compiled slower and ran 1.8x slower: 18.5 s, 0.78 s a step.
    ys = jnp.stack([jnp.zeros_like(b), b] + [t * b for t in ts] + [-b / 2, b / 2] + [(t - 0.5) * b for t in ts])
    views = R.render_each(scene, cam, jnp.stack([jnp.zeros_like(ys), ys, jnp.zeros_like(ys)], axis=-1)).intensity
    views = views.reshape(2, n + 2, *views.shape[1:])  # (chain, [reference, peer, pre-peers...], H, W)
    peer, virt = (_chain(setup, kw, b, v[2:], v[0], v[1]) for v in views)
    true = R.render_depth(scene, cam, jnp.zeros(3)).depth
    return peer.depth, peer.confidence, virt.depth, virt.confidence, true


def _edge_distance(true, iy, ix, patch: int):
    """(n, rows, cols): each patch centre's horizontal distance (px) to the nearest
    occlusion edge (a step of more than 2 % in the true range between neighbouring
    pixels) within its window's rows; the image's width where there is none. A constant
    of the scene: the reference view does not move with the baseline."""
    w = true.shape[-1]
    jump = jnp.abs(jnp.diff(true, axis=-1)) > 0.02 * jnp.minimum(true[..., 1:], true[..., :-1])  # (n, H, W-1)
    rows = np.clip(iy[:, None] + np.arange(-(patch // 2), patch - patch // 2)[None], 0, true.shape[-2] - 1)
    band = jnp.any(jump[:, rows], axis=2)  # (n, rows, W-1)
    gap = np.abs(np.arange(w - 1)[None, :] + 0.5 - ix[:, None])  # (cols, W-1)
    return jnp.min(jnp.where(band[:, :, None, :], jnp.asarray(gap, jnp.float32)[None, None], float(w)), axis=-1)


@jax.jit
def _batch(setup, params, scenes):
    return jax.vmap(_map, (None, None, 0))(setup, params, scenes)


class Peering(OpenLoopTask):
    name = "peering"
    description = "Peering rangefinder (Fig. 1): a range map of panels from 0.3 to 3 m, peering and virtual peering"
    reference = {"range_error": Ref.at_most(0.03, "Section 2: range from image motion (issue 14: 3 % at every "
                                                  "distance from 0.3 to 3 m)"),
                 "virtual_range_error": Ref.at_most(0.03, "virtual peering: the same map from two views at once"),
                 "textureless_confidence": Ref.at_most(0.05, "no texture, no range: the confidence falls")}
    n_default, n_quick = 4, 1

    def __init__(self, *, distances=DISTANCES, periods=(3.5, 6.0)):
        self.distances = tuple(float(d) for d in distances)
        if len(self.distances) != 6 or not all(0.2 <= d <= 4.0 for d in self.distances):
            raise ValueError(f"distances must be 6 panel distances in [0.2, 4] m, got {self.distances}")
        lo, hi = (float(p) for p in periods)
        if not 1.0 <= lo <= hi <= 20.0:
            raise ValueError(f"periods must be (low, high) px a period with 1 <= low <= high <= 20, got {periods}")
        self.periods = (lo, hi)

    def worlds(self, key, n):
        """World i: the distances in a random order (world 0: as given), texture periods
        uniform in ``periods`` px, random texture seeds."""
        setup = self.robot()[0]
        vfov = math.atan((setup.height / 2) / setup.focal)
        rng = rng_from(key)
        scenes, order = [], []
        for i in range(n):
            d = np.asarray(self.distances) if i == 0 else rng.permutation(self.distances)
            order.append(d)
            scenes.append(panels(tuple(d), focal=setup.focal, vfov=vfov, periods=rng.uniform(*self.periods, 6),
                                 seed=int(rng.integers(0, 10**6))))
        return Worlds(R.stack(scenes), Bundle(distances=to_device(np.stack(order), np.float32)))

    def robot(self):
        return PeeringRangefinder(), Bundle(peering=PeeringParams(baseline=0.03))

    def simulate(self, setup, params, worlds, starts, key):
        depth, conf, vdepth, vconf, true = _batch(setup, params, worlds.scenes)
        # the true depth (along the optical axis, as peering measures it) at each patch's
        # centre: the rendered Euclidean range times the ray's cosine to the axis
        cx, cy = patch_centers(setup.height, setup.width, setup.patch)
        ix, iy = np.round(cx).astype(int), np.round(cy).astype(int)
        F = setup.focal
        x, y = ix - (setup.width - 1) / 2, iy - (setup.height - 1) / 2
        cos = F / np.sqrt(x[None, :] ** 2 + y[:, None] ** 2 + F * F)
        true_p = true[:, iy][:, :, ix] * jnp.asarray(cos, jnp.float32)[None]
        return Bundle(depth=depth, confidence=conf, virtual_depth=vdepth, virtual_confidence=vconf,
                      true_depth=true_p, edge_clearance=self._edge_clearance(setup, params, true, true_p, iy, ix),
                      world=worlds.info, params=params)

    @staticmethod
    def _edge_clearance(setup, params, true, true_p, iy, ix):
        """(n, rows, cols), in patch widths: how far the nearest occlusion edge lies beyond
        each patch's own image motion (``focal * baseline / depth``) in the setup that made
        the maps."""
        motion = setup.focal * params.peering.baseline / true_p
        return (_edge_distance(true, iy, ix, setup.patch) - motion) / setup.patch

    def errors(self, signals, depth=None):
        """(n, 6): each world's median relative range error over the patches whose centre
        sees each of ``DISTANCES``' panels (``depth``: default the peering map)."""
        depth = signals.depth if depth is None else depth
        rel = jnp.abs(depth - signals.true_depth) / signals.true_depth
        d = jnp.asarray(sorted(self.distances), jnp.float32)[None, :, None, None]
        on = jnp.abs(signals.true_depth[:, None] - d) < 0.02 * d  # (n, 6, rows, cols)
        return jnp.nanmedian(jnp.where(on, rel[:, None], jnp.nan).reshape(*on.shape[:2], -1), axis=2)

    def _panels(self, signals):
        return signals.true_depth < 0.5 * (max(self.distances) + BACKGROUND)

    def _interior(self, signals):
        """Panel patches whose 3 x 3 patch neighbourhood sees the same panel (within 2 %
        of its depth): away from occlusion edges. (n, rows, cols) bool."""
        d = signals.true_depth
        r, c = d.shape[-2:]
        pad = jnp.pad(d, ((0, 0), (1, 1), (1, 1)), mode="edge")
        same = jnp.ones(d.shape, bool)
        for i in range(3):
            for j in range(3):
                same &= jnp.abs(pad[:, i:i + r, j:j + c] - d) < 0.02 * d
        return self._panels(signals) & same

    def loss(self, signals):
        """Mean squared relative range error (each capped at 1) over the panels' interior
        patches (``_interior``). Patches straddling an occlusion edge are left out: their
        estimate changes abruptly with the baseline (the pinhole's silhouettes cross pixel
        centres), so with them the loss had jumps a gradient cannot see (measured, one
        world, baseline 3 cm: central difference 3.76, gradient 0.28; without them, with
        ``flow_field``'s coarse levels median-filtered and 0.25 px reference steps, 4
        worlds agree within 2 % from 1 to 5 cm: ``tests/test_gradients.py``)."""
        rel = (signals.depth - signals.true_depth) / signals.true_depth
        w = self._weight(signals)
        return jnp.sum(w * jnp.minimum(rel**2, 1.0)) / jnp.maximum(jnp.sum(w), 1e-6)

    def _weight(self, signals):
        """Each interior patch's weight in the loss: 1 where the nearest occlusion edge
        lies farther than the patch's image motion (``focal * baseline / depth``) plus two
        patch widths, falling linearly to 0 at one (``edge_clearance``; continuous in the
        baseline: no patch enters or leaves the loss at once)."""
        ramp = jnp.clip(signals.edge_clearance - 1.0, 0.0, 1.0)
        return jnp.where(self._interior(signals), ramp, 0.0)

    def metrics(self, signals):
        e, ev = self.errors(signals), self.errors(signals, signals.virtual_depth)
        on = self._panels(signals)
        tex = jnp.nanmedian(jnp.where(on, signals.confidence, jnp.nan))
        bare = jnp.nanmean(jnp.where(on, jnp.nan, signals.confidence))
        out = {"range_error": jnp.max(e), "virtual_range_error": jnp.max(ev),
               "textureless_confidence": bare / jnp.maximum(tex, 1e-12),
               "virtual_map_difference": jnp.nanmedian(jnp.where(
                   on, jnp.abs(signals.virtual_depth - signals.depth) / signals.true_depth, jnp.nan))}
        for k, d in enumerate(sorted(self.distances)):
            out[f"range_error_{d:g}m"] = jnp.max(e[:, k])
        return out

    def figure(self, result):
        """Fig. 1: robot 0's range maps by peering and by virtual peering beside the true
        one; its confidence; the median error at each distance."""
        from . import _figures

        s = result.signals
        fig, axes = _figures.plt().subplots(1, 5, figsize=(17, 3.4))
        true = np.asarray(s.true_depth)[0]
        on = np.asarray(self._panels(s))[0]
        lo, hi = float(true[on].min()), float(true[on].max())
        maps = (np.asarray(s.depth)[0], np.asarray(s.virtual_depth)[0], np.where(on, true, np.nan),
                np.asarray(s.confidence)[0])
        for ax, img, name in zip(axes, maps, ("peering range (m)", "virtual peering range (m)", "true range (m)",
                                              "confidence")):
            im = ax.imshow(img, vmin=lo if "range" in name else None, vmax=hi if "range" in name else None)
            ax.set_title(name, fontsize=9)
            fig.colorbar(im, ax=ax, fraction=0.046)
        d = sorted(self.distances)
        for label, e in (("peering", self.errors(s)), ("virtual peering", self.errors(s, s.virtual_depth))):
            axes[4].plot(d, 100 * np.nanmax(np.asarray(e), axis=0), "o-", label=label)
        axes[4].axhline(3.0, color="k", lw=0.8, ls="--", label="reference 3 %")
        axes[4].set(xlabel="distance (m)", ylabel="median range error (%)", xscale="log")
        axes[4].set_xticks(d, [f"{x:g}" for x in d], minor=False)
        axes[4].minorticks_off()
        axes[4].legend(fontsize=8)
        fig.suptitle("Peering rangefinder (Fig. 1)", fontsize=10)
        fig.tight_layout()
        return fig
