"""Controllers and odometers of Sections 3 and 5, each a small pure function.

Image speeds are angular speeds of the lateral fields in rad/s, positive for the
front-to-back motion a forward-moving robot sees (rotation already removed).
"""

from __future__ import annotations

import jax.numpy as jnp

from ._checks import safe_div


def imbalance(omega_left, omega_right):
    """Normalised difference of the lateral image speeds, ``(wL - wR) / (wL + wR)``
    (0 when both are zero). Independent of speed and of the corridor's scale."""
    return safe_div(omega_left - omega_right, omega_left + omega_right, eps=1e-6)


def centring(imb, previous_imbalance, *, gain, damping, dt):
    """Turn-rate command (rad/s, CCW positive) that balances the lateral image speeds.

    Turns away from the faster side: ``-gain * (imb + damping * d imb / dt)``; the rate
    term (``damping`` in s) damps the weaving a purely proportional law produces.
    """
    return -gain * (imb + damping * (imb - previous_imbalance) / dt)


def speed_control(speed, omega_left, omega_right, *, setpoint, gain):
    """Forward-speed command (m/s) holding ``omega_left + omega_right`` at ``setpoint``.

    Multiplicative update ``v * (1 + gain * (S - sum) / S)``: on the midline of a corridor
    of width ``W`` the fixed point is ``v = S W / 4``.
    """
    err = (setpoint - (omega_left + omega_right)) / setpoint
    return speed * (1.0 + gain * err)


def frontal_stop(speed_command, frontal_range, *, stop_distance, softness=0.02):
    """Scale the speed command to zero as the frontal range falls to ``stop_distance`` (m).

    A smooth ramp of width ``softness`` m keeps the rollout differentiable.
    """
    ramp = jnp.clip((frontal_range - stop_distance) / softness, 0.0, 1.0)
    return speed_command * ramp


def distance1_rate(omega_left, omega_right):
    """Integrand of Distance1: ``omega_L + omega_R``."""
    return omega_left + omega_right


def distance2_rate(omega_left, omega_right):
    """Integrand of Distance2: ``4 / (1/omega_L + 1/omega_R) = 4 wL wR / (wL + wR)``.

    Zero when either side has no image motion (finite, guarded).
    """
    wl, wr = jnp.maximum(omega_left, 0.0), jnp.maximum(omega_right, 0.0)
    return safe_div(4.0 * wl * wr, wl + wr, eps=1e-9)
