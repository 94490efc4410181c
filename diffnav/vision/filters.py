"""Low-pass filters and resampling for rings (1-D, circular) and 2-D images.

The interpolation assumptions of I2A hold only on smoothed images, so every estimator in
``diffnav.flow`` is usually fed images filtered here. The Gaussian width ``sigma`` (pixels)
is a traced, differentiable parameter; the kernel radius is static.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from rendering.checks import check_image


def gaussian_kernel(sigma, radius: int) -> jax.Array:
    """Normalised Gaussian taps (2 * radius + 1,) of width ``sigma`` pixels (> 0).

    ``sigma`` may be traced; near 0 the kernel tends to a unit impulse.
    """
    x = jnp.arange(-radius, radius + 1, dtype=jnp.float32)
    s = jnp.maximum(jnp.asarray(sigma, jnp.float32), 1e-3)
    w = jnp.exp(-0.5 * (x / s) ** 2)
    return w / jnp.sum(w)


def _radius(sigma, radius):
    if radius is not None:
        return int(radius)
    try:
        return max(1, int(math.ceil(3.0 * float(sigma))))
    except (TypeError, jax.errors.ConcretizationTypeError):
        raise ValueError("gaussian filters with a traced sigma need a static radius=") from None


def blur_ring(f, sigma, *, radius: int | None = None) -> jax.Array:
    """Circular Gaussian blur of a ring image ``f`` (N,) (or (..., N), along the last axis)."""
    f = check_image("f", f, ndim=(1,), batch_ok=True)
    r = _radius(sigma, radius)
    k = gaussian_kernel(sigma, r)
    n = f.shape[-1]
    if 2 * r + 1 > n:
        raise ValueError(f"blur radius {r} needs a ring of at least {2 * r + 1} units, got {n}")
    # by FFT (the circular convolution with the same taps), not as a sum of shifted slices:
    # XLA fuses an elementwise producer (such as the renderer's shading) into every slice of
    # such a sum and recomputes it 2r+1 times; an FFT takes its input from memory
    taps = jnp.zeros((n,), k.dtype).at[jnp.arange(-r, r + 1) % n].set(k)
    H = jnp.fft.rfft(taps).reshape((1,) * (f.ndim - 1) + (-1,))
    return jnp.fft.irfft(jnp.fft.rfft(f, axis=-1) * H, n=n, axis=-1).astype(f.dtype)


def blur_image(f, sigma, *, radius: int | None = None) -> jax.Array:
    """Separable Gaussian blur of a 2-D image ``f`` (H, W) with edge replication."""
    f = check_image("f", f, ndim=(2,), batch_ok=True)
    r = _radius(sigma, radius)
    k = gaussian_kernel(sigma, r)

    def along(x, axis):
        n = x.shape[axis]
        if n <= 3 * (2 * r + 1):
            # a short axis: one product with the (n, n) banded matrix of the taps, edges
            # folded in. Measured (the frontal task's 32 x 24 px pair, radius 8, one
            # forward-mode tuning step of 8 robots, 2026-12-25): tracing 1.2 s faster, the
            # step 18-22 % and the forward rollout 12-35 % faster than the sum of 17 slices
            # per axis (the same compile time); a long axis costs n / (2 r + 1) times the
            # slices' multiplications
            t = np.arange(2 * r + 1)[:, None]
            band = np.zeros((2 * r + 1, n, n), np.float32)
            band[t, np.arange(n)[None, :], np.clip(np.arange(n)[None, :] + t - r, 0, n - 1)] = 1.0
            K = jnp.tensordot(k, jnp.asarray(band), axes=1)  # out[i] = sum_j K[i, j] x[j]
            return jnp.moveaxis(jnp.tensordot(jnp.moveaxis(x, axis, -1), K, axes=((-1,), (1,)),
                                              precision=jax.lax.Precision.HIGHEST), -1, axis)
        pad = [(0, 0)] * x.ndim
        pad[axis] = (r, r)
        xp = jnp.pad(x, pad, mode="edge")
        out = jnp.zeros_like(x)
        for i in range(2 * r + 1):
            out = out + k[i] * jax.lax.slice_in_dim(xp, i, i + n, axis=axis)
        return out

    return along(along(f, -1), -2)


def downsample_ring(f) -> jax.Array:
    """Blur (sigma 1) and take every second unit of a ring (N even)."""
    if f.shape[-1] % 2:
        raise ValueError(f"downsample_ring needs an even number of units, got {f.shape[-1]}")
    return blur_ring(f, 1.0, radius=3)[..., ::2]


def downsample_image(f) -> jax.Array:
    """Blur (sigma 1) and take every second pixel in each direction."""
    return blur_image(f, 1.0, radius=3)[..., ::2, ::2]
