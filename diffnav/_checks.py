"""Input checks shared by diffnav's public functions (run at trace time, before compiling)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np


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
    shapes = {a.shape for a in arrays}
    if len(shapes) != 1:
        raise ValueError(f"{', '.join(names)} must have the same shape, got {[a.shape for a in arrays]}")


def check_positive_int(name: str, value, *, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_positive(name: str, value) -> None:
    """``value`` (a number or array, e.g. a reference step) must be finite and > 0.

    Checked when concrete; traced values pass (they are checked by the caller's caller).
    """
    if isinstance(value, jax.core.Tracer):
        return
    v = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(v)) or np.any(v <= 0):
        raise ValueError(f"{name} must be finite and > 0, got {v.tolist()}")


def safe_div(num, den, eps: float = 1e-12):
    """Double-``where`` guarded division: finite value and gradient where ``|den| < eps``."""
    small = jnp.abs(den) < eps
    return jnp.where(small, 0.0, num / jnp.where(small, 1.0, den))


def ridge_solve(A, b, rel: float = 1e-6):
    """Solve ``A x = b`` (..., k, k) with a ridge ``rel * trace(A) / k + tiny`` on the diagonal.

    Finite (zero) solution and gradients for a singular or zero ``A``.
    """
    k = A.shape[-1]
    tr = jnp.trace(A, axis1=-2, axis2=-1)[..., None, None]
    lam = rel * tr / k + 1e-20
    eye = jnp.broadcast_to(jnp.eye(k, dtype=A.dtype), A.shape)
    return jnp.linalg.solve(A + lam * eye, b[..., None])[..., 0]


__all__ = ["check_image", "check_same_shape", "check_positive_int", "check_positive",
           "safe_div", "ridge_solve", "math"]
