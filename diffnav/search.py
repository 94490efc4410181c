"""Grid and random search over a task's parameters, on ``tune``'s validation worlds.

``search(task, values={"centring.gain": [0.5, 1, 2, 4], ...})`` evaluates every point of
the grid; ``search(task, points=64)`` draws 64 points inside the parameters' declared
ranges (log-uniform where a range is positive, else uniform). Each point is one forward
rollout of the validation worlds (``diffnav.tune.validation``: compiled once, for any
values), so a search is the way to tune a task whose loss's gradient is not reliable
(``obstacle``: the closed loop past the obstacle's depth edge is chaotic; ``clutter``:
its direction choice switches between ways round an obstacle), and the baseline a
gradient tuning run is measured against (``diffnav bench tune``).

Like ``tune``: a progress bar, the history returned, the state saved atomically every
``every`` points to ``checkpoint=DIR`` and continued exactly by ``resume=True`` (the
random draws depend only on ``seed`` and the point's index, so a run resumed with more
``points`` continues the same sequence); a corrupt or foreign checkpoint is refused and
left as it is, and a new run (``resume=False``) into a folder that holds one is refused.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import jax
import numpy as np

from .coordinates import tuning_ranges
from .robot import params as P
from .tune import _fingerprint, _load, _save, validation

__all__ = ["SearchResult", "random_points", "search"]


class SearchResult(NamedTuple):
    """``params``: the best parameters (the whole tree, NumPy leaves; the start if no
    point beat it); ``history``: ``values`` ({name: value} per point), ``val_loss`` and
    ``seconds`` per point; ``best_val_loss``, ``start_val_loss``; ``points`` evaluated."""

    params: Any
    history: dict
    best_val_loss: float
    start_val_loss: float
    points: int


def random_points(ranges: Mapping[str, P.Range], n: int, *, seed: int = 0, start: int = 0) -> list[dict]:
    """Points ``start`` to ``start + n - 1`` of the random search over ``ranges`` (name ->
    ``Range`` with finite ends): log-uniform where the range's low end is > 0, uniform
    otherwise, open ends never drawn. Point ``i`` depends only on ``seed`` and ``i``."""
    out = []
    for i in range(start, start + n):
        rng = np.random.default_rng([seed, i])
        draw = {}
        for name, r in ranges.items():
            lo, hi = float(r.low), float(r.high)
            for _ in range(100):  # an open end: draw again (probability 0 in exact arithmetic)
                u = rng.uniform()
                x = math.exp(math.log(lo) + u * (math.log(hi) - math.log(lo))) if lo > 0 else lo + u * (hi - lo)
                if r.contains(np.asarray(x)):
                    break
            draw[name] = x
        out.append(draw)
    return out


def _draw_ranges(task, names, ranges, bounds):
    """The ranges the random points are drawn from: ``task.bounds`` updated by ``bounds``
    (inside the declared ranges: ``tuning_ranges``), else the declared range, which must
    then be finite."""
    out = tuning_ranges(task, names, ranges, bounds, what="searched")
    for n, r in out.items():
        if r.low is None or r.high is None or not (math.isfinite(r.low) and math.isfinite(r.high)):
            raise ValueError(f"points: {n} has no finite declared range ({r.describe()}); give bounds={{{n!r}: "
                             f"(low, high)}} or search it on a grid (values=...)")
    return out


def search(task, *, values: Mapping[str, Sequence[float]] | None = None, points: int | None = None,
           names: Sequence[str] | None = None, bounds: Mapping[str, tuple[float, float]] | None = None,
           params=None, budget_s: float | None = None,
           val_robots: int | None = None, seed: int = 0, quick: bool = True, horizon: int | None = None,
           checkpoint: str | None = None, every: int = 10, resume: bool = False,
           progress: bool = True) -> SearchResult:
    """The best of ``task``'s parameters over a grid (``values``: name -> the values to
    try, every combination) or ``points`` random draws of ``names`` (default: the task's
    ``tunable``) inside their declared ranges, or inside the task's ``bounds`` updated by
    ``bounds`` (name -> (low, high) within them: a wide range such as a gain's 0-20 is
    drawn uniformly), each point's
    loss measured on the validation worlds of ``tune(task, val_robots=..., seed=...,
    quick=..., horizon=...)`` (so the two compare directly). ``params``: the start
    (default: the task's; also measured, and returned if no point beats it); the other
    parameters keep its values. ``budget_s``: stop after this much wall time from the
    call, compilation included (the points done so far count). Every grid value is
    checked against the declared ranges before anything compiles."""
    from tasks.base import Task

    t_start = time.perf_counter()
    if not isinstance(task, Task):
        raise ValueError(f"task must be a tasks.Task (tasks.get(name)), got {type(task).__name__}")
    if (values is None) == (points is None):
        raise ValueError("give exactly one of values (a grid: name -> values) or points (random draws)")
    if points is not None and (isinstance(points, bool) or not isinstance(points, int) or points < 1):
        raise ValueError(f"points must be an integer >= 1, got {points!r}")
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ValueError(f"every must be an integer >= 1, got {every!r}")
    if budget_s is not None and not (isinstance(budget_s, (int, float)) and math.isfinite(budget_s) and budget_s > 0):
        raise ValueError(f"budget_s must be a finite number > 0 or None, got {budget_s!r}")
    _, default = task.setup(quick=quick, horizon=horizon)
    base = P.as_arrays(default if params is None else params)
    P.check(base)
    ranges = P.ranges(base)
    if values is not None:
        if bounds is not None:
            raise ValueError("bounds are for random points; a grid's values are its bounds")
        if not isinstance(values, Mapping) or not values:
            raise ValueError(f"values must map parameter names to sequences of values, got {values!r}")
        grid = {}
        for n, vs in values.items():
            if n not in ranges:
                raise ValueError(f"values: unknown parameter {n!r}; known: {', '.join(ranges)}")
            a = np.asarray(vs, np.float64).reshape(-1)
            if a.size == 0 or not all(ranges[n].contains(np.asarray(x)) for x in a):
                raise ValueError(f"values: {n} must be values in {ranges[n].describe()}, got {a.tolist()}")
            grid[n] = [float(x) for x in a]
        names = tuple(grid)
        todo = [dict(zip(names, c)) for c in itertools.product(*grid.values())]
        kind = ("grid", json.dumps(grid, sort_keys=True))
    else:
        names = tuple(names or task.tunable or ())
        if not names:
            raise ValueError(f"names: task {task.name!r} declares no tunable parameters; name them")
        unknown = [n for n in names if n not in ranges]
        if unknown:
            raise ValueError(f"names: unknown parameter {unknown[0]!r}; known: {', '.join(ranges)}")
        draw = _draw_ranges(task, names, ranges, bounds)
        todo = None  # drawn as needed
        kind = ("random", json.dumps({n: [r.low, r.high] for n, r in draw.items()}))
    val_robots = val_robots or (task.n_quick if quick else task.n_default)
    total = len(todo) if todo is not None else points
    fp = _fingerprint(task, names, ("search",) + kind + (horizon, quick), 0, val_robots, seed, base)
    path = os.path.join(checkpoint, "search.pkl") if checkpoint else None
    history = {"values": [], "val_loss": [], "seconds": []}
    start_val = best = None
    if resume:
        if not path:
            raise ValueError("resume=True needs checkpoint=DIR")
        if os.path.exists(path):
            st = _load(path, fp)
            history, start_val, best = st["history"], st["start_val"], tuple(st["best"])
    elif path and os.path.exists(path):
        raise ValueError(f"checkpoint: {path!r} already holds a search run; resume=True continues it (never written "
                         f"over: to start afresh, remove it or give another folder)")
    done = len(history["val_loss"])
    val = validation(task, robots=val_robots, seed=seed, quick=quick, horizon=horizon)
    if start_val is None:
        start_val = val(base)
        best = (start_val, None)

    def snapshot():
        return {"format": 1, "fingerprint": fp, "history": {k: list(v) for k, v in history.items()},
                "start_val": start_val, "best": best}

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, initial=min(done, total), desc=f"search {task.name}", unit="pt", dynamic_ncols=True)
    try:
        for i in range(done, total):
            if budget_s is not None and time.perf_counter() - t_start >= budget_s:
                break
            t0 = time.perf_counter()
            point = todo[i] if todo is not None else random_points(draw, 1, seed=seed, start=i)[0]
            v = val(P.replace(base, point))
            history["values"].append(point)
            history["val_loss"].append(v)
            history["seconds"].append(time.perf_counter() - t0)
            if v < best[0]:
                best = (v, point)
            if bar is not None:
                bar.set_postfix(best=f"{best[0]:.4g}", val=f"{v:.4g}")
                bar.update(1)
            if path and ((i + 1) % every == 0 or i + 1 == total):
                _save(path, snapshot())
    except KeyboardInterrupt:
        if path:
            _save(path, snapshot())  # the points done so far: resume=True continues after them
        raise
    finally:
        if bar is not None:
            bar.close()
    if path:
        _save(path, snapshot())
    found = base if best[1] is None else P.replace(base, best[1])
    found = jax.tree_util.tree_map(np.asarray, P.as_arrays(found))
    return SearchResult(found, history, float(best[0]), float(start_val), len(history["val_loss"]))
