"""Every hook a calnet plugin can implement, with its contract.

A plugin is a module (or object) named by an entry point in the group ``calnet``. It implements
any of the hooks below with ``@calnet_core.hookimpl``. The host calls each hook once, when the
registry is first needed (never at import time), and passes a ``register`` callback; the plugin
calls it once per object it provides. Registering is the only effect a hook may have.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:
    from calnet_core.api.attribute import Attribute
    from calnet_core.api.robot import Robot

PROJECT = "calnet"
PLUGIN_API = "1.2"
"""The version of this contract (the hooks below, and the Robot and Attribute base classes). A
plugin states the version it was written for as ``CALNET_PLUGIN_API = "1.0"`` in its module;
another major version is refused at registration, a newer minor one loads with a warning, and a
plugin that states none is taken as written for 1.x."""
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def calnet_register_robots(register: Callable[[type[Robot]], None]) -> None:
    """Register robots.

    Called once per plugin when the registry loads. Call ``register(RobotClass)`` once for each
    robot the plugin provides. ``RobotClass`` must subclass :class:`calnet_core.Robot` and set
    ``name`` (unique across all plugins; a duplicate is refused). Return nothing.
    """


@hookspec
def calnet_register_attributes(register: Callable[[type[Attribute]], None]) -> None:
    """Register attributes.

    Called once per plugin when the registry loads. Call ``register(AttributeClass)`` once for
    each attribute the plugin provides. ``AttributeClass`` must subclass
    :class:`calnet_core.Attribute` and set ``name`` (unique; a duplicate is refused) and
    ``Params`` (a pydantic model with a default for every field). Return nothing.
    """
