"""Timing shared by the benchmarks: the best time over interleaved windows."""

from __future__ import annotations

import time


def _time(fn, min_time=0.2):
    fn()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < min_time:
        fn()
        n += 1
    return (time.perf_counter() - t0) / max(n, 1)


def _time_interleaved(fns: dict, rounds: int = 3, min_time: float = 0.1) -> dict:
    """Best time of each function over ``rounds`` interleaved windows (this machine's speed
    drifts by 2x over seconds: interleaving keeps the ratios between methods honest)."""
    best = {k: float("inf") for k in fns}
    for _ in range(rounds):
        for k, fn in fns.items():
            best[k] = min(best[k], _time(fn, min_time))
    return best
