"""calnet: the Cascade Attribute Learning Network."""

import sys

from calnet_core.adapters.gym_env import CalnetEnv, CalnetVectorEnv, make_env, register_envs
from calnet_core.api import attribute as _attribute
from calnet_core.api import hookspecs as _hookspecs
from calnet_core.api import roadmap as _roadmap
from calnet_core.api import robot as _robot
from calnet_core.api import sim as _sim
from calnet_core.api.attribute import Attribute, AttributeParams, AttributeStep
from calnet_core.api.hookspecs import PLUGIN_API, hookimpl
from calnet_core.api.robot import Robot, RobotParams, StateField
from calnet_core.api.sim import Sim
from calnet_core.tasks.compose import ComposedTask, compose
from calnet_core.tasks.env import BatchEnv
from calnet_core.tasks.registry import get_registry, load_registry
from calnet_core.tasks.task import AttributeSpec, TaskSpec, simple_task
from calnet_core.util import checks as _checks
from calnet_core.util import errors as _errors
from calnet_core.util.checks import Coordinate, Position
from calnet_core.util.errors import (
    ActionError,
    CalnetError,
    DuplicateNameError,
    IncompatibleError,
    InvalidParamsError,
    PluginError,
    TaskFileError,
    UnknownNameError,
)

__version__ = "0.1.0"

# The learning side imports torch; it loads on first use so that the environments alone stay light.
_LAZY = {
    "TrainConfig": "calnet_core.learn.config",
    "train_base": "calnet_core.learn.train",
    "train_attribute": "calnet_core.learn.train",
    "train_gym": "calnet_core.learn.train",
    "train_flat": "calnet_core.learn.train",
    "finetune": "calnet_core.learn.train",
    "PolicyModule": "calnet_core.policy.module",
    "Cascade": "calnet_core.cascade.chain",
    "assemble": "calnet_core.cascade.assemble",
    "load_cascade": "calnet_core.cascade.chain",
    "evaluate": "calnet_core.cascade.evaluate",
    "record_video": "calnet_core.cascade.evaluate",
    "plot_runs": "calnet_core.apps.plot",
    "run_demo": "calnet_core.apps.demo",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'calnet_core' has no attribute {name!r}")


register_envs()

# Plugin API 1.0 documented these modules at calnet_core's top level (``from calnet_core.sim import
# Sim``); they moved into ``calnet_core.api`` and ``calnet_core.util``, and the old paths still import.
_MOVED = {
    "attribute": _attribute,
    "robot": _robot,
    "sim": _sim,
    "hookspecs": _hookspecs,
    "roadmap": _roadmap,
    "checks": _checks,
    "errors": _errors,
}
for _name, _module in _MOVED.items():
    sys.modules.setdefault(f"{__name__}.{_name}", _module)
    globals().setdefault(_name, _module)
del _name, _module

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
