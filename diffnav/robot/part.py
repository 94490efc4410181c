"""The robot part protocol: a static configuration with traced parameters and a state.

A part is a frozen dataclass (its fields are static: sizes, structural choices; hashable,
part of the compiled program) decorated with ``@part``. Its traced, tunable numbers are a
``Params`` dataclass (``diffnav.robot.params.param`` fields, each with its range). Each
step the robot calls the parts in order on a *bus*, a dict of named values: a part reads
what earlier parts (or the body) wrote and writes its outputs::

    state, outputs = part.step(params, state, bus)

``reads`` and ``writes`` name the bus entries (checked when the robot is composed);
``signals`` are the outputs recorded per step by default; ``random`` parts get a fresh
PRNG key in ``bus["key"]``. The bus always holds ``scene``, ``t`` (s), ``dt`` (s) and the
body's ``pose`` (x, y, yaw), ``speed`` (m/s) and ``turn`` (rad/s, CCW positive).
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import jax

from .params import params_dataclass

__all__ = ["NoParams", "Part", "part"]


@params_dataclass
class NoParams:
    """A part without tunable parameters."""


def part(cls):
    """Make ``cls`` (a ``Part`` subclass) a frozen dataclass and a static pytree (no leaves:
    it can be passed to ``jax.jit``-ed functions as an ordinary argument)."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    jax.tree_util.register_static(cls)
    return cls


class Part:
    """Base class of robot parts (see the module docstring)."""

    name: ClassVar[str] = "part"
    Params: ClassVar[type] = NoParams
    reads: ClassVar[tuple[str, ...]] = ()
    writes: ClassVar[tuple[str, ...]] = ()
    signals: ClassVar[tuple[str, ...] | None] = None  # None: every output

    def default_params(self):
        """This part's default parameters (a ``Params`` instance)."""
        return self.Params()

    @property
    def random(self) -> bool:
        """Whether the part draws noise (and gets ``bus["key"]``): a part with a ``noise``
        field does when it is set."""
        return bool(getattr(self, "noise", False))

    def recorded(self) -> tuple[str, ...]:
        return self.writes if self.signals is None else self.signals

    def init(self, params, bus: dict) -> tuple[Any, dict]:
        """The part's initial state and outputs at the start pose (default: none)."""
        return (), {}

    def step(self, params, state, bus: dict) -> tuple[Any, dict]:
        """One control step: the new state and this step's outputs (names in ``writes``)."""
        raise NotImplementedError
