"""tasks: the experiments of Srinivasan et al. 1999 as ``Task`` objects (``tasks.base``).

``list_tasks()`` names them; ``get(name)`` returns the task (an instance with the
experiment's defaults); ``get(name).run(quick=True)`` runs it and checks its metrics
against the paper's reference values.
"""

from __future__ import annotations

from .base import Check, Ref, Result, Task, Worlds
from .bee_tunnel import BeeTunnel
from .centring import Centring
from .clutter import Clutter
from .cruise import Cruise
from .egomotion import EgomotionSteps
from .frontal import Frontal
from .locust import Locust
from .moving_grating import MovingGrating
from .obstacle import Obstacle
from .odometry import Odometry
from .path_integration import PathIntegration
from .peering import Peering
from .speed import Speed
from .surface import Surface

_TASKS = {t.name: t for t in (Centring, MovingGrating, Obstacle, Speed, Cruise, Frontal, Clutter, Odometry, BeeTunnel, Peering, Locust, Surface,
                              EgomotionSteps, PathIntegration)}


def list_tasks() -> list[str]:
    """The tasks' names, in the paper's order."""
    return list(_TASKS)


def get(name: str, **options) -> Task:
    """The task ``name`` (options: its constructor's keywords, e.g. ``widths=(0.4, 0.8)``,
    and ``dynamics``: ``"kinematic"`` (default) or ``"mjx"``, the robot's body simulated by
    MuJoCo MJX, ``diffnav.robot.mjx_body.MJXDrive``)."""
    if name not in _TASKS:
        raise ValueError(f"task name must be one of {list(_TASKS)}, got {name!r}")
    dynamics = options.pop("dynamics", "kinematic")
    task = _TASKS[name](**options)
    if dynamics not in ("kinematic", "mjx"):
        raise ValueError(f"dynamics must be 'kinematic' or 'mjx', got {dynamics!r}")
    if dynamics == "mjx" and not task.closed_loop:
        raise ValueError(f"dynamics='mjx': {name} is an open-loop experiment (no body moves)")
    task.dynamics = dynamics
    return task


__all__ = ["Check", "Ref", "Result", "Task", "Worlds", "get", "list_tasks"]
