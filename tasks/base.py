"""The task protocol: one object per experiment of the paper.

A ``Task`` says what the experiment is, top to bottom:

- ``name``, ``description`` (one line), ``reference``: the paper's values, each a ``Ref``
  (the allowed range of one metric);
- ``worlds(key, n)``: a ``Worlds`` batch of ``n`` seeded, randomisable scenes (stacked,
  one capacity) and their per-world facts (``info``: widths, grating speeds, ...);
- ``robot()``: the setup (a ``diffnav.robot.Robot``, or for open-loop experiments the
  camera rig they image with) and its default parameters;
- ``starts(key, n, worlds)``: (n, 3) start poses (x, y, yaw), checked by ``check_start``;
- ``simulate(setup, params, worlds, starts, key)``: the signals, a ``Bundle`` of per-robot
  arrays (n, T, ...) with the worlds' facts under ``signals.world`` and the parameters
  under ``signals.params`` (so a loss can depend on set points); for closed-loop
  tasks a batch of rollouts, for open-loop ones the vision algorithm on rendered images;
- ``loss(signals)``: a differentiable scalar, the quantity a user would tune for;
- ``metrics(signals)``: named scalars (``jnp``), compared with the reference by
  ``verdict(metrics)``: one ``Check`` each (measured, allowed, pass).

``task.run(...)`` does all of it for a seed and returns a ``Result``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import rendering as R
from diffnav import robot as rb
from diffnav.robot import Bundle
from diffnav.robot import params as P

__all__ = ["Check", "OpenLoopTask", "Ref", "Result", "Task", "Worlds", "batched_rollout", "check_flag", "check_range_pair",
           "check_spreads", "first_crossing", "per_robot", "rng_from", "rollouts"]


@dataclasses.dataclass(frozen=True)
class Ref:
    """The allowed range ``[low, high]`` of a metric (None: unbounded) and where the
    reference comes from (``source``: the paper's figure, table or text)."""

    low: float | None = None
    high: float | None = None
    source: str = ""

    @classmethod
    def at_most(cls, x: float, source: str = "") -> "Ref":
        return cls(None, x, source)

    @classmethod
    def at_least(cls, x: float, source: str = "") -> "Ref":
        return cls(x, None, source)

    @classmethod
    def near(cls, value: float, tol: float, source: str = "") -> "Ref":
        return cls(value - tol, value + tol, source)

    def allowed(self) -> str:
        if self.low is None and self.high is None:
            return "any"
        if self.low is None:
            return f"<= {self.high:g}"
        if self.high is None:
            return f">= {self.low:g}"
        if self.low == self.high:
            return f"== {self.low:g}"
        return f"[{self.low:g}, {self.high:g}]"

    def passes(self, measured: float) -> bool:
        """Whether ``measured`` lies in the range, to float32's precision (metrics are
        float32: a success rate of 95 of 100 is 0.94999999)."""
        if not math.isfinite(measured):
            return False
        tol = lambda x: 1e-6 * max(1.0, abs(x))  # noqa: E731
        return ((self.low is None or measured >= self.low - tol(self.low))
                and (self.high is None or measured <= self.high + tol(self.high)))


class Check(NamedTuple):
    """One reference value: the metric's ``name``, the ``measured`` value, what is
    ``allowed`` and whether it ``passed``."""

    name: str
    measured: float
    allowed: str
    passed: bool

    def as_dict(self) -> dict:
        return {"name": self.name, "measured": self.measured, "allowed": self.allowed, "pass": self.passed}


class Worlds(NamedTuple):
    """A batch of worlds: ``scenes`` stacked along a leading axis (n, ...) and ``info``, a
    ``Bundle`` of per-world arrays (n, ...) (the facts metrics need)."""

    scenes: R.Scene
    info: Bundle


class Result(NamedTuple):
    """What ``Task.run`` returns: the task's name, metrics (floats), checks, whether all
    passed, the signals, the parameters, the seed, and the ``worlds`` and ``starts`` (n, 3)
    the robots ran in (for plots)."""

    task: str
    metrics: dict
    checks: list
    passed: bool
    signals: Bundle
    params: Any
    seed: int
    worlds: Any = None
    starts: Any = None

    def summary(self) -> str:
        lines = [f"{self.task}: {'PASS' if self.passed else 'FAIL'}"]
        for c in self.checks:
            lines.append(f"  [{'x' if c.passed else ' '}] {c.name:36s} {c.measured:12.6g}   allowed {c.allowed}")
        return "\n".join(lines)


def _shared_params(x, robot, params):
    scene, key, pose = x
    return rb.rollout(robot, params, scene, key, pose)[1]


def _own_params(x, robot):
    params, scene, key, pose = x
    return rb.rollout(robot, params, scene, key, pose)[1]


def rollouts(robot: rb.Robot, params, scenes: R.Scene, keys, poses, *, per_robot_params: bool = False):
    """The signals of one rollout per robot (``batched_rollout``), traceable: under ``jit``
    or ``grad``. The robots are split over every JAX device (``diffnav.sharded_map``:
    several GPUs, or CPU devices from ``jax_num_cpu_devices``) and batched with ``vmap``
    on each; on one device, ``vmap``."""
    from diffnav.batching import sharded_map

    if per_robot_params:
        return sharded_map(_own_params, chunk=None)((params, scenes, keys, poses), robot)
    return sharded_map(_shared_params, chunk=None)((scenes, keys, poses), robot, params)


@functools.partial(jax.jit, static_argnames=("per_robot_params",))
def _batched(robot, params, scenes, keys, poses, per_robot_params=False):
    return rollouts(robot, params, scenes, keys, poses, per_robot_params=per_robot_params)


def batched_rollout(robot: rb.Robot, params, scenes: R.Scene, keys, poses, *, per_robot_params: bool = False):
    """Signals of one rollout per row of ``poses`` (n, 3) in the stacked ``scenes`` (n, ...),
    with ``params`` shared (or, with ``per_robot_params``, one per robot along each leaf's
    leading axis). Compiled once per robot, capacity and batch size; spread over the
    devices there are (``rollouts``)."""
    from diffnav.distributed import gather

    # several processes (jax.distributed): each computed its share; every one gets the whole
    return gather(_batched(robot, params, scenes, keys, jnp.asarray(poses, jnp.float32),
                           per_robot_params=per_robot_params))


def _with_mjx(robot: rb.Robot, params):
    """``robot`` with an MJX body in place of its kinematic one (footprint, noise and the
    command limits carried over)."""
    from diffnav.robot.mjx_body import MJXDrive

    old, kp = robot.body, params["body"]
    body = MJXDrive(radius=getattr(old, "radius", 0.05), noise=getattr(old, "noise", False))
    bp = body.Params(**{f: getattr(kp, f) for f in ("max_speed", "max_turn", "actuator_noise") if hasattr(kp, f)})
    return robot.replace(body=body), params.replace(body=bp)


def per_robot(params, n: int):
    """``params`` with every leaf repeated along a new leading axis of ``n`` robots (for a
    task's ``per_robot_params`` to replace some of them)."""
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.float32), (n,)), params)


def rng_from(key) -> np.random.Generator:
    """A NumPy generator seeded by a JAX key (for building randomised worlds in Python)."""
    return np.random.default_rng(int(_seed_of(key)))


# compiled once: op by op, the draw compiled each of its operations on first use (0.2 s)
_seed_of = jax.jit(lambda key: jax.random.randint(key, (), 0, 2**31 - 1))


def check_flag(name: str, value) -> bool:
    """``value`` if it is True or False, else ``ValueError`` naming ``name``."""
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return value


def check_spreads(*spreads) -> tuple[float, ...]:
    """Each ``(name, value, top)`` a number in [0, top] (else ``ValueError`` naming it and
    the range), as floats."""
    for name, v, top in spreads:
        if isinstance(v, bool) or not (isinstance(v, (int, float)) and 0 <= v <= top):
            raise ValueError(f"{name} must be a number in [0, {top:.3g}], got {v!r}")
    return tuple(float(v) for _, v, _ in spreads)


def check_range_pair(name: str, value, lo: float, hi: float, *, unit: str = "") -> tuple[float, float]:
    """``value`` a (low, high) pair of numbers with ``lo <= low <= high <= hi`` (else
    ``ValueError`` naming ``name`` and the bounds), as floats."""
    ok = (isinstance(value, (tuple, list)) and len(value) == 2
          and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
          and lo <= value[0] <= value[1] <= hi)
    if not ok:
        raise ValueError(f"{name} must be (low, high){unit} with {lo:g} <= low <= high <= {hi:g}, got {value!r}")
    return float(value[0]), float(value[1])


def first_crossing(values, along, level):
    """Per row of ``values`` (n, T), ``along`` (n, T) interpolated linearly where ``values``
    first reaches ``level`` (scalar or (n,)): an odometer's stop distance. A row that never
    reaches it is extrapolated in proportion, ``along[-1] * level / values[-1]``, one that
    has not moved (``values[-1] <= 1e-6``) as if it had moved ``1e-6``: far, but finite, so
    that losses and their gradients stay finite (an odometer whose image speeds are all
    gated out or held at 0 by a large I2A prior read ``inf`` before, and a loss of the
    ratio of two such stops NaN). Differentiable in ``values``, ``along`` and ``level``."""
    values, along = jnp.asarray(values), jnp.asarray(along)
    level = jnp.broadcast_to(jnp.asarray(level, values.dtype), values.shape[:1])[:, None]
    above = values >= level
    i = jnp.argmax(above, axis=1)
    reached = jnp.any(above, axis=1)
    rows = jnp.arange(values.shape[0])
    im = jnp.maximum(i - 1, 0)
    o1, o0 = values[rows, i], values[rows, im]
    d1, d0 = along[rows, i], along[rows, im]
    den = o1 - o0
    ok = (i > 0) & (jnp.abs(den) > 1e-12)
    f = jnp.where(ok, (level[:, 0] - o0) / jnp.where(ok, den, 1.0), 1.0)
    last, end = values[:, -1], along[:, -1]
    beyond = end * level[:, 0] / jnp.maximum(last, 1e-6)
    return jnp.where(reached, d0 + f * (d1 - d0), beyond)


class Task:
    """Base class of the paper's experiments (see the module docstring)."""

    name: str = ""
    description: str = ""
    reference: dict[str, Ref] = {}
    closed_loop: bool = True
    n_default: int = 8  # robots (worlds) of the full experiment
    n_quick: int = 2  # and of ``run(quick=True)``
    fixed_robots: bool = False  # True: ``worlds`` takes exactly ``n_default`` robots, no other number
    horizon: int = 200  # steps of the full experiment's rollouts
    horizon_quick: int | None = None  # and of the quick one (None: the same)
    tunable: tuple[str, ...] | None = None  # what ``diffnav tune`` tunes by default (None: every parameter)
    #: the useful ranges of tunable numbers, name -> (low, high) inside the declared range:
    #: where the task's gradients were measured to hold; ``tune`` and ``search``'s random
    #: points stay inside them unless given other ``bounds`` (``diffnav.coordinates``)
    bounds: dict[str, tuple[float, float]] = {}
    #: where the task's pathwise gradient is measured unreliable: why, in a sentence, and
    #: what to use instead (``diffnav tune`` prints it before descending); None: reliable
    gradient_note: str | None = None

    # -- a value: two tasks of one class and the same options are equal ----------------
    def _identity(self):
        """The class and every option as text (an array by its bytes): what makes two
        tasks the same experiment. ``jit`` takes a task as a static argument, so an equal
        task (``tasks.get`` called again) reuses the programs compiled for the first."""
        return type(self), tuple(sorted((k, P.text(v)) for k, v in vars(self).items()))

    def __eq__(self, other):
        return type(other) is type(self) and other._identity() == self._identity()

    def __hash__(self):
        return hash(self._identity())

    # -- what the experiment is ------------------------------------------------------
    def worlds(self, key, n: int) -> Worlds:
        raise NotImplementedError

    def robot(self, *, quick: bool = False):
        """The setup and its default parameters (``(Robot, params)`` for closed loops)."""
        raise NotImplementedError

    def starts(self, key, n: int, worlds: Worlds) -> np.ndarray:
        return np.tile(np.array([[0.3, 0.0, 0.0]], np.float32), (n, 1))

    def check_start(self, scene: R.Scene, pose, setup) -> None:
        """Raise ``ValueError`` for a start pose this task cannot start from: by default,
        one whose footprint touches an object."""
        rb.check_clearance(scene, pose, getattr(getattr(setup, "body", None), "radius", 0.0))

    def per_robot_params(self, params, worlds: Worlds):
        """Per-robot parameters (each leaf with a leading axis n), or None: shared."""
        return None

    def simulate(self, setup, params, worlds: Worlds, starts, key) -> Bundle:
        n = jnp.shape(starts)[0]
        keys = jax.random.split(key, n)
        per = self.per_robot_params(params, worlds)
        sig = batched_rollout(setup, params if per is None else per, worlds.scenes, keys, starts,
                              per_robot_params=per is not None)
        return Bundle({**sig, "world": worlds.info, "params": params})

    def loss(self, signals: Bundle):
        raise NotImplementedError

    def objective(self, setup, worlds: Worlds, starts, key):
        """``params -> loss(simulate(...))`` on a fixed batch: the function tuning descends
        (differentiable in every parameter leaf)."""
        return lambda params: self.loss(self.simulate(setup, params, worlds, starts, key))

    def metrics(self, signals: Bundle) -> dict:
        raise NotImplementedError

    def figure(self, result: "Result"):
        """The experiment's own figure (a matplotlib ``Figure``) of a run, or None; the
        command line's ``run`` saves it as ``figure.png``."""
        return None

    def verdict(self, metrics: dict) -> list[Check]:
        """One ``Check`` per reference value."""
        out = []
        for name, ref in self.reference.items():
            m = float(np.asarray(metrics[name]))
            out.append(Check(name, m, ref.allowed(), ref.passes(m)))
        return out

    # -- running it ------------------------------------------------------------------
    def setup(self, *, quick: bool = False, horizon: int | None = None):
        """``robot()`` with the experiment's horizon (full, quick, or ``horizon``)."""
        setup, params = self.robot()
        if isinstance(setup, rb.Robot):
            h = horizon or (self.horizon_quick if quick and self.horizon_quick else self.horizon)
            setup = setup.replace(horizon=h)
            if getattr(self, "dynamics", "kinematic") == "mjx":
                setup, params = _with_mjx(setup, params)
        return setup, params

    def worlds_for(self, key, n: int, setup) -> Worlds:
        """The worlds ``batch`` draws for ``setup`` (its horizon, say): by default
        ``worlds(key, n)``."""
        return self.worlds(key, n)

    def batch(self, key, n: int, setup) -> tuple[Worlds, np.ndarray]:
        """Worlds and checked starts for ``n`` robots (a ``fixed_robots`` task: ``n_default``
        and no other number): ``draw`` then ``check_batch``."""
        worlds, starts = self.draw(key, n, setup)
        self.check_batch(worlds, starts, setup)
        return worlds, starts

    def draw(self, key, n: int, setup) -> tuple[Worlds, np.ndarray]:
        """``batch``'s worlds and starts, the starts not yet checked (``check_batch``)."""
        if self.fixed_robots and n != self.n_default:
            raise ValueError(f"{self.name} runs exactly {self.n_default} robots, got {n}")
        kw, ks = jax.random.split(key)
        worlds = self.worlds_for(kw, n, setup)
        starts = np.asarray(self.starts(ks, n, worlds), np.float32)
        if starts.shape != (n, 3):
            raise ValueError(f"{self.name}: starts must have shape ({n}, 3), got {starts.shape}")
        return worlds, starts

    def check_batch(self, worlds: Worlds, starts, setup) -> None:
        """``check_start`` for each robot of a drawn batch (``ValueError`` naming the first
        start that fails)."""
        host = jax.device_get(worlds.scenes)  # sliced on the host: 42 leaves x n robots of jnp
        for i in range(len(starts)):          # slicing cost 2.7 s of 128 rooms' 5.4 s
            scene = jax.tree_util.tree_map(lambda a, i=i: a[i], host)
            self.check_start(scene, starts[i], setup)

    def run(self, *, n: int | None = None, seed: int = 0, params=None, quick: bool = False,
            horizon: int | None = None) -> Result:
        """Run the experiment: ``n`` robots (default: the full or quick size), seeded."""
        n = n or (self.n_quick if quick else self.n_default)
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n (robots) must be an integer >= 1, got {n!r}")
        setup, default = self.setup(quick=quick, horizon=horizon)
        params = default if params is None else params
        if isinstance(setup, rb.Robot):
            setup.check_params(params)
        key = jax.random.PRNGKey(seed)
        kb, ksim = jax.random.split(key)
        worlds, starts = self.batch(kb, n, setup)
        signals = self.simulate(setup, params, worlds, starts, ksim)
        metrics = {k: float(np.asarray(v)) for k, v in self.metrics(signals).items()}
        checks = self.verdict(metrics)
        return Result(self.name, metrics, checks, all(c.passed for c in checks), signals, params, seed, worlds, starts)


class OpenLoopTask(Task):
    """An experiment without a rollout: ``simulate`` runs the vision algorithm on rendered
    images; the setup is the camera rig (static), the starts are the camera's poses."""

    closed_loop = False

    def starts(self, key, n: int, worlds: Worlds):
        return np.zeros((n, 3), np.float32)

    def check_start(self, scene, pose, setup) -> None:
        return None  # the cameras stand where the experiment puts them
