"""``diffnav tune TASK``: tune a task's parameters by gradient descent (or search them:
``--grid``, ``--random``), with a progress bar, checkpoints that ``--resume`` continues
(Ctrl-C leaves one), a loss-curve plot and the tuned parameters as JSON for
``diffnav run --params-file``."""

from __future__ import annotations

import json
import os
import time
import warnings

import numpy as np

from diffnav.tune import OPTIMIZERS

from ._common import (
    UsageError,
    discard_out_dir,
    finite_float,
    get_task,
    log,
    new_out_dir,
    positive_int,
    versions,
    write_json,
)

__all__ = ["add_parser", "command", "default_names"]

_RESUMABLE = ("name", "params", "iters", "optimizer", "lr", "robots", "val_robots", "steps", "seed", "quick", "set",
              "params_file", "every", "gradient", "dynamics", "option", "grid", "random", "bounds", "budget",
              "sigma", "pairs")


def add_parser(sub):
    p = sub.add_parser("tune", help="tune a task's parameters by gradient descent (optax)",
                       description="Descend the task's loss through renderer, vision, controller and dynamics over "
                                   "fresh random worlds each iteration; validate on fixed worlds; write params.json "
                                   "(for 'diffnav run --params-file'), history.json, loss.png and checkpoints into "
                                   "--out. Ctrl-C leaves a checkpoint that --resume DIR continues.")
    p.add_argument("name", metavar="TASK", nargs="?", help="task name (see 'diffnav tasks'); not needed with --resume")
    p.add_argument("--params", default=None, metavar="A,B,C",
                   help="dotted parameter names to tune (default: the task's tunable ones)")
    p.add_argument("--iters", type=positive_int("--iters"), default=None, help="iterations (default 100; --quick 10)")
    p.add_argument("--optimizer", default="adam", help=f"an optax optimiser: {', '.join(OPTIMIZERS)}")
    p.add_argument("--lr", type=finite_float("--lr", positive=True), default=0.1, help="learning rate (default 0.1)")
    p.add_argument("--robots", type=positive_int("--robots"), default=None, help="robots per iteration")
    p.add_argument("--val-robots", type=positive_int("--val-robots"), default=None, help="validation robots")
    p.add_argument("--steps", type=positive_int("--steps"), default=None, help="rollout steps (default: the task's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="start from this value (repeatable)")
    p.add_argument("--params-file", default=None, metavar="F", help="start from these parameters (JSON)")
    p.add_argument("--every", type=positive_int("--every"), default=5, help="checkpoint every N iterations")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (default: runs/tune-TASK-<time>)")
    p.add_argument("--resume", default=None, metavar="DIR", help="continue the run saved in DIR")
    p.add_argument("--gradient", choices=["auto", "forward", "reverse", "smoothed"], default="auto",
                   help="forward or reverse mode (auto: forward for up to 8 tuned numbers or with MJX); smoothed: "
                        "the smoothed loss's gradient from --pairs antithetic pairs of forward rollouts at "
                        "--sigma (for a chaotic loss, e.g. obstacle, clutter)")
    p.add_argument("--sigma", type=finite_float("--sigma", positive=True), default=None,
                   help="--gradient smoothed: the perturbation in unconstrained coordinates (default 0.05: "
                        "about 5 %% of a log-scaled gain)")
    p.add_argument("--pairs", type=positive_int("--pairs"), default=None,
                   help="--gradient smoothed: antithetic pairs of rollouts per iteration (default 4)")
    p.add_argument("--option", action="append", default=[], metavar="NAME=VALUE",
                   help="a task option, e.g. randomise=true or soft_edges=true (repeatable; see the task's docs)")
    p.add_argument("--dynamics", choices=["kinematic", "mjx"], default="kinematic",
                   help="the robot's body: kinematic (default) or MuJoCo MJX (tuned by forward mode)")
    p.add_argument("--quick", action="store_true", help="few robots and iterations: about a minute")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout (progress on stderr)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--grid", action="append", default=[], metavar="NAME=V1,V2,...",
                   help="search a grid instead of descending (repeatable: every combination; for tasks whose "
                        "gradient is not reliable, e.g. obstacle, clutter)")
    p.add_argument("--random", type=positive_int("--random"), default=None, metavar="N",
                   help="search N random points of --params (declared ranges, or --bounds) instead of descending")
    p.add_argument("--bounds", action="append", default=[], metavar="NAME=LO:HI",
                   help="keep NAME in [LO, HI] while descending or drawing --random points (log-uniform if "
                        "LO > 0), updating the task's own bounds; repeatable")
    p.add_argument("--budget", type=finite_float("--budget", positive=True), default=None, metavar="S",
                   help="--grid/--random: stop after S seconds")
    return p


def default_names(task, params) -> tuple[str, ...]:
    """The task's ``tunable`` names, else every parameter but the body's and the noise levels."""
    from diffnav.robot import params as P

    if task.tunable:
        return tuple(task.tunable)
    return tuple(n for n in P.flatten(params) if not n.startswith("body.") and "noise" not in n)


def _settings(a) -> dict:
    if a.resume:
        cfg_path = os.path.join(a.resume, "config.json")
        try:
            with open(cfg_path) as f:
                saved = json.load(f)
        except OSError:
            raise UsageError(f"--resume {a.resume!r}: no config.json there (not a 'diffnav tune' folder)") from None
        except json.JSONDecodeError:
            raise UsageError(f"--resume {a.resume!r}: config.json is not JSON") from None
        if a.name and a.name != saved.get("name"):
            raise UsageError(f"--resume {a.resume!r} tuned {saved.get('name')!r}, not {a.name!r}")
        cfg = {k: saved.get(k) for k in _RESUMABLE}
        if a.iters:  # the one setting a resumed run may change: run further
            cfg["iters"] = a.iters
        return cfg
    if not a.name:
        raise UsageError("TASK is required (or --resume DIR)")
    return {k: getattr(a, k) for k in _RESUMABLE}


def _number_list(opt: str, text: str) -> tuple[str, list[float]]:
    name, sep, rest = text.partition("=")
    try:
        if not sep or not name.strip():
            raise ValueError
        return name.strip(), [float(v) for v in rest.replace(":", ",").split(",")]
    except ValueError:
        raise UsageError(f"{opt} must be NAME=" + ("V1,V2,..." if opt == "--grid" else "LO:HI") +
                         f" (numbers), got {text!r}") from None


def _noting(category, run):
    """``run()``, printing each warning of ``category`` as one line (``note: ...``) on
    stderr as it comes, not Python's two-line form."""
    with warnings.catch_warnings():
        warnings.simplefilter("always", category)
        shown = warnings.showwarning

        def show(message, cat, *args, **kwargs):
            if issubclass(cat, category):
                log(f"note: {message}")
            else:
                shown(message, cat, *args, **kwargs)

        warnings.showwarning = show
        return run()


def _guarded(run, saved: str):
    """``run()``'s result; its ValueError as a usage error (one line, exit status 2); on
    Ctrl-C, None after saying what is ``saved`` (the caller exits with 130)."""
    try:
        return run()
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    except KeyboardInterrupt:
        log(f"interrupted: {saved}")
        return None


def command(a) -> int:
    from diffnav.coordinates import check_start
    from diffnav.robot import params as P

    from .run import load_params

    cfg = _settings(a)
    if cfg.get("grid") or cfg.get("random") or cfg.get("budget"):
        return _search(a, cfg)
    task = get_task(cfg["name"], dynamics=cfg.get("dynamics") or "kinematic", option_items=cfg.get("option") or ())
    quick = bool(cfg["quick"])
    setup, default = task.setup(quick=quick, horizon=cfg["steps"])
    start = load_params(default, params_file=cfg["params_file"], sets=cfg["set"])
    names = tuple(n.strip() for n in cfg["params"].split(",")) if cfg["params"] else default_names(task, start)
    flat = P.flatten(start)
    unknown = [n for n in names if n not in flat]
    if unknown:
        raise UsageError(f"--params: unknown parameter {unknown[0]!r}; known: {', '.join(flat)}")
    bounds = _bounds(cfg, flat)
    ranges = _tuning_ranges(task, names, start, bounds)
    try:  # before anything is written or compiled
        check_start(flat, ranges, hint="the task's bounds; --bounds NAME=LO:HI widens it")
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if cfg.get("gradient") != "smoothed" and (cfg.get("sigma") is not None or cfg.get("pairs") is not None):
        raise UsageError("--sigma and --pairs need --gradient smoothed")
    iters = cfg["iters"] or (10 if quick else 100)
    robots = cfg["robots"] or (task.n_quick if quick else task.n_default)
    if cfg["optimizer"] not in OPTIMIZERS:
        raise UsageError(f"--optimizer must be one of {', '.join(OPTIMIZERS)}, got {cfg['optimizer']!r}")
    return _in_run_folder(a, cfg, names, f"tune-{task.name}",
                          lambda out: _descend(a, cfg, task, names, flat, start, iters, robots, quick, out, bounds))


def _in_run_folder(a, cfg, names, stem, run):
    """``run(out)`` in the run's folder: ``--resume``'s, or a new one with the run's
    ``config.json`` (refused if ``--out`` holds a run); a new run that fails before any
    result leaves no folder behind (one with a checkpoint stays)."""
    out = a.resume or new_out_dir(a.out, stem, run="config.json")
    if not a.resume:
        write_json(os.path.join(out, "config.json"), {**cfg, "names": list(names), "versions": versions()})
    try:
        return run(out)
    except BaseException:
        if not a.resume:
            discard_out_dir(out, keep=("config.json",))
        raise


def _bounds(cfg, flat) -> dict:
    """``--bounds NAME=LO:HI ...`` as name -> [low, high], each name known (whether each
    pair lies inside the declared range: ``_tuning_ranges``)."""
    bounds = dict(_number_list("--bounds", b) for b in cfg.get("bounds") or [])
    if any(len(v) != 2 for v in bounds.values()):
        raise UsageError("--bounds must be NAME=LO:HI, two numbers")
    unknown = [n for n in bounds if n not in flat]
    if unknown:
        raise UsageError(f"--bounds: unknown parameter {unknown[0]!r}; known: {', '.join(flat)}")
    return bounds


def _tuning_ranges(task, names, start, bounds, what="tuned"):
    """``diffnav.coordinates.tuning_ranges`` of the start's declared ranges, its errors
    as usage errors (``--bounds: ...``)."""
    from diffnav.coordinates import tuning_ranges
    from diffnav.robot import params as P

    try:
        return tuning_ranges(task, names, P.ranges(start), bounds or None, what=what)
    except ValueError as exc:  # its messages start "bounds: "
        raise UsageError(f"--{exc}") from None


def _gradient(cfg):
    """``tune``'s ``gradient`` from the settings: a mode's name or a ``Smoothed``."""
    from diffnav.smoothed import Smoothed

    g = cfg.get("gradient") or "auto"
    if g != "smoothed":
        return g
    d = Smoothed()
    return Smoothed(cfg.get("sigma") or d.sigma, cfg.get("pairs") or d.pairs)


def _descend(a, cfg, task, names, flat, start, iters, robots, quick, out, bounds) -> int:
    from diffnav import tune as T

    log(f"tune {task.name}: {', '.join(names)}; {iters} iterations of {robots} robots, {cfg['optimizer']} "
        f"(lr {cfg['lr']:g}); first iteration compiles (tens of seconds); Ctrl-C leaves a checkpoint in {out}")
    if task.gradient_note:
        log(f"note: {task.name}: {task.gradient_note}")
    t0 = time.perf_counter()

    def descend():
        return T.tune(task, names=names, params=start, optimizer=cfg["optimizer"], learning_rate=cfg["lr"],
                      iterations=iters, robots=robots, val_robots=cfg["val_robots"], horizon=cfg["steps"],
                      seed=cfg["seed"], checkpoint=out, every=cfg["every"], resume=bool(a.resume),
                      progress=not a.no_progress, quick=quick, val_every=1 if quick else 5,
                      gradient=_gradient(cfg), bounds=bounds or None)

    res = _guarded(lambda: _noting(T.FixedWorldsWarning, descend),
                   f"the last whole iteration is saved; continue with: diffnav tune --resume {out}")
    if res is None:
        return 130
    seconds = time.perf_counter() - t0
    from . import plots

    plots.loss_curve(res.history, os.path.join(out, "loss.png"),
                     title=f"tune {task.name}: {', '.join(names)}", start=res.start_val_loss)
    return _report(a, "tune", task, names, flat, res, out, "checkpoint.pkl", {},
                   {"iterations": res.iterations, "skipped": int(sum(res.history["skipped"])),
                    "rescaled": int(sum(res.history["rescaled"])), "seconds": seconds},
                   f"in {res.iterations} iterations ({seconds:.0f} s)")


def _report(a, verb, task, names, flat, res, out, checkpoint, head, extra, how) -> int:
    """Write ``params.json`` and ``history.json`` into ``out`` and print the summary (one
    JSON object with ``--json``); ``head`` and ``extra``: the summary's run-specific
    entries, after the task's name and after the losses."""
    found = {k: float(v) for k, v in _flat(res.params).items()}
    write_json(os.path.join(out, "params.json"), {"task": task.name, "tuned": list(names), "params": found,
                                                  "best_val_loss": res.best_val_loss,
                                                  "start_val_loss": res.start_val_loss})
    write_json(os.path.join(out, "history.json"), res.history)
    summary = {"task": task.name, **head,
               "tuned": {n: found[n] for n in names}, "start": {n: float(flat[n]) for n in names},
               "start_val_loss": res.start_val_loss, "best_val_loss": res.best_val_loss, **extra, "out": out,
               "files": {k: os.path.join(out, f) for k, f in (("params", "params.json"), ("history", "history.json"),
                                                              ("loss_curve", "loss.png"), ("checkpoint", checkpoint))}}
    if a.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"{verb} {task.name}: validation loss {res.start_val_loss:.4g} -> {res.best_val_loss:.4g} {how}")
        for n in names:
            print(f"  {n:28s} {float(flat[n]):10.4g} -> {found[n]:10.4g}")
        print(f"wrote params.json, history.json, loss.png to {out}; run with: diffnav run {task.name} "
              f"--params-file {os.path.join(out, 'params.json')}")
    return 0


def _flat(params):
    from diffnav.robot import params as P

    return P.flatten(P.as_arrays(params))


def _search(a, cfg) -> int:
    """``--grid`` / ``--random``: ``diffnav.search.search`` on the validation worlds."""
    from diffnav.robot import params as P

    from .run import load_params

    if cfg.get("grid") and cfg.get("random"):
        raise UsageError("--grid and --random: give one (a grid's values, or a number of random points)")
    if cfg.get("bounds") and cfg.get("grid"):
        raise UsageError("--bounds applies to --random and to descending, not to --grid (its values are its bounds)")
    if not (cfg.get("grid") or cfg.get("random")):
        raise UsageError("--budget applies to --grid or --random only")
    task = get_task(cfg["name"], dynamics=cfg.get("dynamics") or "kinematic", option_items=cfg.get("option") or ())
    quick = bool(cfg["quick"])
    _, default = task.setup(quick=quick, horizon=cfg["steps"])
    start = load_params(default, params_file=cfg["params_file"], sets=cfg["set"])
    flat = P.flatten(start)
    grid = dict(_number_list("--grid", g) for g in cfg.get("grid") or [])
    bounds = _bounds(cfg, flat)
    names = (tuple(grid) if grid else tuple(n.strip() for n in cfg["params"].split(",")) if cfg["params"]
             else default_names(task, start))
    unknown = [n for n in names if n not in flat]
    if unknown:
        raise UsageError(f"{'--grid' if grid else '--params'}: unknown parameter {unknown[0]!r}; known: {', '.join(flat)}")
    ranges = P.ranges(start)
    for n, vs in grid.items():  # before anything is written or compiled
        if not all(ranges[n].contains(np.asarray(v)) for v in vs):
            raise UsageError(f"--grid: {n} must be values in {ranges[n].describe()}, got {vs}")
    if not grid:
        _tuning_ranges(task, names, start, bounds, what="searched")
    return _in_run_folder(a, cfg, names, f"search-{task.name}",
                          lambda out: _searching(a, cfg, task, names, flat, start, grid, bounds, quick, out))


def _searching(a, cfg, task, names, flat, start, grid, bounds, quick, out) -> int:
    from diffnav import search as S

    from . import plots

    what = f"a grid of {len(grid)} parameter(s)" if grid else f"{cfg['random']} random points of {', '.join(names)}"
    log(f"search {task.name}: {what} on the validation worlds; the first point compiles; Ctrl-C leaves a "
        f"checkpoint in {out}")
    t0 = time.perf_counter()
    res = _guarded(lambda: S.search(task, values=grid or None, points=None if grid else cfg["random"], names=names,
                                    bounds=bounds or None, params=start, budget_s=cfg.get("budget"),
                                    val_robots=cfg["val_robots"], seed=cfg["seed"], quick=quick, horizon=cfg["steps"],
                                    checkpoint=out, every=cfg["every"], resume=bool(a.resume),
                                    progress=not a.no_progress),
                   f"the points done are saved; continue with: diffnav tune --resume {out}")
    if res is None:
        return 130
    seconds = time.perf_counter() - t0
    plots.search_curve(res.history, os.path.join(out, "loss.png"), title=f"search {task.name}: {', '.join(names)}",
                       start=res.start_val_loss)
    return _report(a, "search", task, names, flat, res, out, "search.pkl", {"search": "grid" if grid else "random"},
                   {"points": res.points, "seconds": seconds},
                   f"over {res.points} points ({seconds:.0f} s)")
