"""Input checks and guarded arithmetic shared by ``rendering`` and ``diffnav`` (public).

Every check runs at trace time, before compilation, and raises one ``ValueError`` naming
the parameter and the allowed range. Traced values (inside ``jit``/``vmap``/``grad``)
pass unchecked: they are checked where they were concrete.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

TINY = 1e-12


def to_device(a, dtype=None) -> jax.Array:
    """``a`` (a NumPy array, numbers, a list) converted on the host to ``dtype`` (default:
    its own, canonicalised) and put on the default device.

    For building scenes, tables and a batch's info on the host: ``jnp.asarray`` of a NumPy
    array or a list, like jnp arithmetic, compiles a program for every new shape the first
    time (27-40 ms each, measured 2026-12-25; a corridor task's first batch took 2.6 s),
    ``jax.device_put`` copies (0.3 ms)."""
    return jax.device_put(np.asarray(a, dtype))


def pytree_dataclass(cls=None, *, static: tuple[str, ...] = ()):
    """Make ``cls`` a frozen dataclass registered as a pytree.

    Fields named in ``static`` are metadata (shapes, structural choices: part of the
    compiled program); every other field is a traced leaf.
    """

    def wrap(c):
        c = dataclasses.dataclass(frozen=True)(c)
        names = [f.name for f in dataclasses.fields(c)]
        data = [n for n in names if n not in static]
        return jax.tree_util.register_dataclass(c, data_fields=data, meta_fields=list(static))

    return wrap if cls is None else wrap(cls)

def is_concrete(x: Any) -> bool:
    """True when ``x`` holds values we can inspect now (not a tracer)."""
    leaves = jax.tree_util.tree_leaves(x)
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in leaves)

def check_finite(name: str, value: Any) -> np.ndarray:
    """Return ``value`` as a float array; raise ``ValueError`` naming ``name`` if not finite."""
    arr = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def check_positive(name: str, value: Any, *, allow_zero: bool = False):
    """``value`` (a number or an array) must be finite and > 0 (>= 0 with ``allow_zero``).

    Returns a float for a concrete scalar, a NumPy array for a concrete array, and a traced
    value unchanged (it cannot be inspected here).
    """
    if not is_concrete(value):
        return value
    rng = "a finite number >= 0" if allow_zero else "a finite number > 0"
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {rng}, got {value!r}") from None
    ok = np.all(np.isfinite(a)) and (np.all(a >= 0) if allow_zero else np.all(a > 0))
    if not ok or a.size == 0:
        raise ValueError(f"{name} must be {rng}, got {a.tolist()}")
    return float(a) if a.ndim == 0 else a


def check_int(name: str, value: Any, *, minimum: int = 0) -> int:
    """Return ``value`` as int; raise if it is not an integer >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if int(value) < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def safe_div(num, den, *, eps: float = TINY, saturate: bool = False):
    """``num / den`` guarded by a double ``where``: finite value and gradient at ``den ~ 0``.

    Where ``|den| < eps`` the result is 0 (an ill-posed estimate contributes nothing), or
    with ``saturate=True`` ``num / (eps * sign(den))`` (a huge value of the right sign: the
    ray caster's slab distances, where 1/0 means "never").
    """
    small = jnp.abs(den) < eps
    if saturate:
        return num / jnp.where(small, jnp.where(den < 0, -eps, eps), den)
    return jnp.where(small, 0.0, num / jnp.where(small, 1.0, den))


def safe_sqrt(x, *, eps: float = TINY):
    """``sqrt(max(x, 0))`` with a finite gradient at and below zero."""
    pos = x > eps
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def check_image(name: str, f, *, ndim: tuple[int, ...], batch_ok: bool = False) -> jax.Array:
    """``f`` as a float array of one of the allowed ranks; raise ``ValueError`` naming it."""
    if not hasattr(f, "shape") or not hasattr(f, "dtype"):
        f = np.asarray(f)
    if not jnp.issubdtype(f.dtype, jnp.floating):
        raise ValueError(f"{name} must be a floating-point array, got dtype {f.dtype}")
    if batch_ok:
        if f.ndim < min(ndim):
            raise ValueError(f"{name} must have at least {min(ndim)} dimensions, got shape {f.shape}")
    elif f.ndim not in ndim:
        raise ValueError(f"{name} must have {' or '.join(map(str, ndim))} dimensions, got shape {f.shape}")
    if any(s == 0 for s in f.shape):
        raise ValueError(f"{name} must not be empty, got shape {f.shape}")
    return jnp.asarray(f)


def check_same_shape(names: tuple[str, ...], *arrays) -> None:
    """Raise ``ValueError`` naming ``names`` unless all ``arrays`` have one shape."""
    shapes = {a.shape for a in arrays}
    if len(shapes) != 1:
        raise ValueError(f"{', '.join(names)} must have the same shape, got {[a.shape for a in arrays]}")
