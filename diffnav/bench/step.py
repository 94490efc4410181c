"""One tuning step of each task against the forward rollouts of the same batch.

Run: ``diffnav bench step`` (``--json``, ``--quick``, ``--tasks a,b``, ``--robots N``).
For each task (every task, or ``--tasks``; ``--quick``: centring, cruise and egomotion):
the program ``diffnav.tune`` compiles for one step over the task's ``tunable``
parameters (its gradient mode as ``gradient="auto"`` picks it, quick horizon, ``--robots``
robots, default 8, or the task's own number where it fixes one), and the forward
program it validates with (``tune``'s validation
loss) on the same batch of worlds. Reported: the step's trace and compile times
(``trace_s``, ``compile_s``), the forward program's (``forward_compile_s``), the run
times of both (the minimum over interleaved rounds: the machine's load moves single
timings by up to 2x here) and ``cost``, the step's run time in units of the forward
rollouts' (the issue's targets: compiled in under 20 s, at most 4x the forward rollouts).
"""

from __future__ import annotations

import sys
import time

from ._timing import _time_interleaved


def measure(task, *, names=None, robots: int = 8, learning_rate: float = 0.05, rounds: int = 5,
            min_time: float = 0.2) -> dict:
    """The step's and the forward program's compile and run times for ``task``, tuning
    ``names`` (default: the task's ``tunable``, else every parameter) with ``tune``'s
    default optimiser at ``learning_rate``; run times the best over ``rounds`` interleaved
    windows of at least ``min_time`` s each (``_timing``)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from diffnav import tune as T
    from diffnav.robot import params as P

    setup, p0 = task.setup(quick=True)
    p0 = P.as_arrays(p0)
    plan = T._plan(p0, names or task.tunable, setup, optimizer=None, learning_rate=learning_rate, clip_norm=1.0,
                   gradient="auto", task=task)  # as ``tune``'s defaults
    names, z, state, gradient = plan.names, plan.z, plan.opt_state, plan.gradient
    key = jax.random.PRNGKey(0)
    if task.fixed_robots:  # the bee tunnel's 13
        robots = task.n_default
    w, s = task.batch(key, robots, setup)
    args = (z, state, p0, w.scenes, w.info, s, key, jnp.float32(np.inf))
    t0 = time.perf_counter()
    lowered = T._step.trace(*args, opt=plan.opt, gradient=gradient, task=task, setup=setup, names=names,
                            ranges=plan.ranges).lower()
    t1 = time.perf_counter()
    step = lowered.compile()
    t2 = time.perf_counter()
    fargs = (p0, w.scenes, w.info, s, key)
    forward = T._loss.trace(*fargs, task=task, setup=setup).lower().compile()
    t3 = time.perf_counter()
    best = _time_interleaved({"step": lambda: jax.block_until_ready(step(*args)),
                              "forward": lambda: jax.block_until_ready(forward(*fargs))},
                             rounds=rounds, min_time=min_time)
    return dict(robots=robots, parameters=list(names), gradient=gradient, horizon=getattr(setup, "horizon", None), trace_s=t1 - t0,
                compile_s=t2 - t1, forward_compile_s=t3 - t2, step_s=best["step"], forward_s=best["forward"],
                cost=best["step"] / best["forward"])


def run(quick: bool = False, tasks: list[str] | None = None, robots: int = 8) -> dict:
    import jax

    import tasks as T

    jax.config.update("jax_numpy_rank_promotion", "raise")
    names = tasks or (["centring", "cruise", "egomotion"] if quick else T.list_tasks())
    out = {}
    for name in names:
        row = measure(T.get(name), robots=robots, rounds=3 if quick else 5)
        out[name] = row
        print(f"{name:16s} {row['gradient']:7s} {len(row['parameters'])} parameters  trace {row['trace_s']:5.1f} s  "
              f"compile {row['compile_s']:5.1f} s  step {row['step_s']:.4f} s  forward {row['forward_s']:.4f} s  "
              f"cost {row['cost']:5.2f}x", file=sys.stderr, flush=True)
    return dict(tasks=out, robots=robots, max_cost=max(r["cost"] for r in out.values()),
                max_compile_s=max(r["compile_s"] for r in out.values()))


def _summary(res: dict) -> str:
    lines = [f"{'task':16s} {'mode':7s} {'compile s':>9s} {'cost':>6s}"]
    for name, r in res["tasks"].items():
        lines.append(f"{name:16s} {r['gradient']:7s} {r['compile_s']:9.1f} {r['cost']:5.2f}x")
    lines.append(f"largest cost {res['max_cost']:.2f}x the forward rollouts, longest compile {res['max_compile_s']:.1f} s "
                 f"({res['robots']} robots)")
    return "\n".join(lines)


def _task_list(text: str) -> list[str]:
    import argparse

    import tasks as T

    names = [n for n in text.split(",") if n]
    unknown = [n for n in names if n not in T.list_tasks()]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"--tasks: unknown task {(unknown or [text])[0]!r}; known: {', '.join(T.list_tasks())}")
    return names


def main(argv=None) -> int:
    from diffnav.cli._common import positive_int

    from ._cli import bench_main

    return bench_main("step", __doc__, run, argv, summary=_summary,
                      options={"--tasks": dict(type=_task_list, default=None, metavar="A,B",
                                               help="tasks to measure (default: all)"),
                               "--robots": dict(type=positive_int("--robots"), default=8, metavar="N", help="robots in the batch (8)")})


if __name__ == "__main__":
    sys.exit(main())
