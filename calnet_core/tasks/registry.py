"""Plugin loading and the registry of robots and attributes.

The plugin manager is built by :func:`get_registry` on first use, never at import time. Entry
points in the group ``calnet`` are loaded one by one in our own loop so that a plugin that fails
to import, or whose hook raises or registers something invalid, is recorded as broken and the
others still load. Setting ``CALNET_DISABLE_PLUGIN_AUTOLOAD=1`` loads only the plugins that the
``calnet`` distribution itself declares.
"""

from __future__ import annotations

import importlib.metadata as md
import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import pluggy
from pydantic import ValidationError

from calnet_core.api import hookspecs
from calnet_core.api.attribute import Attribute, AttributeParams
from calnet_core.api.robot import Robot, RobotParams
from calnet_core.util.errors import DuplicateNameError, PluginError, UnknownNameError, one_line_validation

ENTRY_POINT_GROUP = "calnet"
DISABLE_AUTOLOAD_ENV = "CALNET_DISABLE_PLUGIN_AUTOLOAD"
CORE_DISTRIBUTION = "calnet"


@dataclass(frozen=True)
class Provider:
    """Who provides a robot or attribute: the plugin (entry point) and its distribution."""

    plugin: str
    distribution: str
    version: str


@dataclass(frozen=True)
class Entry:
    kind: str  # "robot" or "attribute"
    name: str
    cls: type
    provider: Provider


@dataclass(frozen=True)
class BrokenPlugin:
    plugin: str
    distribution: str
    error: str


@dataclass
class Registry:
    """Every robot and attribute known to this process, and every plugin that failed."""

    robots: dict[str, Entry] = field(default_factory=dict)
    attributes: dict[str, Entry] = field(default_factory=dict)
    broken: list[BrokenPlugin] = field(default_factory=list)
    plugin_manager: pluggy.PluginManager | None = None

    def robot(self, name: str) -> type[Robot]:
        if name not in self.robots:
            raise UnknownNameError("robot", name, self.robots, self._broken_note())
        return self.robots[name].cls

    def attribute(self, name: str) -> type[Attribute]:
        if name not in self.attributes:
            raise UnknownNameError("attribute", name, self.attributes, self._broken_note())
        return self.attributes[name].cls

    def _broken_note(self) -> str:
        """Plugins that failed to load: the name asked for may be one of theirs."""
        if not self.broken:
            return ""
        listed = "; ".join(f"{b.plugin} ({b.distribution}): {b.error}" for b in self.broken[:3])
        more = f" and {len(self.broken) - 3} more" if len(self.broken) > 3 else ""
        return f" Plugins that failed to load (calnet plugins lists them): {listed}{more}."

    def provider_of(self, cls: type) -> Provider | None:
        """Who registered ``cls`` (a robot or attribute class), if the registry has it."""
        for entry in self.entries():
            if entry.cls is cls:
                return entry.provider
        return None

    def entries(self) -> list[Entry]:
        return [*self.robots.values(), *self.attributes.values()]

    # --- registering -----------------------------------------------------------------------
    def _add(self, kind: str, cls: Any, provider: Provider) -> None:
        base, params_base, table = {
            "robot": (Robot, RobotParams, self.robots),
            "attribute": (Attribute, AttributeParams, self.attributes),
        }[kind]
        if not (isinstance(cls, type) and issubclass(cls, base)):
            raise PluginError(
                f"plugin {provider.plugin!r} registered {cls!r} as a {kind}; expected a subclass of calnet_core.{base.__name__}"
            )
        name = getattr(cls, "name", None)
        if not isinstance(name, str) or not name.isidentifier():
            raise PluginError(f"plugin {provider.plugin!r}: {kind} {cls.__name__} needs a `name` that is an identifier, found {name!r}")
        params = getattr(cls, "Params", None)
        if not (isinstance(params, type) and issubclass(params, params_base)):
            raise PluginError(
                f"plugin {provider.plugin!r}: {kind} {name!r} needs `Params`, a subclass of {params_base.__name__}, found {params!r}"
            )
        try:
            params()
        except ValidationError as exc:  # a Params model without defaults cannot make a default task
            missing = [".".join(map(str, e["loc"])) for e in exc.errors() if e["type"] == "missing"]
            if missing:
                raise PluginError(
                    f"plugin {provider.plugin!r} ({provider.distribution}): {kind} {name!r}: every field "
                    f"of Params needs a default, found none for {', '.join(missing)}"
                ) from exc
            raise PluginError(
                one_line_validation(
                    f"plugin {provider.plugin!r} ({provider.distribution}): {kind} {name!r}: a default of Params breaks its own constraint",
                    exc,
                )
            ) from exc
        except Exception as exc:
            raise PluginError(
                f"plugin {provider.plugin!r} ({provider.distribution}): {kind} {name!r}: Params() failed ({_describe(exc)})"
            ) from exc
        if name in table:
            other = table[name].provider
            raise DuplicateNameError(
                f"{kind} {name!r} is registered twice: by plugin {other.plugin!r} "
                f"({other.distribution} {other.version}) and by plugin {provider.plugin!r} "
                f"({provider.distribution} {provider.version}); uninstall one of them"
            )
        table[name] = Entry(kind, name, cls, provider)

    def register_plugin(self, plugin: object, provider: Provider) -> None:
        """Register one plugin object and run its hooks; on failure nothing of it is kept."""
        pm = self.plugin_manager
        assert pm is not None
        staged: list[tuple[str, Any]] = []

        def collect(kind: str) -> Callable[[Any], None]:
            return lambda cls: staged.append((kind, cls))

        check_api(plugin, provider)
        pm.register(plugin, name=provider.plugin)
        try:
            pm.check_pending()  # a hook name this plugin misspelled fails this plugin alone
            impls = {impl.plugin_name for impl in pm.hook.calnet_register_robots.get_hookimpls()}
            if provider.plugin in impls:
                _call_one(pm, "calnet_register_robots", provider.plugin, collect("robot"))
            impls = {impl.plugin_name for impl in pm.hook.calnet_register_attributes.get_hookimpls()}
            if provider.plugin in impls:
                _call_one(pm, "calnet_register_attributes", provider.plugin, collect("attribute"))
            before = (dict(self.robots), dict(self.attributes))
            try:
                for kind, cls in staged:
                    self._add(kind, cls, provider)
                    _warn_changed_semantics(plugin, kind, cls, provider)
            except Exception:
                self.robots, self.attributes = before
                raise
        except Exception:
            pm.unregister(name=provider.plugin)
            raise


def check_api(plugin: object, provider: Provider) -> None:
    """Refuse a plugin written for another major version of the plugin API; warn for a newer minor."""
    declared = getattr(plugin, "CALNET_PLUGIN_API", None)
    if declared is None:
        return
    ours = tuple(int(p) for p in hookspecs.PLUGIN_API.split("."))
    try:
        theirs = tuple(int(p) for p in str(declared).split("."))[:2]
        major, minor = theirs[0], (theirs[1] if len(theirs) > 1 else 0)
    except (ValueError, IndexError):
        raise PluginError(
            f"plugin {provider.plugin!r} ({provider.distribution}): CALNET_PLUGIN_API must be a version like '1.0', found {declared!r}"
        ) from None
    if major != ours[0]:
        raise PluginError(
            f"plugin {provider.plugin!r} ({provider.distribution} {provider.version}) was written for calnet "
            f"plugin API {major}.x; this calnet implements {hookspecs.PLUGIN_API}: install a version of "
            f"{provider.distribution} for API {ours[0]}.x, or a calnet that implements {major}.x"
        )
    if minor > ours[1]:
        warnings.warn(
            f"plugin {provider.plugin!r} ({provider.distribution}) was written for calnet plugin API "
            f"{major}.{minor}, newer than this calnet's {hookspecs.PLUGIN_API}; what it uses of the newer "
            "API may be missing",
            PluginAPIWarning,
            stacklevel=2,
        )


def _warn_changed_semantics(plugin: object, kind: str, cls: type, provider: Provider) -> None:
    """A plugin that states no API version and relies on what changed in 1.0 loads, with a warning."""
    if getattr(plugin, "CALNET_PLUGIN_API", None) is not None or kind != "attribute":
        return
    if cls.before_step is not Attribute.before_step and cls.initialize_episode is Attribute.initialize_episode:
        warnings.warn(
            f"plugin {provider.plugin!r} ({provider.distribution}): attribute {cls.name!r} overrides "
            "before_step but not initialize_episode; since plugin API 1.0 before_step is no longer called "
            "at reset, so set what holds at t = 0 in initialize_episode, then state CALNET_PLUGIN_API = "
            "'1.0' to silence this",
            PluginAPIWarning,
            stacklevel=2,
        )


class PluginAPIWarning(UserWarning):
    """A plugin written for a newer minor version of the plugin API, or using a deprecated part."""


def _call_one(pm: pluggy.PluginManager, hook: str, plugin_name: str, register: Callable) -> None:
    """Call one plugin's implementation of a hook, so that its failure is its own."""
    subset = pm.subset_hook_caller(hook, remove_plugins=[p for name, p in pm.list_name_plugin() if name != plugin_name])
    result = subset(register=register)
    if any(r is not None for r in result):
        raise PluginError(f"plugin {plugin_name!r}: hook {hook} must return None and register through the callback; it returned {result!r}")


def new_plugin_manager() -> pluggy.PluginManager:
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    return pm


def load_registry(extra_plugins: list[tuple[str, object]] | None = None, autoload: bool | None = None) -> Registry:
    """Build a fresh registry from the entry points (and ``extra_plugins``, for tests)."""
    if autoload is None:
        autoload = os.environ.get(DISABLE_AUTOLOAD_ENV, "") in ("", "0")
    registry = Registry(plugin_manager=new_plugin_manager())
    for ep in sorted(md.entry_points(group=ENTRY_POINT_GROUP), key=_builtin_first):
        dist = ep.dist.name if ep.dist is not None else "(unknown)"
        version = ep.dist.version if ep.dist is not None else "?"
        if not autoload and _canonical(dist) != CORE_DISTRIBUTION:
            continue
        if registry.plugin_manager.has_plugin(ep.name):
            registry.broken.append(BrokenPlugin(ep.name, dist, f"another plugin is already named {ep.name!r}"))
            continue
        try:
            plugin = ep.load()
            registry.register_plugin(plugin, Provider(ep.name, dist, version))
        except Exception as exc:  # any failure of a plugin is recorded, never fatal
            registry.broken.append(BrokenPlugin(ep.name, dist, _describe(exc)))
    for name, plugin in extra_plugins or []:
        try:
            registry.register_plugin(plugin, Provider(name, "(in process)", "-"))
        except Exception as exc:
            registry.broken.append(BrokenPlugin(name, "(in process)", _describe(exc)))
    return registry


def _builtin_first(ep: md.EntryPoint) -> tuple[int, str]:
    dist = ep.dist.name if ep.dist is not None else ""
    return (0 if _canonical(dist) == CORE_DISTRIBUTION else 1, ep.name)


def _canonical(name: str) -> str:
    return name.lower().replace("_", "-")


def _describe(exc: BaseException) -> str:
    return f"{exc.__class__.__name__}: {exc}".splitlines()[0]


_REGISTRY: Registry | None = None
_ON_LOAD: list[Callable[[Registry], None]] = []


def on_registry_load(callback: Callable[[Registry], None]) -> None:
    """Call ``callback(registry)`` when the process's registry loads (at once if it has): how a
    layer above, such as the Gymnasium adapter, learns of every installed robot."""
    _ON_LOAD.append(callback)
    if _REGISTRY is not None:
        callback(_REGISTRY)


def get_registry() -> Registry:
    """The process's registry, loaded on first call."""
    global _REGISTRY
    if _REGISTRY is None:
        _REGISTRY = load_registry()
        for callback in _ON_LOAD:
            callback(_REGISTRY)
    return _REGISTRY


def reset_registry() -> None:
    """Forget the loaded registry (tests, or after installing a plugin in-process)."""
    global _REGISTRY
    _REGISTRY = None
