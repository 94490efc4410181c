"""Vision: pure functions on images that work under ``jit``, ``vmap`` and ``grad``.

- ``ring``: I2A on panoramic rings (FFT and local references), sector windows, shifts.
- ``affine``: k-parameter I2A on 2-D images (translation, compression, shear, ...).
- ``dense``: per-patch motion fields and a 3x3 median.
- ``gradient``: the generalised gradient scheme on rings and images.
- ``range``: range, slope and tilt by peering and virtual peering.
- ``egomotion``: distance and rotation from two rings by interpolation.
- ``stereo``: disparities of tens of pixels (census, semi-global matching).
- ``filters``: low-pass filters and resampling.

Every estimate returns a confidence (the texture energy behind it); textureless or
motionless input gives a finite zero estimate with zero confidence, never NaN.
"""

from . import affine, dense, egomotion, filters, gradient, range, ring, stereo
from ._kernels import LANCZOS_RADIUS, Estimate
from .affine import (COMPRESSION, DEFORMATIONS, EXPANSION, ROTATION, SHEAR, TX, TY, Deformation, i2a,
                     i2a_translation)
from .dense import flow_field, flow_translation, median3x3, patch_centers, patch_origins
from .egomotion import Egomotion, coarse_motion, coarse_rotation, egomotion as egomotion_step, rotate_ring, warp_ring
from .filters import blur_image, blur_ring, gaussian_kernel
from .gradient import gradient_flow, gradient_ring
from .range import RangeMap, Surface, peering_range, range_from_motion, surface_orientation, virtual_peering
from .stereo import Disparity, disparity
from .ring import contrast_energy, i2a_ring, i2a_ring_local, relative_texture, ring_windows, shift_ring, texture_gate

__all__ = [
    "COMPRESSION", "DEFORMATIONS", "Deformation", "Disparity", "disparity", "EXPANSION", "Egomotion", "Estimate", "LANCZOS_RADIUS", "ROTATION",
    "RangeMap", "SHEAR", "Surface", "TX", "TY", "affine", "blur_image", "blur_ring", "coarse_motion", "coarse_rotation",
    "contrast_energy",
    "dense",
    "egomotion", "egomotion_step", "filters", "flow_field", "flow_translation", "gaussian_kernel", "gradient",
    "gradient_flow", "gradient_ring", "i2a", "i2a_ring", "i2a_ring_local", "i2a_translation", "median3x3",
    "patch_centers", "patch_origins", "peering_range", "range", "range_from_motion", "relative_texture", "ring", "ring_windows",
    "rotate_ring", "shift_ring", "stereo", "surface_orientation", "texture_gate", "virtual_peering", "warp_ring",
]
