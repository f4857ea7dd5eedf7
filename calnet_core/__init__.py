"""calnet: the Cascade Attribute Learning Network."""

from calnet_core.attribute import Attribute, AttributeParams, AttributeStep
from calnet_core.compose import ComposedTask, compose
from calnet_core.env import BatchEnv
from calnet_core.errors import (
                                CalnetError,
                                DuplicateNameError,
                                IncompatibleError,
                                InvalidParamsError,
                                PluginError,
                                TaskFileError,
                                UnknownNameError,
)
from calnet_core.gym_env import CalnetEnv, CalnetVectorEnv, make_env, register_envs
from calnet_core.hookspecs import hookimpl
from calnet_core.registry import get_registry, load_registry
from calnet_core.robot import Robot, RobotParams, StateField
from calnet_core.sim import Sim
from calnet_core.task import AttributeSpec, TaskSpec, simple_task

__version__ = "0.1.0"

register_envs()

__all__ = [
                                "Attribute",
                                "AttributeParams",
                                "AttributeSpec",
                                "AttributeStep",
                                "BatchEnv",
                                "CalnetEnv",
                                "CalnetError",
                                "CalnetVectorEnv",
                                "ComposedTask",
                                "DuplicateNameError",
                                "IncompatibleError",
                                "InvalidParamsError",
                                "PluginError",
                                "Robot",
                                "RobotParams",
                                "Sim",
                                "StateField",
                                "TaskFileError",
                                "TaskSpec",
                                "UnknownNameError",
                                "__version__",
                                "compose",
                                "get_registry",
                                "hookimpl",
                                "load_registry",
                                "make_env",
                                "simple_task",
]
