"""Range, slope and tilt of a surface from a peering camera (Section 2, Fig. 3). Open loop.

A level pinhole camera peers ``baseline`` m to its left in front of a textured plane; I2A
with translation, compression and shear gives the plane's range, slope and tilt. The
paper's cases: a plane at 40 cm, slope -60 deg / tilt 0 and tilt -60 deg / slope 0.
Reference (Fig. 3, "close to" the true values): within 2 deg and 2 % of the range.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

import rendering as R
from rendering.checks import to_device
from diffnav.robot import Bundle, param, params_dataclass
from diffnav.vision import surface_orientation

from .base import OpenLoopTask, Ref, Worlds, check_flag, check_spreads, rng_from

CASES = ((-60.0, 0.0), (0.0, -60.0), (0.0, 0.0), (25.0, 15.0))  # (slope, tilt) deg


@params_dataclass
class PeeringParams:
    baseline: float = param(0.01, low=0.0, high=0.1, low_open=True, unit="m", doc="the camera's peering translation")


@dataclasses.dataclass(frozen=True)
class PeeringCamera:
    """The open-loop setup: a level pinhole (``width`` x ``height`` px, ``fov_deg``) and the
    I2A ``iterations`` and pyramid ``levels``.

    At 64 x 48 px and the 1 cm baseline (measured, 14 cases, slopes and tilts -70 to 70 deg
    at 40 cm, noise textures of 1, 2, 5 cm; two levels) the worst errors were 1.3 / 1.8 /
    0.6 deg and 17 / 1.4 / 0.7 % of the range: the plane builder's 1 cm noise is 1.4 px a
    period there, and the image moves 1.4 px: a whole period, which no filter can tell
    from no motion. 128 x 96 px and a 5 mm baseline (2.8 px a period, 0.8 px of motion;
    12 cases: the sweep and the paper's): 1.6 / 0.6 / 0.35 deg, 1.0 / 0.4 / 0.7 %. (256 x
    192 px with 1 cm: the motion is again a period, errors above 100 deg; 3 mm: 7 deg at
    1 cm, the motion too small against the texture's sampling.)"""

    width: int = 128
    height: int = 96
    fov_deg: float = 60.0
    iterations: int = 5
    levels: int = 2

    def camera(self) -> R.Pinhole:
        return R.Pinhole(width=self.width, height=self.height, fov=math.radians(self.fov_deg))


jax.tree_util.register_static(PeeringCamera)


def _estimate(setup: PeeringCamera, params, scene):
    cam = setup.camera()
    b = params.peering.baseline
    f0 = R.render(scene, cam, jnp.zeros(3)).intensity
    f1 = R.render(scene, cam, jnp.stack([0.0, b, 0.0])).intensity  # the camera moved to its left (+y)
    return surface_orientation(f0, f1, baseline=b, focal=cam.focal, iterations=setup.iterations, levels=setup.levels)


@jax.jit
def _batch(setup, params, scenes):
    return jax.vmap(_estimate, (None, None, 0))(setup, params, scenes)


class Surface(OpenLoopTask):
    name = "surface"
    description = "Surface range, slope and tilt by peering (Fig. 3): within 2 deg and 2 %"
    reference = {"max_slope_error_deg": Ref.at_most(2.0, "Fig. 3"), "max_tilt_error_deg": Ref.at_most(2.0, "Fig. 3"),
                 "max_range_error": Ref.at_most(0.02, "Fig. 3: 40 cm mean range")}
    n_default, n_quick = 4, 2

    @property
    def bounds(self):
        """The peering baseline's useful range: from 1 mm to 1.05 texture periods (the
        texture's motion stays under its period). Measured with the 1 cm default, four
        planes at 0.4 m, two levels (``tests/test_gradients.py``, slow): the gradient
        within 2.2 % of differences at 10.5 mm, then 90 / 8.9 / 144 % off at 11 / 11.5 /
        12.5 mm, as the loss rises from 9e-5 to 1e-3 (2.2 at 15 mm)."""
        return {"peering.baseline": (min(0.001, 0.5 * self.period), min(1.05 * self.period, 0.1))}

    def __init__(self, *, cases=CASES, distance: float = 0.4, texture_period: float = 0.01, levels: int = 2,
                 randomise: bool = False, max_slope: float = 60.0, max_tilt: float = 60.0,
                 distance_spread: float = 0.1):
        """``texture_period``: the noise texture's (m; the plane builder's default, 1 cm);
        ``levels``: the I2A pyramid's (``PeeringCamera.levels``; 1 tunes in about 60 % of
        the time, measured on the README's tuning example, and holds for textures of 5 cm
        and coarser). ``randomise``: planes drawn from the key (slope and tilt uniform
        within ``+-max_slope`` and ``+-max_tilt`` deg, the distance within
        ``+-distance_spread`` m of ``distance``, the texture's seed), so that each tuning
        iteration, and the validation, sees other planes; without it ``cases`` at
        ``distance`` (the reference's experiment)."""
        self.cases, self.distance, self.period, self.levels = tuple(cases), distance, texture_period, int(levels)
        self.randomise = check_flag("randomise", randomise)
        # the estimate holds to 70 deg (README); the camera 5 cm from the nearest plane at least
        self.max_slope, self.max_tilt, self.distance_spread = check_spreads(
            ("max_slope", max_slope, 70.0), ("max_tilt", max_tilt, 70.0),
            ("distance_spread", distance_spread, max(round(distance - 0.05, 6), 0.0)))

    def worlds(self, key, n):
        """World i: the plane ``cases[i % len]`` (slope, tilt in deg) at ``distance`` (with
        ``randomise``: drawn from ``key``, see ``__init__``)."""
        if self.randomise:
            rng = rng_from(key)
            c = [(float(a), float(b)) for a, b in zip(rng.uniform(-self.max_slope, self.max_slope, n),
                                                      rng.uniform(-self.max_tilt, self.max_tilt, n))]
            dist = [float(d) for d in rng.uniform(self.distance - self.distance_spread,
                                                  self.distance + self.distance_spread, n)]
            seeds = [int(k) for k in rng.integers(0, 10_000, n)]
        else:
            c, dist, seeds = [self.cases[i % len(self.cases)] for i in range(n)], [self.distance] * n, [3] * n
        scenes = [R.worlds.textured_plane(d, slope=math.radians(s), tilt=math.radians(t), half_size=(2, 2),
                                          texture=R.textures.noise(self.period, seed=k))
                  for (s, t), d, k in zip(c, dist, seeds)]
        deg = np.asarray(c, np.float32)  # (slope, tilt) rows; np.radians of float32 is jnp.radians to the bit
        return Worlds(R.stack(scenes), Bundle(slope=to_device(np.radians(deg[:, 0])), tilt=to_device(np.radians(deg[:, 1])),
                                              depth=to_device(dist, np.float32)))

    def robot(self):
        # a 5 mm peering step: the 1 cm texture moves 0.8 px, under half its period (see ``PeeringCamera``)
        return PeeringCamera(levels=self.levels), Bundle(peering=PeeringParams(baseline=0.005))

    def simulate(self, setup, params, worlds, starts, key):
        s = _batch(setup, params, worlds.scenes)
        return Bundle(depth=s.depth, slope=s.slope, tilt=s.tilt, confidence=s.confidence, world=worlds.info,
                      params=params)

    def loss(self, signals):
        w = signals.world
        return jnp.mean((signals.slope - w.slope) ** 2 + (signals.tilt - w.tilt) ** 2
                        + ((signals.depth - w.depth) / w.depth) ** 2)

    def figure(self, result):
        """Fig. 3: depth profiles along the image's horizontal and vertical axes, from the
        measured range, slope and tilt beside the true ones (a plane ``Z = Z0 + X tan(slope)
        + Y tan(tilt)`` seen along pixel (x, y) is at ``Z0 / (1 - x tan(slope) / F + y
        tan(tilt) / F)``, x right, y down, F the focal length in px)."""
        import numpy as np

        from . import _figures

        setup = self.robot()[0]
        F = float(setup.camera().focal)
        s, w = result.signals, result.signals.world
        n = min(4, np.asarray(s.depth).shape[0])
        fig, axes = _figures.plt().subplots(n, 2, figsize=(9, 2.6 * n), squeeze=False)
        x = np.linspace(-(setup.width - 1) / 2, (setup.width - 1) / 2, 50)
        y = np.linspace(-(setup.height - 1) / 2, (setup.height - 1) / 2, 50)
        for i in range(n):
            for ax, px, term, name in ((axes[i, 0], x, "slope", "horizontal"), (axes[i, 1], y, "tilt", "vertical")):
                zs = []
                for src, style, lab in ((w, "--", "true"), (s, "-", "measured")):
                    t = np.tan(float(np.asarray(getattr(src, term))[i]))
                    z0 = float(np.asarray(src.depth)[i])
                    z = z0 / (1 - px * t / F) if term == "slope" else z0 / (1 + px * t / F)
                    z = np.where(z > 0, z, np.nan)  # beyond the plane's horizon
                    ax.plot(px, z, style, label=lab)
                    zs.append(z)
                z0 = float(np.asarray(w.depth)[i])
                ax.set_ylim(max(0.0, np.nanmin(zs) - 0.1 * z0), min(np.nanmax(zs) + 0.1 * z0, 3 * z0))
                ax.set_xlabel(f"{'x' if term == 'slope' else 'y (down)'} from the image centre (px)")
                ax.set_ylabel("depth (m)")
                ax.set_title(f"surface {i}: slope {np.degrees(float(np.asarray(w.slope)[i])):.0f} deg, tilt "
                             f"{np.degrees(float(np.asarray(w.tilt)[i])):.0f} deg; {name} axis", fontsize=8)
                ax.legend(fontsize=7)
        fig.suptitle("Surface orientation by peering (Fig. 3): depth profiles", fontsize=10)
        fig.tight_layout()
        return fig

    def metrics(self, signals):
        w = signals.world
        return {"max_slope_error_deg": jnp.degrees(jnp.max(jnp.abs(signals.slope - w.slope))),
                "max_tilt_error_deg": jnp.degrees(jnp.max(jnp.abs(signals.tilt - w.tilt))),
                "max_range_error": jnp.max(jnp.abs(signals.depth - w.depth) / w.depth),
                "min_confidence": jnp.min(signals.confidence)}
