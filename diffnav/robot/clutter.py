"""The clutter robot's parts (Section 4, Fig. 6): straight segments, a map of obstacles
from image motion, and a smooth choice of a safe direction toward a goal.

- ``Segments``: the path in straight segments of ``params.length`` m; writes
  ``new_segment`` (bool, true on the step a segment ends and at the start) and
  ``segment`` (int32, the index of the current segment).
- ``ObstacleMap``: during a segment, each sector of the ring (``n_sectors`` Hann windows,
  ``overlap`` times their spacing wide) measures its image motion against the previous ring
  with the robot's known rotation removed (iterated I2A, or the generalised gradient
  scheme: ``method``); moving ``d`` m straight, an object at bearing ``theta`` and range
  ``r`` moves ``d sin(theta) / r`` rad in the image, so the inverse range of each sector
  is the least-squares slope of its image motions on the baselines ``d sin(theta)``
  (weighted by texture, the last ``memory`` steps counting most), with a far prior worth
  a fused baseline of ``prior_baseline`` (ridge: sectors near the heading, with next to
  no baseline, read far, not a spurious near range); each step's motion has a prior of
  no motion worth the texture gate's threshold (``energy_floor``: faint texture's motion
  is ill-conditioned). When the segment ends,
  each sector's estimate becomes a point of the map (world coordinates, at the sector's
  centroid of texture energy; ``capacity`` points, the oldest overwritten) with a
  confidence in [0, 1): ``P / (P + baseline^2)`` for the position's precision
  ``P = B (0.5 / r)^4`` (``B``: the fused squared baseline, m^2; range ``r`` m), times
  smooth gates that are 0 beyond ``max_range`` and nearer than ``min_range``. With
  ``detach`` (default) the map carries no pathwise derivative through what was seen, only
  through its parameters (through 1/range the derivative explodes along a closed loop of
  hard-edged images). On continuous images (soft-edged rings) the attached derivative is
  what the points do as the path moves: the obstacle task's ``soft_edges`` variant keeps
  it (there the danger ahead moved by 0.0200 for a gain step of 1e-3, the attached
  tangent said 0.0201, the detached one 8e-5).
- ``GoalSeeker``: at each new segment, scores ``n_directions`` directions by their angle
  from the goal (alternately offset by ``+-zigzag``: the zig-zag that widens the view),
  the map's confidence-weighted points inside a corridor of half-width ``margin`` along
  each direction up to ``lookahead`` m, and the angle from the last direction; the new
  heading is the soft arg-max of those scores (``soft_heading``: the best direction
  refined by a softmax with ``temperature`` over its neighbours), so that every parameter
  has a gradient. It then turns toward the heading and
  moves at ``speed`` (slower while the heading is far off), stopping at the goal.
- ``AvoidAhead``: for other robots (the corridor robot), the map's danger of the present
  heading blends the turn command toward the free way round an obstacle ahead.

Angles are radians, counter-clockwise; bearings relative to the robot's heading.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rendering.checks import check_int, check_positive, safe_div

from ..vision.gradient import gradient_ring
from ..vision.ring import i2a_ring_local, relative_texture, ring_windows, shift_ring
from .params import param, params_dataclass
from .part import Part, part

__all__ = ["AvoidAhead", "GoalSeeker", "MapState", "ObstacleMap", "Segments", "direction_scores", "soft_heading"]


@params_dataclass
class SegmentParams:
    length: float = param(0.2, low=0.02, high=3.0, unit="m", doc="length of a straight segment")


@part
class Segments(Part):
    """Straight segments of ``params.length`` m (default ``length``; see the module
    docstring). State: the distance into the current segment (m) and its index."""

    length: float = 0.2  # m: the default of ``params.length``

    def __post_init__(self):
        check_positive("Segments.length", self.length)

    name = "segment"
    Params = SegmentParams
    reads = ("speed", "dt")
    writes = ("new_segment", "segment")
    signals = ("segment",)

    def default_params(self):
        return self.Params(length=self.length)

    def init(self, params, bus):
        z = jnp.zeros((), jnp.float32)
        return (z, jnp.zeros((), jnp.int32)), {"new_segment": jnp.ones((), bool), "segment": jnp.zeros((), jnp.int32)}

    def step(self, params, state, bus):
        dist, index = state
        dist = dist + bus["speed"] * bus["dt"]
        new = dist >= params.length
        dist = jnp.where(new, 0.0, dist)
        index = index + new.astype(jnp.int32)
        return (dist, index), {"new_segment": new, "segment": index}


class MapState(NamedTuple):
    """``ring``: the previous ring; ``num``, ``den`` (n_sectors,): the segment's sums
    ``sum w b delta`` and ``sum w b^2``; ``points`` (capacity, 2) m; ``confidence``
    (capacity,); ``next``: the slot the next segment's first point goes to."""

    ring: jax.Array
    num: jax.Array
    den: jax.Array
    points: jax.Array
    confidence: jax.Array
    next: jax.Array


@params_dataclass
class MapParams:
    min_texture: float = param(3e-3, low=0.0, high=1.0, low_open=True, unit="1/unit^2",
                               doc="texture energy relative to the rings' contrast (vision.relative_texture) "
                                   "below which a sector's motion is gated out")
    turn_tolerance: float = param(0.5, low=0.0, high=10.0, low_open=True, unit="rad/s",
                                  doc="motions measured while turning faster count less: weight exp(-(turn/tol)^2)")
    baseline: float = param(0.02, low=0.0, high=1.0, low_open=True, unit="m",
                            doc="fused baseline at which a point 0.5 m away has confidence one half")
    memory: float = param(6.0, low=1.0, high=100.0, unit="steps",
                          doc="the fusion's memory: earlier steps' motions count exp(-age / memory)")
    prior_baseline: float = param(1e-3, low=0.0, high=0.1, low_open=True, unit="m",
                                  doc="a far prior on each sector's inverse range, worth this fused baseline: "
                                      "1/range = sum w b delta / (sum w b^2 + prior_baseline^2)")


@functools.lru_cache(maxsize=8)
def _sectors(n_units: int, n_sectors: int, overlap: float):
    """Windows (n_sectors, n_units), their centres (rad) and each unit's angle from each
    centre (n_sectors, n_units), rad."""
    centres = 2 * math.pi * np.arange(n_sectors) / n_sectors
    win = ring_windows(n_units, centres, overlap * 2 * math.pi / n_sectors, shape="hann")
    az = 2 * math.pi * np.arange(n_units) / n_units
    offset = np.angle(np.exp(1j * (az[None, :] - centres[:, None])))
    return win, centres.astype(np.float32), (win * offset).astype(np.float32)


@part
class ObstacleMap(Part):
    """A map of obstacle points from the ring's image motion (see the module docstring):
    each sector's motion by iterated I2A (``method="i2a"``) or by the generalised gradient
    scheme (``"gradient"``, the paper's clutter robot's, accurate for motions well under
    the texture's half period).
    Writes ``map_points`` (capacity, 2) m (world x, y), ``map_confidence`` (capacity,) in
    [0, 1) (0: an empty slot) and ``sector_range`` (n_sectors,) m, the last segment's
    ranges by bearing (sector ``k`` centred on ``2 pi k / n_sectors`` from ahead)."""

    n_sectors: int = 36
    overlap: float = 2.0
    capacity: int = 576
    iterations: int = 3
    max_shift: float = 6.0
    max_range: float = 3.0
    min_range: float = 0.07
    detach: bool = True
    method: str = "i2a"

    name = "map"
    Params = MapParams
    reads = ("ring", "pose", "speed", "turn", "dt", "new_segment")
    writes = ("map_points", "map_confidence", "sector_range")
    signals = ()

    def __post_init__(self):
        check_int("ObstacleMap.n_sectors", self.n_sectors, minimum=2)
        check_positive("ObstacleMap.overlap", self.overlap)
        check_int("ObstacleMap.capacity", self.capacity, minimum=self.n_sectors)
        check_int("ObstacleMap.iterations", self.iterations, minimum=1)
        check_positive("ObstacleMap.max_shift", self.max_shift)
        check_positive("ObstacleMap.max_range", self.max_range)
        check_positive("ObstacleMap.min_range", self.min_range)
        if self.method not in ("i2a", "gradient"):
            raise ValueError(f"ObstacleMap.method must be 'i2a' or 'gradient', got {self.method!r}")

    def init(self, params, bus):
        k, c = self.n_sectors, self.capacity
        z = jnp.zeros((k,), jnp.float32)
        st = MapState(bus["ring"], z, z, jnp.zeros((c, 2), jnp.float32), jnp.zeros((c,), jnp.float32),
                      jnp.zeros((), jnp.int32))
        return st, {"map_points": st.points, "map_confidence": st.confidence,
                    "sector_range": jnp.full((k,), self.max_range, jnp.float32)}

    def step(self, params, st: MapState, bus):
        ring, dt, pose, speed, turn = bus["ring"], bus["dt"], bus["pose"], bus["speed"], bus["turn"]
        if self.detach:
            # the map is the controller's data: no pathwise derivative through what the
            # robot saw (through 1/range it grows without bound along a closed loop:
            # 1.9e11 for the direction margin after 150 steps), only through its parameters
            ring, pose, speed, turn = jax.lax.stop_gradient((ring, pose, speed, turn))
        n = ring.shape[-1]
        windows, centres, moment = _sectors(n, self.n_sectors, self.overlap)
        unit = 2 * math.pi / n
        # the rotation since the previous ring (known: the turn rate) is taken out first
        derotated = shift_ring(ring, turn * dt / unit)
        # relative texture per unit energy (vision.relative_texture): 1 / the rings' contrast
        per_energy = relative_texture(1.0, st.ring, derotated)
        # a prior of no motion worth the texture gate's threshold (relative energy
        # min_texture): the motion of a faint texture is ill-conditioned (num / den of
        # two small sums, its derivative going as 1 / energy)
        floor = params.min_texture / per_energy
        if self.method == "gradient":  # the generalised gradient scheme, in one step
            est = gradient_ring(st.ring, derotated, window=windows, energy_floor=floor)
        else:  # iterated I2A (reaches further: the motions of near objects)
            est = i2a_ring_local(st.ring, derotated, window=windows, iterations=self.iterations,
                                 max_shift=self.max_shift, energy_floor=floor)
        delta = est.value * unit  # rad, positive counter-clockwise
        # the texture gate r^4 / (r^4 + m^4) of the relative texture r (texture_gate's
        # r^2 / (r^2 + m^2) squared in odds): the motion of a sector of faint texture
        # (r well under m) is ill-conditioned, its derivative going as 1 / r; measured
        # (the obstacle variant): a soft edge's tail crossing a rear sector for one step,
        # r = m / 5, read 3.9 units of motion changing at 2300 units per unit damping,
        # passed at the r^2 gate's 0.04 (0.0016 at r^4); written in odds of the r^2 gate
        # g (texture_gate's), whose denominator is at least 1/2: r^4 and m^4 underflow
        r2 = (est.confidence * per_energy) ** 2
        g = r2 / (r2 + jnp.asarray(params.min_texture, jnp.float32) ** 2)
        gate = g * g / (g * g + (1 - g) * (1 - g))
        w = gate * jnp.exp(-((turn / params.turn_tolerance) ** 2))
        b = speed * dt * jnp.sin(centres)  # m: each sector's baseline this step
        keep = jnp.exp(-1.0 / params.memory)
        num, den = keep * st.num + w * b * delta, keep * st.den + w * b * b
        # at the segment's end: inverse range by least squares, a point per sector
        # with a far prior (ridge): a sector with next to no baseline (near the heading:
        # b = speed dt sin(centre)) would read num / den of two round-offs, a spurious
        # near range whose derivative goes as 1 / den; measured (the obstacle variant,
        # damping 6): 0.13 m at d range / d damping = 105, 3 m (none) 1e-3 away
        rho = num / (den + params.prior_baseline**2)
        rho_min = 1.0 / self.max_range
        far_ok = jax.nn.sigmoid((rho - rho_min) * self.max_range * 10.0)  # 0 beyond max_range (or negative)
        rng = 1.0 / jnp.maximum(rho, rho_min)
        near_ok = jax.nn.sigmoid((rng - self.min_range) / 0.01)  # 0 nearer than the robot could be
        # the position's precision falls as range^4 (sigma_r = r^2 sigma_rho): half
        # confidence for a point at 0.5 m whose fused baseline is params.baseline
        precision = den / (rng / 0.5) ** 4
        conf = far_ok * near_ok * precision / (precision + params.baseline**2)
        # the bearing: each sector's centroid of texture energy (an object's edge, not the
        # sector's middle)
        fx = 0.5 * (jnp.roll(ring, -1) - jnp.roll(ring, 1))
        e = fx * fx
        bearing = centres + safe_div(jnp.asarray(moment) @ e, jnp.asarray(windows) @ e, eps=1e-12)
        ang = pose[2] + bearing
        pts = pose[:2][None, :] + rng[:, None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)
        new = bus["new_segment"]
        slots = (st.next + jnp.arange(self.n_sectors)) % self.capacity
        points = jnp.where(new, st.points.at[slots].set(pts), st.points)
        confidence = jnp.where(new, st.confidence.at[slots].set(conf), st.confidence)
        nxt = jnp.where(new, (st.next + self.n_sectors) % self.capacity, st.next)
        zero = jnp.zeros_like(num)
        out = MapState(ring, jnp.where(new, zero, num), jnp.where(new, zero, den), points, confidence, nxt)
        return out, {"map_points": points, "map_confidence": confidence, "sector_range": rng}


def direction_scores(xy, directions, points, confidence, *, margin, lookahead, softness=0.03):
    """Danger (n_directions,) in [0, 1) of moving from ``xy`` (2,) along each of
    ``directions`` (n_directions,) rad: ``1 - exp(-sum_p c_p s_p)`` over the map's points
    (m,  2) of confidence ``c_p``, where ``s_p`` is a smooth indicator (edges ``softness``
    m) of the point lying ahead, within ``lookahead`` m along the direction and within
    ``margin`` m of its axis."""
    u = jnp.stack([jnp.cos(directions), jnp.sin(directions)], -1)  # (D, 2)
    q = points - xy[None, :]  # (m, 2)
    along = u @ q.T  # (D, m)
    across = u[:, 0:1] * q[None, :, 1] - u[:, 1:2] * q[None, :, 0]
    s = (jax.nn.sigmoid((margin - jnp.abs(across)) / softness) * jax.nn.sigmoid(along / softness)
         * jax.nn.sigmoid((lookahead - along) / softness))
    return 1.0 - jnp.exp(-(s @ confidence))


def soft_heading(directions, cost, temperature, *, window: int = 3):
    """The soft arg-min of ``cost`` over ``directions`` (n,) rad, evenly spaced: the best
    direction refined by the ``softmax(-cost / temperature)``-weighted mean of the angles
    from it to the directions within ``window`` places of it on either side. Smooth in the
    costs and the temperature except where the best direction changes; unlike a softmax
    mean over all directions, it never averages two good ways round an obstacle into the
    obstacle."""
    n = directions.shape[0]
    best = jnp.argmin(cost)
    idx = (best + jnp.arange(-window, window + 1)) % n
    c, a = cost[idx], directions[idx]
    w = jax.nn.softmax(-(c - jax.lax.stop_gradient(jnp.min(c))) / temperature)
    h0 = jax.lax.stop_gradient(directions[best])
    off = jnp.arctan2(jnp.sin(a - h0), jnp.cos(a - h0))
    return h0 + jnp.sum(w * off)


@params_dataclass
class SeekParams:
    goal_x: float = param(4.0, unit="m", doc="goal, world x")
    goal_y: float = param(0.0, unit="m", doc="goal, world y")
    speed: float = param(0.15, low=0.0, high=1.0, low_open=True, unit="m/s", doc="cruising speed")
    temperature: float = param(0.05, low=0.0, high=10.0, low_open=True, doc="of the soft arg-max over directions")
    margin: float = param(0.11, low=0.0, high=1.0, low_open=True, unit="m",
                          doc="half-width of the corridor a direction must keep free")
    lookahead: float = param(0.8, low=0.0, high=5.0, low_open=True, unit="m", doc="how far ahead a direction is checked")
    danger: float = param(4.0, low=0.0, high=100.0, doc="cost of a direction blocked with certainty")
    zigzag: float = param(0.35, low=0.0, high=1.5, unit="rad", doc="alternate offset of the preferred direction")
    persistence: float = param(1.0, low=0.0, high=10.0, doc="cost per unit (1 - cos) of turning from the last heading")
    turn_gain: float = param(3.0, low=0.0, high=20.0, low_open=True, unit="1/s", doc="turn rate per rad of heading error")
    goal_radius: float = param(0.1, low=0.0, high=1.0, low_open=True, unit="m", doc="stop this near the goal")


@part
class GoalSeeker(Part):
    """Chooses a safe heading toward the goal at every new segment and steers to it (see
    the module docstring). Writes ``speed_command``, ``turn_command``, ``heading`` (rad,
    the chosen world direction), ``goal_distance`` (m) and ``danger_ahead`` (the chosen
    direction's danger)."""

    n_directions: int = 36

    name = "seek"
    Params = SeekParams
    reads = ("pose", "map_points", "map_confidence", "new_segment", "segment")
    writes = ("speed_command", "turn_command", "heading", "goal_distance", "danger_ahead")
    signals = ("heading", "goal_distance", "danger_ahead")

    def __post_init__(self):
        check_int("GoalSeeker.n_directions", self.n_directions, minimum=4)

    def _choose(self, params, pose, previous, points, confidence, segment):
        g = jnp.stack([params.goal_x, params.goal_y]) - pose[:2]
        dist = jnp.sqrt(jnp.sum(g * g) + 1e-12)
        goal = jnp.arctan2(g[1], g[0])
        side = jnp.where(segment % 2 == 0, 1.0, -1.0)
        preferred = goal + side * params.zigzag * jnp.tanh(dist / params.lookahead)
        dirs = jnp.asarray(2 * np.pi * np.arange(self.n_directions) / self.n_directions, jnp.float32)
        danger = direction_scores(pose[:2], dirs, points, confidence, margin=params.margin,
                                  lookahead=jnp.minimum(params.lookahead, dist))
        cost = (1 - jnp.cos(dirs - preferred)) + params.danger * danger + params.persistence * (1 - jnp.cos(dirs - previous))
        return soft_heading(dirs, cost, params.temperature), dist

    def _outputs(self, params, pose, heading, dist, points, confidence):
        # the last stretch (under half the lookahead, checked when the segment began) aims
        # at the goal itself, so that a segment does not carry the robot past it
        g = jnp.stack([params.goal_x, params.goal_y]) - pose[:2]
        a = jax.nn.sigmoid((params.lookahead / 2 - dist) / 0.03)
        steer = jnp.arctan2((1 - a) * jnp.sin(heading) + a * g[1] / dist, (1 - a) * jnp.cos(heading) + a * g[0] / dist)
        err = jnp.arctan2(jnp.sin(steer - pose[2]), jnp.cos(steer - pose[2]))
        arrive = jax.nn.sigmoid((dist - params.goal_radius) / 0.02)
        speed = params.speed * ((1 + jnp.cos(err)) / 2) ** 4 * arrive
        ahead = direction_scores(pose[:2], heading[None], points, confidence, margin=params.margin,
                                 lookahead=jnp.minimum(params.lookahead, dist))[0]
        return {"speed_command": speed, "turn_command": params.turn_gain * err * arrive, "heading": heading,
                "goal_distance": dist, "danger_ahead": ahead}

    def init(self, params, bus):
        pose, pts, conf = bus["pose"], bus["map_points"], bus["map_confidence"]
        heading, dist = self._choose(params, pose, pose[2], pts, conf, bus["segment"])
        return heading, self._outputs(params, pose, heading, dist, pts, conf)

    def step(self, params, heading, bus):
        pose, pts, conf = bus["pose"], bus["map_points"], bus["map_confidence"]
        new_heading, dist = self._choose(params, pose, heading, pts, conf, bus["segment"])
        heading = jnp.where(bus["new_segment"], new_heading, heading)
        return heading, self._outputs(params, pose, heading, dist, pts, conf)


@params_dataclass
class AvoidParams:
    margin: float = param(0.08, low=0.0, high=1.0, low_open=True, unit="m",
                          doc="half-width of the corridor ahead that must be free")
    urgency: float = param(3.0, low=0.0, high=50.0, low_open=True,
                           doc="the override's weight is 1 - (1 - danger)^urgency")
    lookahead: float = param(0.6, low=0.0, high=5.0, low_open=True, unit="m", doc="how far ahead to look")
    danger: float = param(4.0, low=0.0, high=100.0, doc="cost of a direction blocked with certainty")
    temperature: float = param(0.05, low=0.0, high=10.0, low_open=True, doc="of the soft arg-max over directions")
    gain: float = param(3.0, low=0.0, high=20.0, low_open=True, unit="1/s", doc="turn rate per rad toward the free way")


@part
class AvoidAhead(Part):
    """An obstacle ahead overrides the turn command of the controllers before it: with the
    danger ``d`` (in [0, 1), ``direction_scores``) of the present heading in the map and
    ``a = 1 - (1 - d)^urgency``, the turn becomes ``(1 - a) * turn_command + a * gain * (h - yaw)``, ``h`` the soft arg-max of
    the directions' deviation from the heading plus ``danger`` times their danger, among
    the directions within ``max_deviation_deg`` of the heading (a way forward). Writes
    ``turn_command`` and ``avoiding`` (``a``)."""

    n_directions: int = 36
    max_deviation_deg: float = 60.0

    name = "avoid"
    Params = AvoidParams
    reads = ("pose", "map_points", "map_confidence", "turn_command")
    writes = ("turn_command", "avoiding")
    signals = ("avoiding",)

    def step(self, params, state, bus):
        pose, pts, conf = bus["pose"], bus["map_points"], bus["map_confidence"]
        dirs = jnp.asarray(2 * np.pi * np.arange(self.n_directions) / self.n_directions, jnp.float32)
        danger = direction_scores(pose[:2], dirs, pts, conf, margin=params.margin, lookahead=params.lookahead)
        dev = 1 - jnp.cos(dirs - pose[2])
        # only ways forward: directions more than max_deviation_deg off the heading are out
        out = jax.nn.relu(dev - (1 - math.cos(math.radians(self.max_deviation_deg)))) * 100.0
        h = soft_heading(dirs, dev + params.danger * danger + out, params.temperature)
        d = direction_scores(pose[:2], pose[2:3], pts, conf, margin=params.margin, lookahead=params.lookahead)[0]
        a = 1 - (1 - d) ** params.urgency
        err = jnp.arctan2(jnp.sin(h - pose[2]), jnp.cos(h - pose[2]))
        return (), {"turn_command": (1 - a) * bus["turn_command"] + a * params.gain * err, "avoiding": a}
