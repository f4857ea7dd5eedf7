"""calnet: the Cascade Attribute Learning Network."""

from calnet_core.attribute import Attribute, AttributeParams, AttributeStep
from calnet_core.checks import Coordinate, Position
from calnet_core.compose import ComposedTask, compose
from calnet_core.env import BatchEnv
from calnet_core.errors import (
    ActionError,
    CalnetError,
    DuplicateNameError,
    IncompatibleError,
    InvalidParamsError,
    PluginError,
    TaskFileError,
    UnknownNameError,
)
from calnet_core.gym_env import CalnetEnv, CalnetVectorEnv, make_env, register_envs
from calnet_core.hookspecs import PLUGIN_API, hookimpl
from calnet_core.registry import get_registry, load_registry
from calnet_core.robot import Robot, RobotParams, StateField
from calnet_core.sim import Sim
from calnet_core.task import AttributeSpec, TaskSpec, simple_task

__version__ = "0.1.0"

# The learning side imports torch; it loads on first use so that the environments alone stay light.
_LAZY = {
    "TrainConfig": "calnet_core.config", "train_base": "calnet_core.train", "train_attribute": "calnet_core.train",
    "train_gym": "calnet_core.train", "train_flat": "calnet_core.train", "finetune": "calnet_core.train",
    "PolicyModule": "calnet_core.module", "Cascade": "calnet_core.cascade", "assemble": "calnet_core.cascade",
    "load_cascade": "calnet_core.cascade", "evaluate": "calnet_core.evaluate", "record_video": "calnet_core.evaluate",
    "plot_runs": "calnet_core.plot", "run_demo": "calnet_core.demo",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'calnet_core' has no attribute {name!r}")


register_envs()

__all__ = [
                                "ActionError",
                                "Attribute",
                                "AttributeParams",
                                "AttributeSpec",
                                "AttributeStep",
                                "BatchEnv",
                                "CalnetEnv",
                                "CalnetError",
                                "CalnetVectorEnv",
                                "ComposedTask",
                                "Coordinate",
                                "DuplicateNameError",
                                "IncompatibleError",
                                "InvalidParamsError",
                                "PLUGIN_API",
                                "PluginError",
                                "Position",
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
    *_LAZY,
]
