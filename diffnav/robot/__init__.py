"""The composable robot: parts (sensors, estimators, controllers, dynamics) with their
own parameters, composed into a ``Robot`` whose closed loop ``rollout`` runs.

A new sensor, estimator or controller is a new ``Part`` subclass (see ``part.py``), not
an edit of the loop.
"""

from . import clutter, controllers, dynamics, estimators, params, sensors
from .controllers import Centring, ConstantTurn, CruiseSpeed, FrontalStop, SpeedControl, WeavingTurn
from .dynamics import Body, Kinematic, check_clearance, clearance
from .env import Robot, State, corridor_robot, rollout
from .estimators import Egomotion, FrontalRange, LateralSpeeds, Odometer
from .params import Bundle, Range, param, params_dataclass
from .part import NoParams, Part, part
from .sensors import ParaxialSensor, PinholeSensor, RingPairSensor, RingSensor

__all__ = [
    "WeavingTurn", "Body", "Bundle", "Centring", "clutter", "ConstantTurn", "CruiseSpeed", "Egomotion", "FrontalRange", "FrontalStop", "Kinematic",
    "LateralSpeeds", "NoParams", "Odometer", "ParaxialSensor", "Part", "PinholeSensor", "Range", "RingPairSensor",
    "RingSensor", "Robot", "SpeedControl", "State", "check_clearance", "clearance", "controllers", "corridor_robot",
    "dynamics", "estimators", "params", "param", "params_dataclass", "part", "rollout", "sensors",
]
