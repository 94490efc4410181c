"""A camera's image as a function of the robot's pose, with a cheap gradient.

Measured (cruise task, 8 robots x 100 steps, ``value_and_grad`` of the loss against the
forward rollout, this 2-core CPU): reverse mode through the ray caster cost 7.4x the
forward rollout and compiled in 22 s; with the renderer's pose gradient cut it was 3.5x
and 13.9 s, so the ray caster's reverse pass was most of the cost. With this module:
6.1-6.2x and 17.5-20.5 s. (Keeping the images and Jacobians through the rollout's
rematerialisation, a checkpoint policy, compiled in 14-15 s but ran at 10-13x.) Here the image's
Jacobian with respect to the pose (n_pixels x 3) is computed in the forward pass by
forward mode (three tangents, vmapped and fused like the forward render), and the
tangent is that Jacobian times the pose's tangent: reverse mode then only transposes a
small matrix product, and no per-ray residuals are kept.

Only the pose is differentiated: tangents of the scene (geometry, textures) and of the
time are ignored (no task differentiates them through a robot's camera; use
``rendering.render`` directly for those).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

import rendering as R

__all__ = ["intensity"]


@jax.custom_jvp
def intensity(scene, camera, pose, t):
    """``rendering.render(scene, camera, pose, t)``'s intensity and depth; differentiable
    in ``pose`` (3,) only (the depth not at all)."""
    out = R.render(scene, camera, pose, t)
    return out.intensity, jax.lax.stop_gradient(out.depth)


@intensity.defjvp
def _jvp(primals, tangents):
    # the camera is an argument, not a non-differentiable one: a rig built inside a traced
    # function holds traced offsets, which custom_jvp cannot close over; its tangents,
    # like the scene's and the time's, are ignored
    scene, camera, pose, t = primals
    dpose = tangents[2]

    def look(p):
        out = R.render(scene, camera, p, t)
        return out.intensity, out.depth

    def along(e):
        (img, depth), (dimg, _) = jax.jvp(look, (pose,), (e,))
        return img, depth, dimg

    img, depth, jac = jax.vmap(along, out_axes=(None, None, -1))(jnp.eye(3, dtype=pose.dtype))
    d = jnp.tensordot(jax.lax.stop_gradient(jac), dpose, axes=1)
    return (img, jax.lax.stop_gradient(depth)), (d, jnp.zeros_like(depth))
