"""Gradient tuning of a task's parameters with optax.

``tune(task, names=("centring.gain", ...))`` descends the gradient of ``task.loss``
through renderer, vision, controller and dynamics, over freshly randomised worlds every
iteration, and reports the loss on a fixed set of validation worlds it never trains on.
Parameters move in unconstrained coordinates (``to_unconstrained``: a logit between the
declared bounds, a log above a lower bound alone), so every step stays inside the ranges
declared beside each field. One step is compiled once; later iterations reuse it.

A run with ``checkpoint=DIR`` saves its state (parameters, optimiser state, iteration,
history) atomically every ``every`` iterations and on Ctrl-C (the last whole iteration);
``resume=True`` continues from it and
reaches the same result, bit for bit, as an uninterrupted run. A new run (``resume=False``)
into a folder that holds a checkpoint is refused: a run is never written over.
"""

from __future__ import annotations

import collections
import concurrent.futures
import functools
import hashlib
import json
import math
import os
import pickle
import tempfile
import time
import warnings
from collections.abc import Mapping
from typing import Any, NamedTuple, Sequence

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import optax

from .robot import params as P
from .coordinates import check_start, from_unconstrained, to_unconstrained, tuning_ranges
from .smoothed import Smoothed, smoothed_value_and_grad

__all__ = ["FORWARD_MAX", "GRADIENTS", "OPTIMIZERS", "TANGENT_BOUND", "FixedWorldsWarning", "Smoothed", "TuneResult",
           "bounded",
           "from_unconstrained", "to_unconstrained", "tune", "validation", "value_and_grad"]

OPTIMIZERS = ("adam", "adamw", "sgd", "rmsprop", "adabelief", "lion")  # by name: ``tune(optimizer="sgd")``
TRACES = collections.Counter()  # how often each compiled function was traced (tests count them)


class TuneResult(NamedTuple):
    """``params``: the tuned parameters (the best on the validation worlds); ``history``:
    per iteration ``loss``, ``val_loss``, ``grad_norm``, ``skipped``, ``rescaled``, ``seconds`` and
    ``params`` (the tuned values after it); ``best_val_loss``;
    ``start_val_loss``: the validation loss before tuning."""

    params: Any
    history: dict
    best_val_loss: float
    start_val_loss: float
    iterations: int


def _subset(params, names):
    flat = P.flatten(params)
    if names is None:
        names = tuple(flat)
    names = tuple(names)
    unknown = [n for n in names if n not in flat]
    if unknown:
        raise ValueError(f"unknown parameter {unknown[0]!r} to tune; known: {', '.join(flat)}")
    if not names:
        raise ValueError("names must name at least one parameter to tune")
    return names


def _params(base, z, names, ranges):
    return P.replace(base, {n: from_unconstrained(z[n], ranges[n]) for n in names})


GRADIENTS = ("auto", "forward", "reverse")
FORWARD_MAX = 8  # ``gradient="auto"``: forward mode up to this many tuned numbers
# forward mode: each robot's state tangents bounded at every step (``Robot.tangent_bound``);
# Measured (odometry, every parameter drawn in its range, centring gains 16.3-16.5 with
# dampings 8-18 s: the robots weave): the derivative grew by about 1.35x a step, 2e34 at
# step 262 of 480, and the loss's gradient was NaN in 3 of 50 draws. With the bound
# (2026-12-25, odometry's 25 robots, 480 steps): at gains 0.7 and 2 the gradient the same
# within float32 rounding (1e-5 of it), at 12 and 18, where the robots weave, 6e11 and
# 1e12 instead of 6e17 and 1e19 (``tune`` clips the norm to 1 anyway); 1e12 is far below
# float32's 3e38 for a loss that sums 480 steps of a batch. Reverse mode: the cotangents
# (``Robot.cotangent_bound``), the same robots: gain 0.7 the same to the bit, 12 and 18
# 5.4e10 and -7.9e10 instead of 4.9e15 and -8.5e17
TANGENT_BOUND = 1e12


def value_and_grad(f, z, *, gradient: str = "reverse"):
    """``(f(z), df/dz)`` for a scalar ``f`` of a pytree ``z``, by reverse mode or by
    forward mode (one tangent per number in ``z``, batched: the rollout runs once, its
    tangents beside it, and no trajectory is stored).

    Forward mode is the cheaper for a few parameters through renderer and closed loop
    (measured, 8 robots, one step of ``diffnav.tune``): cruise, 3 parameters: compile
    9.7 s against 18.8 s, run 0.073 s against 0.088 s; 8 parameters: 10.3 against 17.5 s,
    0.127 against 0.078 s; egomotion with the rings' separation (the gradient reaches the
    ray caster's camera): compile 15.6 against 24.7 s, run 0.015 against 0.61 s (reverse
    mode's transposed gathers and scatters are slow on the CPU). Forward mode also passes
    through ``while_loop`` (MJX's constraint solver), which reverse mode cannot.
    """
    if gradient == "reverse":
        return jax.value_and_grad(f)(z)
    x, unravel = jax.flatten_util.ravel_pytree(z)
    basis = jnp.eye(x.shape[0], dtype=x.dtype)
    value, tangents = jax.vmap(lambda t: jax.jvp(lambda v: f(unravel(v)), (x,), (t,)), out_axes=(None, 0))(basis)
    return value, unravel(tangents)


def bounded(setup, gradient: str):
    """The setup a ``gradient``-mode step runs: a ``Robot``'s derivative bounded at
    ``TANGENT_BOUND`` every step, its tangents in forward mode (``Robot.tangent_bound``),
    its cotangents in reverse mode (``Robot.cotangent_bound``), unless it sets either
    bound itself; otherwise ``setup`` as it is."""
    from .robot import Robot

    if not isinstance(setup, Robot) or setup.tangent_bound is not None or setup.cotangent_bound is not None:
        return setup
    if gradient == "forward":
        return setup.replace(tangent_bound=TANGENT_BOUND)
    if gradient == "reverse":
        return setup.replace(cotangent_bound=TANGENT_BOUND)
    return setup


def _resolve_gradient(gradient, z, setup):
    if isinstance(gradient, Smoothed):
        return gradient.check()  # forward rollouts alone: any body, no derivative bounds
    if not isinstance(gradient, str) or gradient not in GRADIENTS:
        raise ValueError(f"gradient must be one of {', '.join(GRADIENTS)} or a tune.Smoothed(sigma=, pairs=), "
                         f"got {gradient!r}")
    mjx = type(getattr(setup, "body", None)).__name__ == "MJXDrive"
    if gradient == "reverse" and mjx:
        raise ValueError("gradient: reverse mode does not pass MJX's constraint solver (a while_loop); use "
                         "gradient='forward' (or 'auto') with the MJX body")
    bound = getattr(setup, "tangent_bound", None) is not None
    cobound = getattr(setup, "cotangent_bound", None) is not None
    if gradient == "reverse" and bound:
        raise ValueError("gradient: reverse mode does not pass a robot's tangent_bound (forward mode only); use "
                         "gradient='forward' (or 'auto'), or tangent_bound=None")
    if gradient == "forward" and cobound:
        raise ValueError("gradient: forward mode does not pass a robot's cotangent_bound (reverse mode only); use "
                         "gradient='reverse' (or 'auto'), or cotangent_bound=None")
    if mjx and cobound:
        raise ValueError("gradient: the MJX body needs forward mode, which a robot's cotangent_bound (reverse mode "
                         "only) does not pass; set cotangent_bound=None")
    if gradient == "auto":
        n = sum(int(np.size(v)) for v in jax.tree_util.tree_leaves(z))
        if cobound:
            return "reverse"
        return "forward" if (mjx or bound or n <= FORWARD_MAX) else "reverse"
    return gradient


@functools.partial(jax.jit, static_argnames=("task", "setup", "opt", "names", "ranges", "gradient"))
def _step(z, opt_state, base, scenes, info, starts, key, max_norm, *, task, setup, opt, names, ranges, gradient):
    from tasks.base import Worlds

    TRACES["step"] += 1

    sim = bounded(setup, gradient)

    def f(zz):
        p = _params(base, zz, names, dict(ranges))
        return task.loss(task.simulate(sim, p, Worlds(scenes, info), starts, key))

    if isinstance(gradient, Smoothed):  # its own directions, from the batch's key
        loss, g = smoothed_value_and_grad(f, z, jax.random.fold_in(key, 0x5300), sigma=gradient.sigma,
                                          pairs=gradient.pairs)
    else:
        loss, g = value_and_grad(f, z, gradient=gradient)
    gnorm = optax.tree.norm(g)
    # a step whose gradient is not finite is skipped (parameters and optimiser state stay as
    # they were); an outlier (norm above ``max_norm``, a multiple of the recent median: a
    # closed loop's gradient can burst by orders of magnitude on one batch of worlds) is
    # scaled down to ``max_norm``, keeping its direction: skipped, a run that reached a
    # place whose gradients are all large would stay there, and taken whole, one burst
    # would swamp Adam's second moment for many steps
    ok = jnp.isfinite(loss) & jnp.isfinite(gnorm)
    big = ok & (gnorm > max_norm)
    scale = jnp.where(big, max_norm / jnp.where(big, gnorm, 1.0), 1.0)
    g = jax.tree_util.tree_map(lambda v: jnp.where(ok, v * scale, 0.0), g)
    updates, new_state = opt.update(g, opt_state, z)
    keep = lambda new, old: jnp.where(ok, new, old)  # noqa: E731
    return (jax.tree_util.tree_map(keep, optax.apply_updates(z, updates), z),
            jax.tree_util.tree_map(keep, new_state, opt_state), loss, gnorm, ok, big)


@functools.partial(jax.jit, static_argnames=("task", "setup"))
def _loss(params, scenes, info, starts, key, *, task, setup):
    """The task's loss on one batch: the validation program of ``tune`` and of
    ``validation`` alike (one compilation serves a tuning run and a grid search)."""
    from tasks.base import Worlds

    TRACES["val"] += 1
    return task.loss(task.simulate(setup, params, Worlds(scenes, info), starts, key))


def _validation_key(seed: int):
    return jax.random.PRNGKey(seed + 10**6)


def validation(task, *, robots: int | None = None, seed: int = 0, quick: bool = True, horizon: int | None = None):
    """``params -> loss`` (a float) on the validation worlds ``tune(task, val_robots=robots,
    seed=seed, quick=quick, horizon=horizon)`` validates on: what a grid or random search
    compares with a tuning run. Compiled once; any parameter values, same structure."""
    setup, _ = task.setup(quick=quick, horizon=horizon)
    n = robots or (task.n_quick if quick else task.n_default)
    key = _validation_key(seed)
    w, s = task.batch(key, n, setup)
    return lambda params: float(_loss(P.as_arrays(params), w.scenes, w.info, s, key, task=task, setup=setup))


class FixedWorldsWarning(UserWarning):
    """A task's validation worlds are its training worlds (its worlds and starts do not
    depend on the key): ``tune``'s validation loss is then not a held-out one."""


def _same_worlds(a, sa, b, sb) -> bool:
    """Whether two batches' first robots (as many as the smaller has) have the same
    starts and scenes, to the bit."""
    k = min(len(sa), len(sb))
    if not np.array_equal(np.asarray(sa)[:k], np.asarray(sb)[:k]):
        return False
    la, lb = jax.tree_util.tree_leaves(jax.device_get(a.scenes)), jax.tree_util.tree_leaves(jax.device_get(b.scenes))
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x)[:k], np.asarray(y)[:k]) for x, y in zip(la, lb))


def _fingerprint(task, names, optimizer_name, robots, val_robots, seed, base) -> str:
    # the task's options too (a checkpoint of ``surface`` with ``levels=2`` is not one of ``levels=1``)
    options = {k: P.text(v) for k, v in sorted(vars(task).items()) if not k.startswith("_")}
    options["dynamics"] = repr(getattr(task, "dynamics", "kinematic"))  # set by tasks.get, or the default
    desc = json.dumps({"task": task.name, "options": options, "names": list(names), "optimizer": optimizer_name,
                       "robots": robots,
                       "val_robots": val_robots, "seed": seed,
                       "base": {k: np.asarray(v).tolist() for k, v in P.flatten(base).items()}}, sort_keys=True)
    return hashlib.sha256(desc.encode()).hexdigest()[:16]


def _save(path: str, state: dict) -> None:
    """Atomically: write a temporary file beside ``path``, then rename it over (with
    several processes, process 0 alone: the state is the same in every one)."""
    if jax.process_index() != 0:
        return
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".checkpoint-", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            pickle.dump(state, f, protocol=pickle.HIGHEST_PROTOCOL)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _load(path: str, fingerprint: str) -> dict:
    try:
        with open(path, "rb") as f:
            state = pickle.load(f)
    except (OSError, EOFError, pickle.UnpicklingError, AttributeError, ValueError) as exc:
        raise ValueError(f"checkpoint {path!r} cannot be read ({type(exc).__name__}: {exc}); it is left as it is") \
            from None
    if not isinstance(state, dict) or state.get("format") != 1:
        raise ValueError(f"checkpoint {path!r} is not a diffnav tuning checkpoint; it is left as it is")
    if state.get("fingerprint") != fingerprint:
        raise ValueError(f"checkpoint {path!r} belongs to another run (task or its options, parameters, optimiser, "
                         f"sizes or seed "
                         f"differ); it is left as it is: resume with the same settings or choose another directory")
    return state


class _Plan(NamedTuple):
    """What a tuning step needs besides its batch (``_plan``)."""

    names: tuple[str, ...]
    ranges: tuple  # ((name, Range), ...): hashable, a static argument of ``_step``
    z: dict  # name -> the starting point's unconstrained coordinates
    opt: optax.GradientTransformation  # the gradient's global norm clipped, then the optimiser
    opt_name: str
    opt_state: object
    gradient: str | Smoothed  # "forward", "reverse" or a Smoothed estimate


def _plan(base, names, setup, *, optimizer, learning_rate, clip_norm, gradient, task=None, bounds=None) -> _Plan:
    """The tuned ``names`` (None: every parameter) of ``base``, their ranges (``task``'s
    ``bounds`` updated by ``bounds``: ``tuning_ranges``) and unconstrained starting point,
    the clipped optimiser and its state, and the gradient mode: what ``tune`` and
    ``diffnav bench step`` compile ``_step`` with. A start outside its range is refused."""
    names = _subset(base, names)
    narrowed = tuning_ranges(task, names, P.ranges(base), bounds)
    ranges = tuple((n, narrowed[n]) for n in names)
    flat = P.flatten(base)
    check_start(flat, narrowed, hint="the task's bounds, or bounds=: give bounds={name: (low, high)} to widen it, "
                                     "within its declared range")
    inner, opt_name = _optimizer(optimizer, learning_rate)
    opt = optax.chain(optax.clip_by_global_norm(clip_norm), inner)
    z = {n: to_unconstrained(flat[n], r) for n, r in ranges}
    return _Plan(names, ranges, z, opt, opt_name, opt.init(z), _resolve_gradient(gradient, z, setup))


def _optimizer(optimizer, learning_rate):
    """(transformation, name for the checkpoint's fingerprint)."""
    if optimizer is None or optimizer == "adam":
        return optax.adam(learning_rate, b2=0.9), "adam(b2=0.9)"
    if isinstance(optimizer, str):
        if optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer must be one of {', '.join(OPTIMIZERS)} or an optax transformation, "
                             f"got {optimizer!r}")
        return getattr(optax, optimizer)(learning_rate), optimizer
    if not isinstance(optimizer, optax.GradientTransformation):
        raise ValueError(f"optimizer must be an optax transformation or a name, got {type(optimizer).__name__}")
    return optimizer, "custom"  # a resumed run cannot see a custom transformation's settings


def tune(task, *, names: Sequence[str] | None = None, params=None,
         optimizer: optax.GradientTransformation | str | None = None,
         learning_rate: float = 0.05, iterations: int = 100, robots: int | None = None, val_robots: int | None = None,
         horizon: int | None = None, seed: int = 0, clip_norm: float = 1.0, checkpoint: str | None = None,
         every: int = 10, resume: bool = False, progress: bool = True, quick: bool = True,
         outlier: float = 10.0, val_every: int = 1, gradient: str | Smoothed = "auto",
         bounds: Mapping[str, tuple[float, float]] | None = None) -> TuneResult:
    """Tune ``names`` (dotted paths, default: every parameter) of ``task``'s parameters.

    ``optimizer``: any optax transformation, or a name of ``OPTIMIZERS`` at
    ``learning_rate`` (default Adam at ``learning_rate`` with a short
    second-moment memory, ``b2=0.9``: a closed loop's gradient changes scale by orders of
    magnitude as the parameters move, and Adam's usual ``b2=0.999`` then keeps the steps of
    a parameter whose gradient has shrunk too small for a hundred iterations), applied to
    the unconstrained coordinates after clipping the gradient's global norm to
    ``clip_norm``. Each iteration draws ``robots`` new worlds and starts (seeded by
    ``seed`` and the iteration); ``val_robots`` validation worlds (seed ``seed + 10**6``)
    are fixed. ``horizon``: rollout steps (default: the task's quick or full horizon).
    A step whose gradient is not finite is skipped (``history["skipped"]``); one whose norm
    exceeds ``outlier`` times the median of the last 20 ordinary steps' is scaled down to
    that (``history["rescaled"]``). The validation loss
    is measured every ``val_every`` iterations and after the last (``history["val_loss"]``
    holds NaN between); the returned parameters are the best on the validation worlds.
    ``gradient``: ``"forward"`` or ``"reverse"`` mode (``value_and_grad``); ``"auto"``
    (default) takes forward mode for up to ``FORWARD_MAX`` tuned numbers or with the MJX
    body (whose solver reverse mode cannot pass), reverse mode beyond. Each robot's
    state tangent (forward mode) or cotangent (reverse mode) is bounded at
    ``TANGENT_BOUND`` every step (``bounded``): a chaotic run's derivative stays finite
    instead of overflowing. ``Smoothed(sigma=, pairs=)``: no pathwise derivative, the
    smoothed loss's gradient from ``2 pairs`` forward rollouts of each batch
    (``diffnav.smoothed``: for a chaotic loss or one that jumps, whose pathwise gradient
    misleads); ``history["loss"]`` then holds the mean over those rollouts.
    ``bounds`` (name -> (low, high), inside the declared range): where each tuned number
    may move, updating the task's own ``bounds`` (the useful ranges it declares, e.g.
    frontal's blur from 1 px, below which its views alias); the start must lie inside.
    """
    from tasks.base import Task

    if not isinstance(task, Task):
        raise ValueError(f"task must be a tasks.Task (tasks.get(name)), got {type(task).__name__}")
    for nm, v, lo in (("iterations", iterations, 0), ("every", every, 1), ("val_every", val_every, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"{nm} must be an integer >= {lo}, got {v!r}")
    if not (isinstance(learning_rate, (int, float)) and math.isfinite(learning_rate) and learning_rate > 0):
        raise ValueError(f"learning_rate must be a finite number > 0, got {learning_rate!r}")
    setup, default = task.setup(quick=quick, horizon=horizon)
    base = P.as_arrays(default if params is None else params)
    P.check(base)
    names, ranges, z, opt, opt_name, opt_state, gradient = _plan(
        base, names, setup, optimizer=optimizer, learning_rate=learning_rate, clip_norm=clip_norm, gradient=gradient,
        task=task, bounds=bounds)
    declared = P.ranges(base)
    narrowed = tuple((n, r.low, r.high) for n, r in ranges if r != declared[n])  # none: the fingerprint as before
    robots = robots or (task.n_quick if quick else task.n_default)
    val_robots = val_robots or robots
    fp = _fingerprint(task, names, (opt_name, learning_rate, clip_norm, horizon, quick, outlier, val_every, gradient)
                      + ((narrowed,) if narrowed else ()), robots, val_robots, seed, base)
    statics = dict(task=task, setup=setup, names=names, ranges=ranges)
    history = {"loss": [], "val_loss": [], "grad_norm": [], "skipped": [], "rescaled": [], "seconds": [],
               "params": []}
    start = 0
    path = os.path.join(checkpoint, "checkpoint.pkl") if checkpoint else None
    if resume:
        if not path:
            raise ValueError("resume=True needs checkpoint=DIR")
        if os.path.exists(path):
            st = _load(path, fp)
            z, opt_state, history, start = st["z"], st["opt_state"], st["history"], st["iteration"]
            best = (st["best_val"], st["best_z"])
            start_val = st["start_val"]
    elif path and os.path.exists(path):
        raise ValueError(f"checkpoint: {path!r} already holds a tuning run; resume=True continues it (never written "
                         f"over: to start afresh, remove it or give another folder)")
    key_of = lambda it: jax.random.fold_in(jax.random.PRNGKey(seed), it)  # noqa: E731 (iteration it's batch)
    batch = lambda it: (lambda key: (key, *task.batch(key, robots, setup)))(key_of(it))  # noqa: E731
    vkey = _validation_key(seed)
    step, first = None, None
    # not a ``with``: leaving one waits for the compile, so that a start that fails its
    # check would raise only once the step had compiled
    pool = concurrent.futures.ThreadPoolExecutor(1)
    try:
        if start < iterations:
            # the step is traced here and compiled in the background while the first batch's
            # starts are checked and the validation worlds built and their forward rollout
            # compiled and run: XLA's compiler leaves the interpreter free (measured, cruise:
            # 41 -> 29 s for 40 iterations; the first batch's checks, 1.35 s of its 2.1 s,
            # in the background since 2026-12-25)
            key0 = key_of(start)
            w0, s0 = task.draw(key0, robots, setup)
            lowered = _step.trace(z, opt_state, base, w0.scenes, w0.info, s0, key0, jnp.float32(0), opt=opt,
                                  gradient=gradient, **statics).lower()
            step = pool.submit(lowered.compile)
            task.check_batch(w0, s0, setup)  # a start that fails raises now, the compile left running
            first = (key0, w0, s0)
        vw, vs = task.batch(vkey, val_robots, setup)
        if first is not None and _same_worlds(first[1], first[2], vw, vs):
            hint = ("; the task's randomise=True draws them, on the command line --option randomise=true"
                    if "randomise" in vars(task) else "")
            warnings.warn(f"{task.name}: the validation worlds are the training worlds (its worlds and starts do "
                          f"not depend on the key{hint}): the validation loss is not held out",
                          FixedWorldsWarning, stacklevel=2)
        val = lambda zz: float(_loss(P.as_arrays(_params(base, zz, names, dict(ranges))), vw.scenes, vw.info,  # noqa: E731
                                     vs, vkey, task=task, setup=setup))
        if start == 0:
            start_val = val(z)
            best = (start_val, z)
        step = step.result() if step is not None else None
    finally:
        pool.shutdown(wait=False, cancel_futures=True)

    def snapshot(z, opt_state, n, best):
        return {"format": 1, "fingerprint": fp, "z": jax.device_get(z), "opt_state": jax.device_get(opt_state),
                "history": {k: list(v[:n]) for k, v in history.items()}, "iteration": n, "best_val": best[0],
                "best_z": jax.device_get(best[1]), "start_val": start_val}

    done = None
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=iterations, initial=start, desc=f"tune {task.name}", unit="it", dynamic_ncols=True)
    try:
        for it in range(start, iterations):
            t0 = time.perf_counter()
            key, w, s = first if it == start else batch(it)
            recent = [g for g, sk, rs in zip(history["grad_norm"], history["skipped"], history["rescaled"])
                      if not (sk or rs)][-20:]
            max_norm = outlier * float(np.median(recent)) if len(recent) >= 2 else np.inf
            z, opt_state, loss, gnorm, ok, big = step(z, opt_state, base, w.scenes, w.info, s, key,
                                                      jnp.float32(max_norm))
            v = val(z) if ((it + 1) % val_every == 0 or it + 1 == iterations) else math.nan
            if v < best[0]:
                best = (v, z)
            history["loss"].append(float(loss))
            history["val_loss"].append(v)
            history["grad_norm"].append(float(gnorm))
            history["skipped"].append(not bool(ok))
            history["rescaled"].append(bool(big))
            history["params"].append({n: float(from_unconstrained(z[n], dict(ranges)[n])) for n in names})
            history["seconds"].append(time.perf_counter() - t0)
            if bar is not None:
                last = next((x for x in reversed(history["val_loss"]) if not math.isnan(x)), start_val)
                bar.set_postfix(loss=f"{float(loss):.4g}", val=f"{last:.4g}", grad=f"{float(gnorm):.3g}")
                bar.update(1)
            done = (z, opt_state, it + 1, best)  # the last whole iteration
            if path and ((it + 1) % every == 0 or it + 1 == iterations):
                _save(path, snapshot(*done))
    except KeyboardInterrupt:
        # Ctrl-C: the last whole iteration is saved, so that resume=True continues from it
        if path and done is not None:
            _save(path, snapshot(*done))
        raise
    finally:
        if bar is not None:
            bar.close()
    tuned = _params(base, best[1], names, dict(ranges))
    tuned = jax.tree_util.tree_map(lambda x: np.asarray(x), tuned)
    return TuneResult(tuned, history, float(best[0]), float(start_val), len(history["loss"]))
