"""``diffnav run TASK``: run an experiment, check it against the paper, save what it did."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from ._common import (
    UsageError,
    apply_overrides,
    discard_out_dir,
    finite_float,
    get_task,
    log,
    new_out_dir,
    parse_sets,
    positive_int,
    read_params_file,
    versions,
    write_json,
)

__all__ = ["add_parser", "command"]


def add_parser(sub, name: str = "run", help_text: str | None = None):
    p = sub.add_parser(name, help=help_text or "run one of the paper's experiments, check it, save results and plots",
                       description="Run a task (see 'diffnav tasks'), print each metric beside the paper's reference "
                                   "with a pass mark, and write metrics.json, signals.npz, a top-down plot of the "
                                   "paths and the task's figure into --out. Exit status 0 when every check passes, "
                                   "1 when one fails, 2 for bad arguments.")
    p.add_argument("name", metavar="TASK", help="task name (see 'diffnav tasks')")
    p.add_argument("--robots", type=positive_int("--robots"), default=None, help="robots (worlds); default: the task's")
    p.add_argument("--steps", type=positive_int("--steps"), default=None, help="rollout steps; default: the task's")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a parameter, e.g. --set centring.gain=3 (repeatable)")
    p.add_argument("--params-file", default=None, metavar="F",
                   help="parameters from JSON (e.g. the params.json 'diffnav tune' writes)")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (default: runs/TASK-<time>)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout (progress on stderr)")
    p.add_argument("--video", action="store_true", help="also write video.mp4 of robot 0 (closed-loop tasks)")
    p.add_argument("--quick", action="store_true", help="fewer robots and steps: about a minute")
    p.add_argument("--no-files", action="store_true", help="write nothing (print only)")
    p.add_argument("--option", action="append", default=[], metavar="NAME=VALUE",
                   help="a task option, e.g. randomise=true or soft_edges=true (repeatable; see the task's docs)")
    p.add_argument("--dynamics", choices=["kinematic", "mjx"], default="kinematic",
                   help="the robot's body: kinematic (default) or simulated by MuJoCo MJX (closed-loop tasks)")
    p.add_argument("--fps", type=finite_float("--fps", positive=True), default=10.0, help=argparse.SUPPRESS)
    return p


def _reference(task) -> dict:
    return {k: {"low": r.low, "high": r.high, "allowed": r.allowed(), "source": r.source}
            for k, r in task.reference.items()}


def _save_signals(path: str, signals) -> None:
    import jax
    import numpy as np

    flat = {}
    for keypath, leaf in jax.tree_util.tree_flatten_with_path(signals)[0]:
        name = ".".join(str(getattr(k, "key", getattr(k, "name", getattr(k, "idx", k)))) for k in keypath)
        flat[name] = np.asarray(leaf)
    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, **flat)
    os.replace(tmp, path)


def load_params(params, *, params_file: str | None, sets) -> object:
    """``params`` with ``--params-file`` and then ``--set`` applied, each value checked."""
    if params_file:
        params = apply_overrides(params, read_params_file(params_file), f"--params-file {params_file}")
    return apply_overrides(params, parse_sets(sets), "--set")


def command(a) -> int:
    from diffnav.robot import params as P

    task = get_task(a.name, dynamics=a.dynamics, option_items=a.option)
    if a.video and not task.closed_loop:
        raise UsageError(f"--video: {task.name} is an open-loop experiment (no robot moves); drop --video")
    setup, default = task.setup(quick=a.quick, horizon=a.steps)
    params = load_params(default, params_file=a.params_file, sets=a.set)
    n = a.robots or (task.n_quick if a.quick else task.n_default)
    steps = getattr(setup, "horizon", None)
    out = None if a.no_files else new_out_dir(a.out, task.name)
    log(f"{task.name}: {task.description}")
    log(f"  {n} robots{f', {steps} steps' if steps else ''}, seed {a.seed}: building worlds, compiling, "
        f"simulating ...")
    t0 = time.perf_counter()
    try:
        res = task.run(n=n, seed=a.seed, params=params, quick=a.quick, horizon=a.steps)
    except BaseException as exc:
        discard_out_dir(out)  # no empty folder left behind
        if isinstance(exc, ValueError):  # a start or parameter the task refuses
            raise UsageError(str(exc)) from None
        raise
    seconds = time.perf_counter() - t0
    log(f"  done in {seconds:.1f} s")
    summary = {"task": res.task, "description": task.description, "metrics": res.metrics,
               "reference": _reference(task), "checks": [c.as_dict() for c in res.checks], "pass": res.passed,
               "seed": res.seed, "robots": n, "steps": steps, "seconds": seconds,
               "params": {k: float(v) for k, v in P.flatten(P.as_arrays(res.params)).items()}, "versions": versions()}
    files = {}
    if out:
        from . import plots

        write_json(os.path.join(out, "metrics.json"), summary)
        files["metrics"] = os.path.join(out, "metrics.json")
        _save_signals(os.path.join(out, "signals.npz"), res.signals)
        files["signals"] = os.path.join(out, "signals.npz")
        if plots.top_down(res, os.path.join(out, "top_down.png")):
            files["top_down"] = os.path.join(out, "top_down.png")
        files["figure"] = plots.save_task_figure(task, res, os.path.join(out, "figure.png"))
        if a.video:
            from .video import write_video

            log("  writing the video ...")
            files["video"] = write_video(res, os.path.join(out, "video.mp4"), fps=a.fps, dt=float(setup.dt))
        summary["files"] = files
        write_json(os.path.join(out, "metrics.json"), summary)
    if a.json:
        print(json.dumps(summary, indent=2))
    else:
        print(res.summary())
        if out:
            print(f"wrote {', '.join(os.path.basename(f) for f in files.values())} to {out}")
    sys.stdout.flush()
    return 0 if res.passed else 1
