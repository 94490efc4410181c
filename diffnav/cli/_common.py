"""What the commands share: one-line usage errors, parameter overrides, output folders,
JSON on disk, the persistent compilation cache, versions."""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import sys
import tempfile

__all__ = ["Parser", "UsageError", "apply_overrides", "compilation_cache", "discard_out_dir", "get_task", "log", "new_out_dir",
           "parse_options", "parse_sets", "read_params_file", "versions", "write_json"]


class UsageError(Exception):
    """Bad input on the command line: printed as one line on stderr, exit status 2."""


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line on stderr (exit status 2)."""

    def error(self, message):
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        sys.exit(2)


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def positive_int(name: str):
    def conv(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= 1, got {s!r}") from None
        if v < 1:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= 1, got {s!r}")
        return v

    return conv


def finite_float(name: str, *, positive: bool = False):
    def conv(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a finite number, got {s!r}") from None
        if not math.isfinite(v) or (positive and v <= 0):
            raise argparse.ArgumentTypeError(f"{name} must be a finite number{' > 0' if positive else ''}, got {s!r}")
        return v

    return conv


def get_task(name: str, *, option_items=(), **options):
    """``tasks.get(name, **options)`` with the ``--option NAME=VALUE`` items' keywords; a
    task's refusal or an unknown option as a usage error."""
    import tasks

    extra = parse_options(option_items)
    try:
        return tasks.get(name, **{**extra, **options})
    except ValueError as exc:
        raise UsageError(f"TASK: {exc}") from None
    except TypeError as exc:  # a keyword the task's constructor does not take
        raise UsageError(f"--option: {name} takes no such option ({exc})") from None


def parse_options(items) -> dict:
    """``["randomise=true", "x_spread=0.2"]`` -> a task's constructor keywords: ``true`` /
    ``false`` as booleans, integers and finite numbers as numbers, anything else as text."""
    out = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        name, value = name.strip(), value.strip()
        if not sep or not name.isidentifier() or name == "dynamics":
            raise UsageError(f"--option expects name=value with a task's keyword (e.g. randomise=true; "
                             f"--dynamics for the body), got {item!r}")
        if value.lower() in ("true", "false"):
            out[name] = value.lower() == "true"
            continue
        try:
            out[name] = int(value)
        except ValueError:
            try:
                v = float(value)
            except ValueError:
                out[name] = value
            else:
                if not math.isfinite(v):
                    raise UsageError(f"--option {name}: the value must be a finite number, got {value!r}") from None
                out[name] = v
    return out


def parse_sets(items) -> dict:
    """``["centring.gain=3", ...]`` -> ``{"centring.gain": 3.0}`` (finite numbers only)."""
    out = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise UsageError(f"--set expects name=value (e.g. centring.gain=3), got {item!r}")
        try:
            v = float(value)
        except ValueError:
            raise UsageError(f"--set {name}: the value must be a finite number, got {value!r}") from None
        if not math.isfinite(v):
            raise UsageError(f"--set {name}: the value must be a finite number, got {value!r}")
        out[name.strip()] = v
    return out


def read_params_file(path: str) -> dict:
    """A JSON object of dotted names and numbers, or one with such an object under
    ``"params"`` (what ``diffnav tune`` writes as ``params.json``)."""
    try:
        with open(path) as f:
            data = json.load(f)
    except OSError as exc:
        raise UsageError(f"--params-file {path!r} cannot be read ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise UsageError(f"--params-file {path!r} is not JSON ({exc.msg}, line {exc.lineno})") from None
    if isinstance(data, dict) and isinstance(data.get("params"), dict):
        data = data["params"]
    if not isinstance(data, dict) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                             for v in data.values()):
        raise UsageError(f"--params-file {path!r} must hold a JSON object of parameter names and numbers")
    return {str(k): float(v) for k, v in data.items()}


def apply_overrides(params, updates: dict, source: str):
    """``params`` with ``updates`` (dotted names), each checked against its declared range."""
    from diffnav.robot import params as P

    if not updates:
        return params
    flat = P.flatten(params)
    for name in updates:
        if name not in flat:
            raise UsageError(f"{source}: unknown parameter {name!r}; known: {', '.join(flat)}")
    ranges = P.ranges(params)
    for name, v in updates.items():
        r = ranges[name]
        if not r.contains(v):
            raise UsageError(f"{source}: {name} = {v:g} is outside its range {r.describe()}")
    return P.replace(params, updates)


def new_out_dir(arg: str | None, stem: str, *, run: str | None = None) -> str:
    """``arg``, or ``runs/<stem>-<local time>`` (made if missing).

    ``run``: the file that marks a folder as holding a run of this command (``config.json``
    for ``tune``): an ``--out`` folder that holds one is refused (continue it with
    ``--resume``), never written over.
    """
    if arg and run and os.path.exists(os.path.join(arg, run)):
        raise UsageError(f"--out {arg!r} already holds a run ({run}): continue it with --resume {arg}, "
                         f"or give another folder")
    path = arg or os.path.join("runs", f"{stem}-{datetime.datetime.now().strftime('%Y%m%d-%H%M%S')}")
    made = not os.path.isdir(path)
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {path!r} cannot be made ({exc.strerror})") from None
    if made:
        _MADE.add(os.path.abspath(path))
    return path


_MADE: set[str] = set()  # the folders new_out_dir made in this process


def discard_out_dir(path: str | None, *, keep: tuple[str, ...] = ()) -> None:
    """Remove ``path`` if ``new_out_dir`` made it and it holds nothing but files named in
    ``keep``: a command that fails before any result leaves no folder behind."""
    if not path or os.path.abspath(path) not in _MADE:
        return
    try:
        names = os.listdir(path)
        if all(n in keep or n.startswith(".tmp-") for n in names):
            for n in names:
                os.remove(os.path.join(path, n))
            os.rmdir(path)
            _MADE.discard(os.path.abspath(path))
    except OSError:  # a folder someone else writes into: left as it is
        pass


def write_json(path: str, obj) -> None:
    """Atomically (a temporary file renamed over ``path``)."""
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix=".json")
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=2, default=_jsonable)
        f.write("\n")
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # as an ordinary file (mkstemp makes it private)
    os.replace(tmp, path)


def _jsonable(x):
    import numpy as np

    a = np.asarray(x)
    return a.item() if a.ndim == 0 else a.tolist()


def versions() -> dict:
    import platform

    import jax
    import numpy as np
    import optax

    import diffnav

    return {"diffnav": diffnav.__version__, "jax": jax.__version__, "numpy": np.__version__, "optax": optax.__version__,
            "python": platform.python_version()}


def compilation_cache(enabled: bool) -> str | None:
    """Turn on JAX's persistent compilation cache (``$DIFFNAV_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/diffnav/jax`` or ``~/.cache/diffnav/jax``) unless ``enabled`` is
    False or ``DIFFNAV_NO_CACHE`` is set: a repeated command does not compile again."""
    if not enabled or os.environ.get("DIFFNAV_NO_CACHE"):
        return None
    import jax

    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    path = os.environ.get("DIFFNAV_CACHE_DIR") or os.path.join(base, "diffnav", "jax")
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None  # a read-only home: run without the cache
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return path
