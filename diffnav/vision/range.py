"""Range, slope and tilt from a peering camera and from virtual peering (Section 2).

A level pinhole camera (focal length ``focal`` px) displaced ``baseline`` metres to its
LEFT between the reference image ``f0`` and the image ``f`` sees a point at depth ``Z``
move ``u = focal * baseline / Z`` px to the right (image x). For a plane
``Z = Z0 + X tan(slope) + Y tan(tilt)`` (camera frame: X right, Y up, Z forward) the flow
is ``u = u0 + C x + S y`` with ``x`` right and ``y`` DOWN from the image centre (rows),
``u0 = focal * baseline / Z0``, ``C = -u0 tan(slope) / focal``, ``S = +u0 tan(tilt) / focal``.
Virtual peering takes the two views of a ``rendering.paraxial_pair`` at once: the right
view is ``f0`` and the left view ``f``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from rendering.checks import check_image, check_positive, safe_div

from ._kernels import Estimate, flag_non_finite
from .affine import COMPRESSION, SHEAR, TX, i2a
from .dense import flow_field
from .filters import blur_image
from .stereo import disparity


class RangeMap(NamedTuple):
    """Depth (m) per patch (Py, Px), its confidence, and the image motion (px) behind it."""

    depth: jax.Array
    confidence: jax.Array
    motion: jax.Array


class Surface(NamedTuple):
    """A plane: depth at the image centre (m), slope and tilt (rad), and confidence."""

    depth: jax.Array
    slope: jax.Array
    tilt: jax.Array
    confidence: jax.Array


def range_from_motion(motion, *, baseline, focal, max_range: float = 100.0) -> Estimate:
    """Depth ``focal * baseline / motion`` (m) for image motion ``motion`` px (> 0 ahead).

    Motions at or below ``focal * baseline / max_range`` (no parallax, or the wrong sign)
    give ``max_range`` with zero confidence.
    """
    check_positive("baseline", baseline)
    check_positive("focal", focal)
    fb = jnp.asarray(focal, jnp.float32) * jnp.asarray(baseline, jnp.float32)
    m = jnp.asarray(motion, jnp.float32)
    ok = m > fb / max_range
    depth = jnp.where(ok, safe_div(fb, jnp.where(ok, m, 1.0)), max_range)
    return Estimate(depth, ok.astype(jnp.float32))



@flag_non_finite(2)
def peering_range(f0, f, *, baseline, focal, patch: int = 8, stride: int | None = None,
                  iterations: int = 3, levels: int = 1, max_range: float = 100.0, blur=0.0,
                  step: float = 1.0, initial=None, region=None) -> RangeMap:
    """A depth map from a peering camera: local horizontal motion per patch by I2A.

    ``levels`` > 1 goes coarse to fine for motions of many pixels (a photograph seen
    with a long baseline). ``blur`` (px, may be traced; 0: none) low-passes both images
    first with a Gaussian of that standard deviation: texture of a few pixels a period
    under motions below a pixel biases I2A (measured in the locust test, a box's noise
    texture of 2.7 px a period moving 0.46 px: its range 17 % short unfiltered, 3 % with
    ``blur=1.5``). ``step`` (px, > 0): I2A's reference shift; a step small against the
    texture's period linearises it better (the peering task's panels, 3.5-6 px a period:
    worst median error 1.6 % with 1 px, 0.9 % with 0.25 px; 1.8 px a period under a 5 mm
    peer: 14 % and 5.9 %); each iteration moves a patch by at most two steps, so
    ``levels`` must carry larger motions. ``initial``: a starting motion field (px; the
    patches' shape, or broadcasting to it), e.g. a shorter peer's motion times the
    baselines' ratio. ``region``: (top, bottom, left, right) px, only the patches inside
    it (``flow_field``). Confidence is the patch's texture energy, zero where the motion
    gives no valid depth.
    """
    f0 = check_image("f0", f0, ndim=(2,))
    f = check_image("f", f, ndim=(2,))
    f0, f = _prefilter(f0, f, blur)
    step = check_positive("step", step)
    est = flow_field(f0, f, patch=patch, stride=stride, deformations=(TX,), steps=(step,),
                     iterations=iterations, levels=levels, region=region,
                     initial=None if initial is None else jnp.asarray(initial, jnp.float32)[..., None])
    u = est.value[..., 0]
    rng = range_from_motion(u, baseline=baseline, focal=focal, max_range=max_range)
    return RangeMap(rng.value, est.confidence * rng.confidence, u)


def _prefilter(f0, f, blur):
    """Both images low-passed by a Gaussian of ``blur`` px (0: unchanged; traced: at least 0.1)."""
    if isinstance(blur, (int, float)):
        if not (0.0 <= blur <= 8.0):
            raise ValueError(f"blur must be in [0, 8] px, got {blur!r}")
        return (blur_image(f0, blur), blur_image(f, blur)) if blur > 0 else (f0, f)
    sigma = jnp.maximum(jnp.asarray(blur, jnp.float32), 0.1)  # traced: always filtered
    return blur_image(f0, sigma, radius=8), blur_image(f, sigma, radius=8)


@flag_non_finite(1)
def virtual_peering(views, *, baseline, focal, method: str = "i2a", **kwargs) -> RangeMap:
    """Depth map from two paraxial views (2, H, W), left view first, ``baseline`` apart.

    ``method``: ``"i2a"`` (default) measures the image motion per patch by I2A
    (``peering_range``, which takes ``kwargs``; differentiable; exact for motions of about
    a pixel, and of a few coarse to fine); ``"census"`` matches every pixel
    (``stereo.disparity``, which takes ``kwargs`` but ``max_range``; disparities of tens
    of pixels, a confidence of 0 at occlusions; not differentiable): the maps are (H, W).
    """
    if method not in ("i2a", "census"):
        raise ValueError(f"method must be 'i2a' or 'census', got {method!r}")
    views = check_image("views", views, ndim=(3,))
    if views.shape[0] != 2:
        raise ValueError(f"views must hold 2 images (left, right), got {views.shape[0]}")
    if method == "census":
        max_range = kwargs.pop("max_range", 100.0)
        d = disparity(views[0], views[1], **kwargs)
        rng = range_from_motion(d.disparity, baseline=baseline, focal=focal, max_range=max_range)
        return RangeMap(rng.value, d.confidence * rng.confidence, d.disparity)
    return peering_range(views[1], views[0], baseline=baseline, focal=focal, **kwargs)


@flag_non_finite(2)
def surface_orientation(f0, f, *, baseline, focal, iterations: int = 4, levels: int = 1,
                        window=None, blur=0.0) -> Surface:
    """Range, slope and tilt of a plane filling the view, from the 3-parameter deformation.

    I2A with translation, compression (du/dx) and shear (du/dy) between ``f0`` and ``f``
    gives ``u0, C, S``; then ``Z0 = focal * baseline / u0``, ``tan(slope) = -focal C / u0``
    and ``tan(tilt) = focal S / u0`` (see the module docstring for the frames). ``blur``
    (px; 0: none) low-passes both images first, as in ``peering_range``.
    """
    check_positive("baseline", baseline)
    check_positive("focal", focal)
    f0 = check_image("f0", f0, ndim=(2,))
    f = check_image("f", f, ndim=(2,))
    f0, f = _prefilter(f0, f, blur)
    est = i2a(f0, f, deformations=(TX, COMPRESSION, SHEAR), iterations=iterations,
                   levels=levels, window=window)
    u0, C, S = est.value[0], est.value[1], est.value[2]
    F = jnp.asarray(focal, jnp.float32)
    ok = u0 > 1e-6
    u0s = jnp.where(ok, u0, 1.0)
    depth = jnp.where(ok, F * jnp.asarray(baseline, jnp.float32) / u0s, 0.0)
    slope = jnp.where(ok, jnp.arctan(-F * C / u0s), 0.0)
    tilt = jnp.where(ok, jnp.arctan(F * S / u0s), 0.0)
    return Surface(depth, slope, tilt, est.confidence * ok)
