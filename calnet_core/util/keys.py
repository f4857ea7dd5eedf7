"""Flat key namespaces: how a file's tensors and arrays are grouped (``modules.0.``, ``physics.``)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TypeVar

V = TypeVar("V")


def under(items: Mapping[str, V], scope: str) -> dict[str, V]:
    """The items whose keys start with ``scope`` (such as ``"physics."``), by the rest of their keys."""
    return {k[len(scope) :]: v for k, v in items.items() if k.startswith(scope)}
