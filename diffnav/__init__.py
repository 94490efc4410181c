"""diffnav: vision algorithms, robot parts, closed-loop rollouts and tuning.

- ``diffnav.vision``: image motion (I2A, the gradient scheme), range, egomotion, filters:
  pure functions on image arrays under ``jit``, ``vmap`` and ``grad``.
- ``diffnav.robot``: sensors, estimators, controllers and dynamics as parts with their own
  parameters, composed into a ``Robot``; ``rollout`` runs its closed loop.
- ``sharded_map`` spreads a large batch of robots over the CPU's devices.
"""

from . import batching, distributed, robot, vision
from .batching import sharded_map
from .robot import Bundle, Robot, corridor_robot, rollout
from .vision import (COMPRESSION, EXPANSION, ROTATION, SHEAR, TX, TY, Deformation, Egomotion, Estimate, RangeMap,
                     Surface, blur_image, blur_ring, coarse_motion, coarse_rotation, egomotion, filters, flow_field, flow_translation,
                     gaussian_kernel, gradient_flow, gradient_ring, i2a, i2a_ring, i2a_ring_local, i2a_translation,
                     median3x3, peering_range, range_from_motion, ring_windows, rotate_ring, shift_ring,
                     surface_orientation, virtual_peering, warp_ring)

__version__ = "0.2.0"

__all__ = [
    "COMPRESSION", "Bundle", "Deformation", "EXPANSION", "Egomotion", "Estimate", "ROTATION", "RangeMap", "Robot",
    "SHEAR", "Surface", "TX", "TY", "__version__", "batching", "distributed", "blur_image", "blur_ring", "coarse_motion",
    "coarse_rotation",     "corridor_robot", "egomotion", "filters", "flow_field", "flow_translation", "gaussian_kernel", "gradient_flow",
    "gradient_ring", "i2a", "i2a_ring", "i2a_ring_local", "i2a_translation", "median3x3", "peering_range",
    "range_from_motion", "ring_windows", "robot", "rollout", "rotate_ring", "sharded_map", "shift_ring",
    "surface_orientation", "vision", "virtual_peering", "warp_ring",
]
