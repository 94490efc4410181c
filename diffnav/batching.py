"""Large batches of robots on the CPU: split over its devices, run in cache-sized chunks.

A batch of 1024 robots' images is limited by memory traffic (the per-ray arrays leave the
cache), and a loop over chunks inside one program runs on one thread. Splitting the CPU
into devices (``jax.config.update("jax_num_cpu_devices", n)`` at program start, before any
computation) gives each core its own loop over chunks that fit its cache:
``sharded_map`` is ``jax.vmap`` computed that way.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from rendering.checks import check_int


def sharded_map(f, *, chunk: int | None = 16):
    """``g(xs, *shared) == jax.vmap(f, (0,) + (None,) * len(shared))(xs, *shared)``.

    ``xs`` is a pytree of arrays with a common leading (batch) axis, ``shared`` any pytrees
    passed whole to every call. With several devices (``jax.devices()``: GPUs, or CPU
    devices from ``jax_num_cpu_devices``) the batch is padded to a multiple of their number,
    split over them with ``jax.shard_map``, and each device runs its share ``chunk`` items
    at a time (``jax.lax.map(..., batch_size=chunk)``), or all at once with ``chunk=None``
    (``jax.vmap``: what rollouts use); the result has the batch's leading axis. On one
    device it is ``jax.vmap`` (a loop over chunks would run on one thread). Works under
    ``jit`` and ``grad``.

    Measured here (2 cores, ``jax_num_cpu_devices=2``, 1024 robots' 64x48 pinholes, chunks of
    16): 1.6x ``jax.vmap``'s throughput; 250-unit rings, whose batch fits the cache, ran
    slower (keep ``jax.vmap`` for them); see ``diffnav bench render``.
    """
    if chunk is not None:
        chunk = check_int("chunk", chunk, minimum=1)

    def g(xs, *shared):
        leaves = jax.tree.leaves(xs)
        if not leaves:
            raise ValueError("sharded_map: xs must hold at least one array")
        sizes = {np.shape(a)[0] if np.ndim(a) else None for a in leaves}
        if len(sizes) != 1 or None in sizes:
            raise ValueError(f"sharded_map: every array of xs needs the same leading (batch) axis, got sizes {sizes}")
        n = sizes.pop()
        devices = jax.devices()
        if len(devices) == 1:
            return jax.vmap(f, (0,) + (None,) * len(shared))(xs, *shared)
        pad = (-n) % len(devices)
        if pad:
            xs = jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]), xs)
        mesh = Mesh(np.array(devices), ("batch",))

        def body(xb, *sh):
            if chunk is None:
                return jax.vmap(f, (0,) + (None,) * len(sh))(xb, *sh)
            return jax.lax.map(lambda x: f(x, *sh), xb, batch_size=min(chunk, (n + pad) // len(devices)))

        out = jax.shard_map(body, mesh=mesh, in_specs=(PartitionSpec("batch"),) + (PartitionSpec(),) * len(shared),
                            out_specs=PartitionSpec("batch"),
                            # each item's computation is independent (no collectives); the
                            # check would ask every loop carry inside f (a rollout's scan) to
                            # be marked as varying over the devices
                            check_vma=False)(xs, *shared)
        return jax.tree.map(lambda a: a[:n], out) if pad else out

    return g
