"""rendering: textured worlds, cameras and a jit-compiled, differentiable ray caster.

Imports nothing else of diffnav. Frame: x forward, y left, z up; metres, radians.
"""

from . import textures, worlds
from .cameras import Pinhole, RayGrid, Rig, Ring, lateral_pair, mount_pose, paraxial_pair, ring_pair
from .scene import (Boxes, Capacity, Cylinders, Planes, Quads, Scene, SceneBuilder, Spheres,
                    Walls, pad, stack)
from .textures import TextureSpec
from .views import MAX_RANGE, Range, Render, check_pose, render, render_depth, render_each

__all__ = [
    "Boxes", "Capacity", "Cylinders", "MAX_RANGE", "Pinhole", "Planes", "Quads", "RayGrid",
    "Range", "Render", "Rig", "Ring", "Scene", "SceneBuilder", "Spheres", "TextureSpec", "Walls",
    "check_pose", "lateral_pair", "mount_pose", "pad", "paraxial_pair", "render", "render_depth", "render_each", "ring_pair", "stack", "textures",
    "worlds",
]
