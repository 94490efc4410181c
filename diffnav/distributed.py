"""Several processes, on one machine or several hosts, with ``jax.distributed``.

Each process runs the same program (``diffnav run`` / ``diffnav tune``, or a script) and
calls ``initialize`` first; ``jax.devices()`` then lists every process's devices, and
``sharded_map`` (so every task's rollouts and every tuning step) splits the robot batch
over all of them: each process computes its share. Results that leave compiled code are
gathered to every process (``gather``): metrics, signals and the tuning loop's
bookkeeping are the same everywhere, and only process 0 writes files (``is_main``).

On CPUs the processes exchange arrays through Gloo (TCP); on GPUs through NCCL. Tested
with two local processes on loopback (``tests/test_distributed.py``).
"""

from __future__ import annotations

import re

import jax

__all__ = ["gather", "initialize", "is_main"]


def initialize(coordinator: str, num_processes: int, process_id: int) -> None:
    """Join a run of ``num_processes`` processes whose process 0 listens at
    ``coordinator`` (``"host:port"``; every process passes the same). Call before any
    JAX computation. Bad values raise ``ValueError`` naming them."""
    if not isinstance(coordinator, str) or not re.fullmatch(r"[^\s:]+:\d{1,5}", coordinator):
        raise ValueError(f"coordinator must be 'host:port', got {coordinator!r}")
    if not isinstance(num_processes, int) or isinstance(num_processes, bool) or num_processes < 1:
        raise ValueError(f"num_processes must be an integer >= 1, got {num_processes!r}")
    if not isinstance(process_id, int) or isinstance(process_id, bool) or not 0 <= process_id < num_processes:
        raise ValueError(f"process_id must be an integer in [0, {num_processes - 1}], got {process_id!r}")
    # the CPU devices' collectives (GPUs use NCCL whatever this says); set before the
    # backends start, which asking for the devices here would do
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator, num_processes=num_processes, process_id=process_id)


def is_main() -> bool:
    """Whether this is process 0 (the one that writes files and prints)."""
    return jax.process_index() == 0


def gather(tree):
    """``tree`` with every array that spans several processes gathered whole onto this
    one (a no-op in a single process, for arrays this process holds entirely, and inside
    a traced function, where the arrays stay sharded)."""
    if jax.process_count() == 1:
        return tree
    from jax.experimental import multihost_utils

    def one(x):
        if isinstance(x, jax.core.Tracer):  # inside a compiled program: the arrays stay sharded
            return x
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            return multihost_utils.process_allgather(x, tiled=True)
        return x

    return jax.tree.map(one, tree)

