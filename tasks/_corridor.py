"""What the corridor experiments share: their start condition and summary helpers."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import rendering as R
from diffnav import robot as rb

from .base import rng_from


#: m: where corridor runs start, that far past the walls' start. The lateral windows
#: (70-110 deg either side) of a robot turned toward the midline look back along the wall:
#: started 0.3 m in, they saw past its start (a miss, read as no motion) in 3-5 steps of
#: most centring runs and for 241 of 250 steps of a randomised one that turned round and
#: left the corridor backwards; in the odometry runs the stop distances then jumped by
#: 1e-4 m between gains 2.5e-3 apart, always the same way, and the gain's gradient was
#: 7.2 % off its 3 % difference over 64 robots (0.01 % with this start).
START_X = 1.5


def lean(*, walls: int = 2, boxes: int = 0, textures: int = 3) -> R.Capacity:
    """A capacity sized to a corridor's content (two or three walls, a floor, a few boxes):
    unused primitive kinds cost compile time, most of all in gradients (a rollout's gradient
    compiled in 33 s with the default capacity, 8 s with two walls)."""
    return R.Capacity(walls=walls, boxes=boxes, cylinders=0, planes=1, spheres=0, quads=0, textures=textures)


# compiled (once a capacity): run op by op, this four-ray cast compiled each of its
# operations on a task's first batch (0.4 s) and took 7 ms a start after
_side_depths = jax.jit(lambda scene, pose: R.render_depth(scene, R.Ring(n_units=4), pose).depth)


def linearised(robot: rb.Robot, *, warm_start: bool = False) -> rb.Robot:
    """``robot`` with its lateral image speeds' local I2A differentiated through the last
    iteration alone (``LateralSpeeds(derivative="linearised")``): a tuning step of the
    centring, speed and cruise tasks 1.3-1.5x cheaper, their gradient sweeps within 5 % of
    central differences as with the exact derivative (2026-12-25:
    ``tests/test_gradients.py``: cruise's three parameters, speed's two, centring's gain
    and damping, on fixed and randomised worlds). Alone, it failed where image motion is large, the
    same day: the moving grating on randomised worlds (the grating's speed adds to the
    robot's image motion, up to 3-4 units a step, beyond the derivative's reach: the
    gain at 0.5 41 % off, the damping at 0.5 19 %), the bee tunnel by its reference step
    (13 % off at 1: the exact derivative by the step comes from the early iterations'
    bias), the obstacle (its pathwise gradient at gain 3 -0.54, past the bound test's 0.5).

    ``warm_start``: each step's I2A also starts from the previous step's shifts
    (``LateralSpeeds(warm_start=True)``), so that its iterations converge and the
    linearised derivative holds where image motion is large. The bee tunnel takes it
    (2026-12-25, no floor): its sweeps by the blur and the reference step within 5 % again, its
    references as before (ratio errors 0.0099 / 0.0074 both ways), a tuning step 3.6x
    its forward rollouts against 5.0x exact (``diffnav bench step``, 8 robots).

    With a warm start, faint windows want ``params.lateral.energy_floor`` (a prior of no
    change there). The moving grating took warm, linearised and an absolute floor of 1e-5 (2026-12-25): all its slow
    sweeps within 5 % (fixed worlds; random gratings by the gain 0.5-3 and the damping
    0.5 / 3 / 6 s), its reference error 0.0069 against 0.011, a tuning step 2.9-3.4x its
    forward rollouts against 4.0-4.8x exact. Without the floor its random gratings'
    damping sweep failed: one of the 4 robots hit a wall below 0.49 s (the loss from
    1.7e-4 to 0.25), and at 0.6 / 0.7 / 0.8 s the gradient was 15 / 350 / 1700 % off, near
    the loss's minimum, where a 4.5 cm grating's windows are faint (texture energy 3e-7
    against a textured wall's 1e-4) and the iterates there do not converge; with the
    floor 0.2 / 0.4 / 0.5 % (1e-6: 0.6 / 1.4 / 0.6 %). Those floors were absolute
    (intensity^2 per unit^2); the parameter is now relative to the rings' contrast, as the
    texture gate's ``min_texture``, and the task takes 3e-4 (over its gratings' ring
    variances of 0.0015-0.043: 4.5e-7 to 1.3e-5 absolute): its slow sweeps pass again,
    its reference error 0.0069."""
    import dataclasses

    return robot.replace(parts=tuple(dataclasses.replace(p, derivative="linearised", warm_start=warm_start)
                                     if p.name == "lateral" else p for p in robot.parts))


def check_in_corridor(scene: R.Scene, pose, setup) -> None:
    """A corridor start: the footprint clear of every object (``check_clearance``) and a
    wall to the robot's left and right (a start outside the corridor sees none on one side)."""
    rb.check_clearance(scene, pose, getattr(getattr(setup, "body", None), "radius", 0.0))
    p = np.asarray(pose, np.float64)
    dep = np.asarray(_side_depths(scene, jnp.asarray(p, jnp.float32)))
    if dep[1] >= R.MAX_RANGE or dep[3] >= R.MAX_RANGE:
        raise ValueError(f"start pose {p.tolist()} is outside the corridor (no wall to its left or right)")


def random_starts(key, n: int, x: float, offset_spread: float, heading_spread: float) -> np.ndarray:
    """(n, 3) starts ``x`` m in, each within ``+-offset_spread`` m of the midline and
    heading within ``+-heading_spread`` rad of along it, drawn from ``key``."""
    rng = rng_from(key)
    return np.stack([np.full(n, x), rng.uniform(-offset_spread, offset_spread, n),
                     rng.uniform(-heading_spread, heading_spread, n)], 1).astype(np.float32)


class MidlineStarts:
    """A task's ``starts`` for a corridor run from the midline ``start_x`` m in, heading
    along it; with the task's ``randomise``, within its ``offset_spread`` (m) and
    ``heading_spread`` (rad) of that, drawn from the key (``random_starts``). Mixed in
    before ``Task``."""

    start_x = 0.3

    def starts(self, key, n, worlds):
        """On the midline ``start_x`` m in, heading along it (with ``randomise``: a lateral
        offset and a heading drawn from ``key``)."""
        if not self.randomise:
            return np.tile(np.array([[self.start_x, 0.0, 0.0]], np.float32), (n, 1))
        return random_starts(key, n, self.start_x, self.offset_spread, self.heading_spread)


def settled_mean(x, settle: int):
    """Mean over the last ``settle`` steps of per-robot series (n, T): (n,)."""
    return jnp.mean(x[:, -settle:], axis=1)
