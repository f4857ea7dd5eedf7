"""Typed errors. Each message is one line: what was expected, what was found, what to do."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class CalnetError(Exception):
    """Base of every error calnet raises on purpose; the CLI prints it as one line."""


class PluginError(CalnetError):
    """A plugin could not be loaded, or registered something invalid."""


class DuplicateNameError(PluginError):
    """Two plugins registered a robot or an attribute under the same name."""


class UnknownNameError(CalnetError):
    """A robot or attribute name that no plugin provides."""

    def __init__(self, kind: str, name: str, known: Iterable[str], note: str = ""):
        known = sorted(known)
        close = difflib.get_close_matches(name, known, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        super().__init__(f"unknown {kind} {name!r}; expected one of: {', '.join(known) or '(none)'}.{hint}{note}")
        self.kind, self.name, self.known, self.suggestion = kind, name, known, close[:1]


class IncompatibleError(CalnetError):
    """An attribute that does not fit the robot or control mode it is composed with."""


class InvalidParamsError(CalnetError):
    """Parameters that do not validate against a robot's or attribute's pydantic model."""


class TaskFileError(CalnetError):
    """A task file that cannot be read or parsed."""


def one_line_validation(where: str, exc: Exception) -> str:
    """Condense a pydantic ValidationError into one line naming each bad field."""
    errors = getattr(exc, "errors", None)
    if errors is None:
        return f"{where}: {exc}"
    parts = []
    for err in errors():
        loc = ".".join(str(p) for p in err.get("loc", ()))
        msg = str(err.get("msg", "")).removeprefix("Value error, ")
        said = " found " in f" {msg}"  # a validator of ours that already names what it found
        found = "" if said else f" (found {err.get('input')!r})"
        parts.append(f"{loc}: {msg}{found}" if loc else f"{msg}{found}")
    return f"{where}: " + "; ".join(parts)


class ModuleFileError(CalnetError):
    """A module or cascade file that is missing, not safetensors, truncated or not calnet's."""


class ActionError(CalnetError, ValueError):
    """An action of the wrong shape, or holding NaN, infinity or something that is not a number."""


class ConfigError(CalnetError):
    """A training configuration that does not validate, or an override that names no field."""
