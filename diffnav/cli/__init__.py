"""The ``diffnav`` command line: ``run`` and ``tune`` tasks, list them, ``render`` views,
``bench`` the pieces. Bad arguments get one line on stderr and exit status 2."""

from __future__ import annotations

import sys

from ._common import Parser, UsageError, compilation_cache, positive_int

__all__ = ["entry", "main"]


def _parser() -> Parser:
    import diffnav
    from rendering.worlds import BUILDERS

    from . import render, run, tune

    ap = Parser(prog="diffnav", description="Differentiable robot navigation by insect vision "
                                            "(Srinivasan et al. 1999) on the CPU.")
    ap.add_argument("--version", action="version", version=f"diffnav {diffnav.__version__}")
    ap.add_argument("--no-cache", action="store_true",
                    help="no persistent compilation cache (also: DIFFNAV_NO_CACHE=1; folder: DIFFNAV_CACHE_DIR)")
    ap.add_argument("--devices", type=positive_int("--devices"), default=None, metavar="N",
                    help="split the CPU into N JAX devices: rollouts and tuning spread their robots over them "
                         "(GPUs are all used without it)")
    ap.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                    help="run as one of several processes (jax.distributed; hosts or local): process 0 listens "
                         "here; every process passes the same, with --num-processes and its own --process-id")
    ap.add_argument("--num-processes", type=positive_int("--num-processes"), default=None, metavar="N")
    ap.add_argument("--process-id", type=int, default=None, metavar="I", help="0 .. N-1; process 0 prints and writes")
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    run.add_parser(sub)
    run.add_parser(sub, "task", "the same as 'run'")
    tune.add_parser(sub)
    sub.add_parser("tasks", help="list the paper's experiments")
    render.add_parser(sub, BUILDERS)
    b = sub.add_parser("bench", help="benchmarks (ratios against a baseline in the same run)")
    b.add_argument("what", choices=["render", "flow", "rollout", "tune", "step", "clutter", "stereo", "vision"])
    b.add_argument("rest", nargs="...")
    return ap


def _tasks() -> int:
    import tasks

    for name in tasks.list_tasks():
        t = tasks.get(name)
        print(f"{name:15s} {'closed loop' if t.closed_loop else 'open loop  '}  {t.description}")
    return 0


def _processes(a) -> None:
    """Join a multi-process run (``--coordinator``); the processes other than 0 compute
    their share of every batch and write nothing (their stdout is discarded)."""
    if a.coordinator is None:
        if a.num_processes is not None or a.process_id is not None:
            raise UsageError("--num-processes and --process-id need --coordinator HOST:PORT")
        return
    if a.num_processes is None or a.process_id is None:
        raise UsageError("--coordinator needs --num-processes N and --process-id I")
    import os
    import tempfile

    from diffnav import distributed

    distributed.initialize(a.coordinator, a.num_processes, a.process_id)
    # the collectives' library prints to the C-level stdout ("[Gloo] Rank 0 is connected
    # ..."): that goes to stderr, so that stdout keeps exactly what the command prints
    sys.stdout.flush()
    real = os.dup(1)
    os.dup2(2, 1)
    sys.stdout = os.fdopen(real, "w", buffering=1) if distributed.is_main() else open(os.devnull, "w")  # noqa: SIM115
    if not distributed.is_main():
        if hasattr(a, "no_files"):
            a.no_files = True
        if a.cmd == "tune" and not a.resume:
            a.out = tempfile.mkdtemp(prefix="diffnav-process-")
        if hasattr(a, "no_progress"):
            a.no_progress = True


def main(argv=None) -> int:
    a = _parser().parse_args(argv)
    if a.devices is not None:
        import jax

        jax.config.update("jax_num_cpu_devices", a.devices)  # before any computation: JAX reads it once
    compilation_cache(not a.no_cache)
    try:
        _processes(a)
        if a.cmd == "tasks":
            return _tasks()
        if a.cmd in ("run", "task"):
            from .run import command

            return command(a)
        if a.cmd == "tune":
            from .tune import command

            return command(a)
        if a.cmd == "render":
            from .render import command

            return command(a)
        if a.cmd == "bench":
            import importlib

            return importlib.import_module(f"diffnav.bench.{a.what}").main(a.rest)
    except UsageError as exc:
        print(f"diffnav {a.cmd}: error: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # a value the library refuses (its messages name the argument)
        print(f"diffnav {a.cmd}: error: {exc}", file=sys.stderr)
        return 2
    return 1


def entry(argv=None) -> None:
    """The ``diffnav`` program: ``main``'s status as the process's exit status.

    A command that fails while a background thread is still busy (``tune`` compiles its
    step while it checks the first batch's starts: a start that fails its check raises at
    once) exits now rather than once that thread is done: the interpreter would wait for
    it at exit (a tuning step's compile, 10-40 s). Nothing of the command is left unwritten
    by that: its outputs are written, atomically, by the command's own thread.
    """
    import os
    import threading

    code = main(argv)
    if code and any(t.is_alive() and not t.daemon for t in threading.enumerate() if t is not threading.main_thread()):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    entry()
