"""Plugin discovery, isolation of broken plugins, duplicates and the autoload switch."""

import importlib.metadata as md
import subprocess
import sys

import pytest

from calnet_core import Attribute, AttributeParams, hookimpl
from calnet_core.api import hookspecs
from calnet_core.tasks.registry import get_registry, load_registry
from calnet_core.util.errors import UnknownNameError

BUILTIN_ROBOTS = {"ball2d", "arm2d", "arm3d"}
BUILTIN_ATTRIBUTES = {"reaching", "obstacle", "door", "speed_limit", "force_disturbance"}


class Wind(Attribute):
    name = "wind"
    Params = AttributeParams


class GoodPlugin:
    @hookimpl
    def calnet_register_attributes(self, register):
        register(Wind)


def test_builtins_load_through_entry_points(registry):
    assert set(registry.robots) == BUILTIN_ROBOTS
    assert set(registry.attributes) >= BUILTIN_ATTRIBUTES
    for entry in registry.entries():
        if entry.name in BUILTIN_ROBOTS | BUILTIN_ATTRIBUTES:
            assert entry.provider.distribution == "calnet"
            assert entry.provider.version == md.version("calnet")
    assert registry.broken == []
    eps = {ep.name for ep in md.entry_points(group="calnet") if ep.dist.name == "calnet"}
    assert eps == BUILTIN_ROBOTS | BUILTIN_ATTRIBUTES


def test_unknown_name_suggests_nearest(registry):
    with pytest.raises(UnknownNameError, match="Did you mean 'obstacle'"):
        registry.attribute("obstacel")
    with pytest.raises(UnknownNameError, match="Did you mean 'arm3d'"):
        registry.robot("arm_3d")


def test_in_process_plugin_registers(registry):
    reg = load_registry(extra_plugins=[("wind", GoodPlugin())])
    assert reg.attribute("wind") is Wind
    assert reg.attributes["wind"].provider.plugin == "wind"


class Raises:
    @hookimpl
    def calnet_register_attributes(self, register):
        raise RuntimeError("boom")


class RegistersJunk:
    @hookimpl
    def calnet_register_robots(self, register):
        register(object)


class ReturnsInstead:
    @hookimpl
    def calnet_register_attributes(self, register):
        return [Wind]


class Misspelled:
    @hookimpl
    def calnet_register_atributes(self, register):
        register(Wind)


class NoDefaults(Attribute):
    name = "strict"

    class Params(AttributeParams):
        size: float  # no default


class RegistersNoDefaults:
    @hookimpl
    def calnet_register_attributes(self, register):
        register(NoDefaults)


@pytest.mark.parametrize(
    "plugin, message",
    [
        (Raises(), "RuntimeError: boom"),
        (RegistersJunk(), "expected a subclass of calnet_core.Robot"),
        (ReturnsInstead(), "must return None"),
        (Misspelled(), "calnet_register_atributes"),
        (RegistersNoDefaults(), "every field of Params needs a default"),
    ],
)
def test_broken_plugin_is_recorded_and_the_rest_load(plugin, message):
    reg = load_registry(extra_plugins=[("bad", plugin), ("wind", GoodPlugin())])
    assert [b.plugin for b in reg.broken] == ["bad"]
    assert message in reg.broken[0].error
    assert set(reg.robots) == BUILTIN_ROBOTS
    assert "wind" in reg.attributes


def test_duplicate_name_is_refused_naming_both():
    class Again(Attribute):
        name = "obstacle"

    class Dup:
        @hookimpl
        def calnet_register_attributes(self, register):
            register(Again)

    reg = load_registry(extra_plugins=[("copycat", Dup())])
    assert reg.attribute("obstacle") is not Again
    (broken,) = reg.broken
    assert broken.plugin == "copycat"
    assert "'obstacle' is registered twice" in broken.error
    assert "plugin 'obstacle' (calnet" in broken.error and "plugin 'copycat'" in broken.error


def test_entry_point_that_fails_to_import(monkeypatch):
    real = md.entry_points

    def fake(**kw):
        eps = list(real(**kw))
        if kw.get("group") == "calnet":
            eps.append(md.EntryPoint("ghost", "calnet_no_such_module", "calnet"))
        return eps

    monkeypatch.setattr(md, "entry_points", fake)
    reg = load_registry()
    assert [b.plugin for b in reg.broken] == ["ghost"]
    assert "ModuleNotFoundError" in reg.broken[0].error
    assert set(reg.attributes) >= BUILTIN_ATTRIBUTES
    reg = load_registry(autoload=False)  # third-party entry points are not even imported
    assert reg.broken == []


def test_autoload_env_var_keeps_builtins(monkeypatch):
    monkeypatch.setenv("CALNET_DISABLE_PLUGIN_AUTOLOAD", "1")
    reg = load_registry()
    assert set(reg.robots) == BUILTIN_ROBOTS
    assert all(e.provider.distribution == "calnet" for e in reg.entries())


def test_no_plugin_manager_at_import_time():
    code = (
        "import calnet_core, calnet_core.tasks.registry as r, gymnasium as gym; "
        "assert r._REGISTRY is None; assert 'calnet/Ball2D-Reaching-v0' in gym.registry; "
        "import sys; assert 'calnet_plugins.obstacle' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_every_hook_is_documented_and_tested():
    from pathlib import Path

    hooks = [n for n in dir(hookspecs) if n.startswith("calnet_")]
    assert hooks == ["calnet_register_attributes", "calnet_register_robots"]
    guide = (Path(__file__).parents[1] / "docs" / "plugins.md").read_text()
    registry = get_registry()
    for hook in hooks:
        assert hook in guide, f"{hook} is not documented in docs/plugins.md"
        implementers = {impl.plugin_name for impl in getattr(registry.plugin_manager.hook, hook).get_hookimpls()}
        assert implementers, f"no installed plugin implements {hook}"


def test_the_module_paths_of_plugin_api_1_0_still_import():
    """Plugins written for API 1.0 imported calnet_core.sim, .checks, .hookspecs and the like;
    they are the same objects as calnet_core.api's."""
    import calnet_core.robot
    from calnet_core import api, hookspecs
    from calnet_core.attribute import Attribute as OldAttribute
    from calnet_core.checks import Position as OldPosition
    from calnet_core.errors import IncompatibleError as OldIncompatible
    from calnet_core.sim import Sim as OldSim

    assert (OldAttribute, OldPosition, OldIncompatible, OldSim) == (api.Attribute, api.Position, api.IncompatibleError, api.Sim)
    assert calnet_core.robot.Robot is api.Robot and hookspecs.hookimpl is api.hookimpl
