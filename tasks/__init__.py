"""tasks: the experiments of Srinivasan et al. 1999, their metrics and reference values.

Each task module has ``NAME``, ``REFERENCE`` (the values it is compared with), world
generators and a ``run(...)`` returning metrics. ``list_tasks()`` names them and
``get(name)`` returns the module.
"""

from __future__ import annotations

import importlib

_MODULES = ("centring", "moving_grating", "obstacle", "speed", "odometry", "frontal")


def list_tasks() -> list[str]:
    return list(_MODULES)


def get(name: str):
    if name not in _MODULES:
        raise ValueError(f"task name must be one of {list(_MODULES)}, got {name!r}")
    return importlib.import_module(f"tasks.{name}")
