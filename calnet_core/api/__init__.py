"""The plugin API: everything a robot or attribute plugin needs, and nothing else.

A plugin imports from here only::

    from calnet_core.api import Attribute, AttributeParams, AttributeStep, StateField, hookimpl

and states the version it is written for (``CALNET_PLUGIN_API = "1.0"``). The engine behind
these names (composition, the batched environment, learning) is not part of the API.
"""

from calnet_core.api.attribute import Attribute, AttributeParams, AttributeStep, TrainRange
from calnet_core.api.hookspecs import PLUGIN_API, hookimpl
from calnet_core.api.roadmap import JointSpaceRoadmap
from calnet_core.api.robot import ControlMode, InitMode, Robot, RobotParams, StateField
from calnet_core.api.sim import Sim
from calnet_core.util.checks import Coordinate, Position
from calnet_core.util.errors import CalnetError, IncompatibleError, InvalidParamsError, PluginError

__all__ = [
    "PLUGIN_API",
    "Attribute",
    "AttributeParams",
    "AttributeStep",
    "CalnetError",
    "ControlMode",
    "Coordinate",
    "IncompatibleError",
    "InitMode",
    "InvalidParamsError",
    "JointSpaceRoadmap",
    "PluginError",
    "Position",
    "Robot",
    "RobotParams",
    "Sim",
    "StateField",
    "TrainRange",
    "hookimpl",
]
