"""Parameters of robot parts: fields with a declared range, nested bundles, checks.

A part's parameters are a frozen pytree dataclass whose fields are declared with
``param(default, low=..., high=...)``: the allowed range is stated once, beside the field,
and serves ``check`` (clear errors before compilation), the command line's ``--set`` and
tuning's projection to unconstrained coordinates. A robot's parameters are a ``Bundle``
of its parts' parameters, by part name: ``params.centring.gain``.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rendering.checks import is_concrete, pytree_dataclass

__all__ = ["Bundle", "Range", "as_arrays", "check", "flatten", "param", "params_dataclass", "ranges", "replace", "text"]


class Range(NamedTuple):
    """Allowed values of a parameter: ``low`` to ``high`` (None: unbounded), each end
    open (excluded) or closed; ``unit`` and ``doc`` say what it is."""

    low: float | None
    high: float | None
    low_open: bool = False
    high_open: bool = False
    unit: str = ""
    doc: str = ""

    def contains(self, a: np.ndarray) -> bool:
        ok = np.isfinite(a)
        if self.low is not None:
            ok &= (a > self.low) if self.low_open else (a >= self.low)
        if self.high is not None:
            ok &= (a < self.high) if self.high_open else (a <= self.high)
        return bool(np.all(ok))

    def describe(self) -> str:
        lo = "-inf" if self.low is None else f"{self.low:g}"
        hi = "inf" if self.high is None else f"{self.high:g}"
        left = "(" if self.low is None or self.low_open else "["
        right = ")" if self.high is None or self.high_open else "]"
        return f"{left}{lo}, {hi}{right}" + (f" {self.unit}" if self.unit else "")


def param(default: float, *, low: float | None = None, high: float | None = None, low_open: bool = False,
          high_open: bool = False, unit: str = "", doc: str = ""):
    """A parameter field: its default and allowed range (see ``Range``)."""
    rng = Range(low, high, low_open, high_open, unit, doc)
    if not rng.contains(np.asarray(default, np.float64)):
        raise ValueError(f"default {default!r} is outside its own range {rng.describe()}")
    return dataclasses.field(default=default, metadata={"range": rng})


def params_dataclass(cls):
    """Make ``cls`` (fields declared with ``param``) a frozen pytree dataclass of traced
    leaves, with ``replace(**fields)``."""
    cls.replace = lambda self, **kw: dataclasses.replace(self, **kw)
    return pytree_dataclass(cls)


class Bundle(Mapping):
    """An immutable mapping with attribute access, registered as a pytree (its values are
    the children, its keys static): a robot's parameters by part, a rollout's signals by
    name. ``b.replace(name=value)`` returns a new bundle."""

    __slots__ = ("_d",)

    def __init__(self, items: Mapping | None = None, /, **kwargs):
        object.__setattr__(self, "_d", dict(items or {}, **kwargs))

    def __getattr__(self, name):
        try:
            return self._d[name]
        except KeyError:
            raise AttributeError(f"no {name!r} here; available: {sorted(self._d)}") from None

    def __setattr__(self, name, value):
        raise AttributeError("a Bundle is immutable: use .replace(...)")

    def __getitem__(self, key):
        return self._d[key]

    def __iter__(self):
        return iter(self._d)

    def __len__(self):
        return len(self._d)

    def __repr__(self):
        return "Bundle(" + ", ".join(f"{k}={v!r}" for k, v in self._d.items()) + ")"

    def replace(self, **kwargs) -> "Bundle":
        unknown = set(kwargs) - set(self._d)
        if unknown:
            raise ValueError(f"unknown names {sorted(unknown)}; available: {sorted(self._d)}")
        return Bundle({**self._d, **kwargs})

    def __eq__(self, other):
        return isinstance(other, Bundle) and self._d == other._d

    __hash__ = None


jax.tree_util.register_pytree_with_keys(
    Bundle,
    lambda b: ([(jax.tree_util.DictKey(k), v) for k, v in b._d.items()], tuple(b._d)),
    lambda keys, vals: Bundle(dict(zip(keys, vals))),
    flatten_func=lambda b: (list(b._d.values()), tuple(b._d)),
)


def _fields(p) -> list[tuple[str, Any, Range | None]]:
    if dataclasses.is_dataclass(p):
        return [(f.name, getattr(p, f.name), f.metadata.get("range")) for f in dataclasses.fields(p)]
    if isinstance(p, Mapping):
        return [(k, v, None) for k, v in p.items()]
    return []


def _walk(p, prefix: str):
    for name, v, rng in _fields(p):
        path = f"{prefix}.{name}" if prefix else name
        if dataclasses.is_dataclass(v) or isinstance(v, Mapping):
            yield from _walk(v, path)
        else:
            yield path, v, rng


def flatten(params) -> dict[str, Any]:
    """``{"centring.gain": value, ...}``: every leaf by its dotted path."""
    return {path: v for path, v, _ in _walk(params, "")}


def ranges(params) -> dict[str, Range]:
    """The declared ``Range`` of every leaf, by dotted path (unbounded if undeclared)."""
    return {path: (r or Range(None, None)) for path, _, r in _walk(params, "")}


def check(params, *, name: str = "params"):
    """Raise one ``ValueError`` naming the first concrete leaf that is not finite or lies
    outside its declared range; traced leaves pass (they were checked where concrete).
    Returns ``params``."""
    for path, v, rng in _walk(params, ""):
        if not is_concrete(v):
            continue
        a = np.asarray(v, np.float64)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}.{path} must be finite, got {a.tolist()}")
        if rng is not None and not rng.contains(a):
            raise ValueError(f"{name}.{path} must be in {rng.describe()}, got {a.tolist()}")
    return params


def replace(params, values: Mapping[str, Any] | None = None, /, **kwargs):
    """A copy of ``params`` with leaves replaced by dotted path:
    ``replace(p, {"centring.gain": 3.0})``. Unknown paths raise naming the known ones."""
    values = dict(values or {}, **kwargs)
    known = flatten(params)
    unknown = [k for k in values if k not in known]
    if unknown:
        raise ValueError(f"unknown parameter {unknown[0]!r}; known: {', '.join(known)}")

    def rebuild(p, prefix):
        if dataclasses.is_dataclass(p) or isinstance(p, Mapping):
            new = {}
            for name, v, _ in _fields(p):
                path = f"{prefix}.{name}" if prefix else name
                new[name] = values[path] if path in values else rebuild(v, path)
            return dataclasses.replace(p, **new) if dataclasses.is_dataclass(p) else Bundle(new)
        return p

    return rebuild(params, "")


def as_arrays(params):
    """Every leaf as a float32 array (so that a tuning loop's first call and later ones
    trace the same types: Python floats and arrays would compile twice)."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), params)


def text(v) -> str:
    """An option's value as text that is the same in every process and run: ``repr``, an
    array by its shape, dtype and bytes (a SHA-256 digest's first 16 hex digits). What
    makes two tasks the same experiment, and a checkpoint one of the same run."""
    if isinstance(v, (np.ndarray, jax.Array)):
        a = np.asarray(v)
        return f"array{a.shape}{a.dtype}:{hashlib.sha256(a.tobytes()).hexdigest()[:16]}"
    return repr(v)
