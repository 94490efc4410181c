"""Test configuration: strict numerics and a small fast world."""

import os

# The default run is dominated by XLA's compilation (the programs run for a fraction of
# their compile time): LLVM's optimisation level 0 compiles them faster, the same HLO and
# IEEE semantics (measured, a clean checkout, 2 cores: 11 m 45 s -> 9 m 16 s, CPU 21.9 ->
# 16.7 min). The notebooks (CI runs them after the tests) and every command run at XLA's
# default level; DIFFNAV_TEST_OPTIMIZED=1 runs the tests there too.
if not os.environ.get("DIFFNAV_TEST_OPTIMIZED"):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

import jax
import pytest

jax.config.update("jax_numpy_rank_promotion", "raise")
# one persistent compilation cache for the run's workers (the same programs are compiled by
# several tests: a task's quick run, its command line and the README's snippets), inside the
# checkout's (git-ignored) .pytest_cache, so a repeated local run reuses it too
jax.config.update("jax_compilation_cache_dir",
                  os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".pytest_cache", "jax"))

import rendering as R  # noqa: E402


@pytest.fixture(scope="session")
def corridor():
    """A long corridor (walls only, so no occlusion edges in a ring's view)."""
    return R.worlds.corridor(length=40.0, width=0.6, floor=None,
                             capacity=R.Capacity(walls=2, boxes=0, cylinders=0, planes=0,
                                                 spheres=0, quads=0, textures=2))


@pytest.fixture(scope="session")
def small_ring():
    return R.Ring(n_units=60)


@pytest.fixture(scope="session")
def small_pinhole():
    return R.Pinhole(width=16, height=12)


@pytest.fixture
def prism_search(request, monkeypatch):
    """Parametrised indirectly with the prism search of multi-row grids,
    ``rendering.raycast._SEARCH``: "columns" (the default) or "rays"."""
    from rendering import raycast, views

    monkeypatch.setattr(raycast, "_SEARCH", request.param)
    views._render.clear_cache()  # compiled programs embed the choice
    yield request.param
    views._render.clear_cache()
