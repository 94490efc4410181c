"""Controllers (Section 3): image speeds and ranges to speed and turn commands.

Each is a part; the control laws are small pure functions beside them. Image speeds are
angular speeds of the lateral fields in rad/s, positive for the front-to-back motion a
forward-moving robot sees (rotation already removed). Commands: ``speed_command`` (m/s,
forward), ``turn_command`` (rad/s, counter-clockwise positive).
"""

from __future__ import annotations

import jax.numpy as jnp

from rendering.checks import safe_div

from .params import param, params_dataclass
from .part import Part, part

__all__ = ["Centring", "ConstantTurn", "CruiseSpeed", "FrontalStop", "SpeedControl", "WeavingTurn", "centring", "filtered_rate", "frontal_stop",
           "imbalance", "speed_control"]


def imbalance(omega_left, omega_right, *, floor=0.0):
    """Normalised difference of the lateral image speeds, ``(wL - wR) / (wL + wR)``
    (0 when both are zero). Independent of speed and of the corridor's scale.

    ``floor`` (rad/s): the regularised ratio ``(wL - wR) S / (S^2 + floor^2)`` with ``S =
    wL + wR``: the plain ratio where ``|S| >> floor`` and a smooth fall to 0 where the
    robot hardly moves and the ratio is one of two noises (a standing robot's)."""
    diff, total = omega_left - omega_right, omega_left + omega_right
    plain = safe_div(diff, total, eps=1e-6)  # floor 0: exactly the plain ratio
    return jnp.where(floor > 0, safe_div(diff * total, total * total + floor * floor, eps=1e-12), plain)


def centring(imb, previous_imbalance, *, gain, damping, dt, rate=None):
    """Turn-rate command (rad/s, CCW positive) that balances the lateral image speeds.

    Turns away from the faster side: ``-gain * (imb + damping * d imb / dt)``; the rate
    term (``damping`` in s) damps the weaving a purely proportional law produces. ``rate``
    (1/s): the imbalance's rate of change to use instead of the one-step difference (a
    ``filtered_rate``).
    """
    if rate is None:
        rate = (imb - previous_imbalance) / dt
    return -gain * (imb + damping * rate)


def filtered_rate(imb, previous_imbalance, previous_rate, *, time_constant, dt):
    """The imbalance's rate of change (1/s) through a first-order low-pass of
    ``time_constant`` s (backward Euler of ``s / (1 + T s)``):
    ``(T * previous_rate + imb - previous_imbalance) / (T + dt)``; ``T = 0``: the
    one-step difference. A step of the imbalance then turns into a rate that decays over
    ``T`` instead of one spike of ``step / dt``."""
    return (time_constant * previous_rate + imb - previous_imbalance) / (time_constant + dt)


def speed_control(speed, omega_left, omega_right, *, setpoint, gain):
    """Forward-speed command (m/s) holding ``omega_left + omega_right`` at ``setpoint``.

    Multiplicative update ``v * (1 + gain * (S - sum) / S)``: on the midline of a corridor
    of width ``W`` the fixed point is ``v = S W / 4``.
    """
    err = (setpoint - (omega_left + omega_right)) / setpoint
    return speed * (1.0 + gain * err)


def frontal_stop(speed_command, frontal_range, *, stop_distance, softness=0.02):
    """Scale the speed command to zero as the frontal range falls to ``stop_distance`` (m).

    A ramp of width ``softness`` m keeps the rollout differentiable.
    """
    ramp = jnp.clip((frontal_range - stop_distance) / softness, 0.0, 1.0)
    return speed_command * ramp


@params_dataclass
class CentringParams:
    gain: float = param(2.0, low=0.0, high=20.0, unit="rad/s", doc="turn rate per unit normalised imbalance")
    damping: float = param(3.0, low=0.0, high=20.0, unit="s", doc="rate term of the centring law")
    rate_filter: float = param(0.0, low=0.0, high=10.0, unit="s",
                               doc="time constant of the rate term's first-order low-pass (0: the one-step "
                                   "difference)")
    motion_floor: float = param(0.0, low=0.0, high=10.0, unit="rad/s",
                                doc="image speed sum below which the imbalance fades to 0 (``imbalance``'s floor)")


@part
class Centring(Part):
    """Corridor centring: ``turn_command = centring(imbalance, ...)`` with the rate term
    low-passed by ``params.rate_filter`` s (``filtered_rate``). The first step sees no
    motion yet (no imbalance), the second has no previous imbalance to differentiate.
    State: the previous imbalance and rate. Writes ``turn_command`` and ``imbalance``.

    Why the filter: where the scene's depth steps (an obstacle's end passing through a
    lateral window) the image speeds step from one control period to the next (0.02-0.12
    rad/s, the obstacle task), and the one-step difference times ``gain * damping / dt``
    (60 at the defaults) turned each step into a turn command at the body's limit. With
    0.5 s, the obstacle task's pathwise gradient by the centring gain at 3 is -0.15
    instead of -121 (eight robots; its loss 0.051 both ways)."""

    name = "centring"
    Params = CentringParams
    reads = ("omega_left", "omega_right", "t", "dt")
    writes = ("turn_command", "imbalance")
    signals = ("turn_command",)

    def init(self, params, bus):
        z = jnp.zeros((), jnp.float32)
        return (z, z), {}

    def step(self, params, state, bus):
        prev_imb, prev_rate = state
        t, dt = bus["t"], bus["dt"]
        imb = imbalance(bus["omega_left"], bus["omega_right"], floor=params.motion_floor)
        imb = jnp.where(t > dt / 2, imb, 0.0)
        prev = jnp.where(t > 1.5 * dt, prev_imb, imb)
        rate = filtered_rate(imb, prev, prev_rate, time_constant=params.rate_filter, dt=dt)
        cmd = centring(imb, prev, gain=params.gain, damping=params.damping, dt=dt, rate=rate)
        return (imb, rate), {"turn_command": cmd, "imbalance": imb}


@params_dataclass
class CruiseParams:
    speed: float = param(0.12, low=0.0, high=1.0, unit="m/s", doc="commanded forward speed (and initial speed)")


@part
class CruiseSpeed(Part):
    """A constant speed command ``params.speed`` (the body starts at it)."""

    name = "cruise"
    Params = CruiseParams
    writes = ("speed_command",)

    def init(self, params, bus):
        return (), {"speed_command": jnp.asarray(params.speed, jnp.float32)}

    def step(self, params, state, bus):
        return (), {"speed_command": jnp.asarray(params.speed, jnp.float32)}


@params_dataclass
class SpeedParams:
    setpoint: float = param(1.0, low=0.0, high=20.0, low_open=True, unit="rad/s",
                            doc="target omega_left + omega_right")
    gain: float = param(0.3, low=0.0, high=2.0, doc="relative speed change per unit relative error")
    initial: float = param(0.12, low=0.0, high=1.0, low_open=True, unit="m/s", doc="initial speed")


@part
class SpeedControl(Part):
    """Speed control (Srinivasan et al. 1996): ``speed_command = speed_control(...)``."""

    name = "speed"
    Params = SpeedParams
    reads = ("speed", "omega_left", "omega_right")
    writes = ("speed_command",)

    def init(self, params, bus):
        return (), {"speed_command": jnp.asarray(params.initial, jnp.float32)}

    def step(self, params, state, bus):
        v = speed_control(bus["speed"], bus["omega_left"], bus["omega_right"], setpoint=params.setpoint,
                          gain=params.gain)
        return (), {"speed_command": v}


@params_dataclass
class StopParams:
    stop_distance: float = param(0.2, low=0.0, high=5.0, low_open=True, unit="m", doc="frontal stop distance")
    softness: float = param(0.15, low=0.0, high=2.0, low_open=True, unit="m",
                            doc="the speed ramps down over this range above the stop distance")


@part
class FrontalStop(Part):
    """Slows the ``speed_command`` of the parts before it to zero as the ``frontal_range``
    falls to ``params.stop_distance`` (``frontal_stop``)."""

    name = "stop"
    Params = StopParams
    reads = ("speed_command", "frontal_range")
    writes = ("speed_command",)
    signals = ()

    def step(self, params, state, bus):
        v = frontal_stop(bus["speed_command"], bus["frontal_range"], stop_distance=params.stop_distance,
                         softness=params.softness)
        return (), {"speed_command": v}


@params_dataclass
class TurnParams:
    rate: float = param(0.0, low=-10.0, high=10.0, unit="rad/s", doc="commanded turn rate (CCW positive)")


@part
class ConstantTurn(Part):
    """A constant turn-rate command ``params.rate``: straight paths (0) or circles."""

    name = "turn"
    Params = TurnParams
    writes = ("turn_command",)

    def step(self, params, state, bus):
        return (), {"turn_command": jnp.asarray(params.rate, jnp.float32)}


@params_dataclass
class WeaveParams:
    bias: float = param(0.0, low=-5.0, high=5.0, unit="rad/s", doc="constant part of the turn rate (CCW positive)")
    amplitude: float = param(0.0, low=0.0, high=5.0, unit="rad/s", doc="amplitude of the sinusoidal part")
    period: float = param(4.0, low=0.0, high=100.0, low_open=True, unit="s", doc="period of the sinusoidal part")


@part
class WeavingTurn(Part):
    """A scripted turn rate ``bias + amplitude * sin(2 pi t / period)``: straight paths,
    arcs and S-curves for open-loop path experiments (path integration)."""

    name = "weave"
    Params = WeaveParams
    reads = ("t",)
    writes = ("turn_command",)

    def step(self, params, state, bus):
        w = params.bias + params.amplitude * jnp.sin(2 * jnp.pi * bus["t"] / params.period)
        return (), {"turn_command": jnp.asarray(w, jnp.float32)}
