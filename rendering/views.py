"""What a camera sees: ``render``, ``render_each`` and ``render_depth`` of a scene from a
robot's pose, their checks, and the ``Render`` and ``Range`` they return; the ray
casting itself is ``raycast``'s (its module docstring: geometry, smoothness, precision).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .cameras import Pinhole, Rig, Ring, mount_pose
from .checks import is_concrete
from .raycast import MAX_RANGE, cast, cast_depth  # noqa: F401 (MAX_RANGE: re-exported)
from .scene import Scene

class Render(NamedTuple):
    """What a camera sees.

    intensity: image (camera.image_shape), background value where nothing is hit.
    depth: Euclidean distance from the optical centre to the hit (m); ``MAX_RANGE`` on a miss.
    object_id: int32 id of the object hit (``Capacity.offsets``), -1 on a miss.
    """

    intensity: jax.Array
    depth: jax.Array
    object_id: jax.Array

def check_pose(pose) -> None:
    """Raise ``ValueError`` if a concrete ``pose`` is not a finite ``(x, y, yaw)``."""
    if not is_concrete(pose):
        return
    p = np.asarray(pose)
    if p.shape != (3,):
        raise ValueError(f"pose must have shape (3,) = (x, y, yaw), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"pose must be finite, got {p.tolist()}")

def render(scene: Scene, camera: Ring | Pinhole | Rig, pose, t=0.0) -> Render:
    """Render what ``camera`` sees from robot ``pose = (x, y, yaw)`` at time ``t`` (s).

    Works under ``jit``, ``vmap`` (over poses, scenes, cameras, times) and ``grad``.
    Output shapes are ``camera.image_shape``. One robot at a time from Python: start the
    program with ``jax.config.update("jax_cpu_enable_async_dispatch", False)`` (calls then
    run on the calling thread, about half the time a call; see the README).
    """
    _check_inputs(scene, camera, pose)
    if is_concrete(t) and not np.all(np.isfinite(np.asarray(t))):
        raise ValueError(f"t must be finite, got {t!r}")
    return _render(scene, camera, jnp.asarray(pose, jnp.float32), jnp.asarray(t, jnp.float32))

def render_each(scene: Scene, camera: Ring | Pinhole | Rig, poses, t=0.0) -> Render:
    """``render`` at each of ``poses`` (V, 3) in turn: a ``Render`` of ``(V, *image_shape)``.

    One compiled copy of the ray caster for any number of views (a ``lax.map``), where V
    separate ``render`` calls compile V copies and ``vmap`` over poses compiles a batched
    one. Measured, 8 robots, a 128 x 96 px pinhole at 8 poses, back to back on a loaded
    host: compile 5.5 s against 23.1 s for separate renders (forward-mode derivative:
    17.4 s against 97.5 s), running 17 % (derivative: 50 %) slower; in the peering task's
    tuning step, alone, 0.44 s against 0.39 s. Works under ``jit``, ``vmap`` and ``grad``.
    """
    _check_scene_camera(scene, camera)
    if jnp.ndim(poses) != 2 or jnp.shape(poses)[-1] != 3:
        raise ValueError(f"poses must have shape (V, 3) = (x, y, yaw) per view, got {jnp.shape(poses)}")
    if is_concrete(poses) and not np.all(np.isfinite(np.asarray(poses))):
        raise ValueError("poses must be finite")
    if is_concrete(t) and not np.all(np.isfinite(np.asarray(t))):
        raise ValueError(f"t must be finite, got {t!r}")
    return _render_each(scene, camera, jnp.asarray(poses, jnp.float32), jnp.asarray(t, jnp.float32))

@jax.jit
def _render_each(scene, camera, poses, t):
    """Compiled once per scene structure, camera and number of views (called eagerly, a
    bare ``lax.map`` of a new closure compiled again at every call)."""
    return jax.lax.map(lambda p: _render(scene, camera, p, t), poses)

def _check_scene_camera(scene, camera) -> None:
    if not isinstance(scene, Scene):
        raise ValueError(f"scene must be a rendering.Scene, got {type(scene).__name__}")
    if not isinstance(camera, (Ring, Pinhole, Rig)):
        raise ValueError(f"camera must be a Ring, Pinhole or Rig, got {type(camera).__name__}")

def _check_inputs(scene, camera, pose) -> None:
    _check_scene_camera(scene, camera)
    check_pose(pose)

class Range(NamedTuple):
    """What a range sensor sees: ``depth`` (m, ``MAX_RANGE`` on a miss) and the int32
    ``object_id`` (-1 on a miss), each ``camera.image_shape``; as ``Render`` without the
    intensity."""

    depth: jax.Array
    object_id: jax.Array

def render_depth(scene: Scene, camera: Ring | Pinhole | Rig, pose) -> Range:
    """Depth and object id only (no shading): what ``render`` returns besides intensity,
    equal to it, for a fraction of the cost (the textures' sinusoids are most of a render).

    Like ``mujoco.mj_multiRay``'s distances and geom ids. Works under ``jit``, ``vmap`` and
    ``grad`` (depth is differentiable in pose and geometry away from occlusion edges).
    """
    _check_inputs(scene, camera, pose)
    return _render(scene, camera, jnp.asarray(pose, jnp.float32), None)

@jax.jit
def _render(scene, camera, pose, t):
    """A ``Render``, or a ``Range`` for ``t=None`` (a pytree without leaves: its own trace)."""
    if isinstance(camera, Rig):
        cam = camera.camera
        # the views one after another (lax.map), not vmapped over the mounts: measured, one
        # tuning step of 8 robots from an empty cache (diffnav bench step), the frontal
        # task's paraxial pair: forward rollouts 0.38 s against 1.89 s, the step 3.8 s
        # against 12.1 s, compile 25.1 s against 30.9 s; egomotion's ring pair: the step
        # 0.037 s against 0.052 s, compile 14.2 s against 18.1 s
        return jax.lax.map(lambda m: _render_view(scene, cam, pose, m, t), camera.mounts)
    return _render_view(scene, camera, pose, jnp.zeros(3, jnp.float32), t)

def _render_view(scene, cam, pose, mount, t):
    """One view; ``t=None``: depth and ids only (a ``Range``)."""
    view = mount_pose(pose, mount)
    h = jnp.asarray(cam.height if isinstance(cam, Ring) else cam.mount_height, jnp.float32)
    grid = cam.grid()
    xy, heading = view[:2], view[2]
    if t is None:
        depth, oid = cast_depth(scene, grid, xy, h, heading)
        return Range(cam.combine(depth.T), cam.combine_ids(oid.T))
    inten, depth, oid = cast(scene, grid, xy, h, heading, t, soft=getattr(cam, "soft_edges", False))
    return Render(cam.combine(inten.T), cam.combine(depth.T), cam.combine_ids(oid.T))

