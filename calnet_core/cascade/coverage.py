"""Where a module holds: a task's parameters against the ranges its modules were trained over.

Every module file says which ranged parameters (``TrainRange``) its training drew and over what
range (``ModuleMeta.train_ranges``); any other ranged parameter was trained at its value in
``attribute_params`` (a file from before ranges: every one). A task instance whose parameter, or
whose range of it, does not lie inside its module's is outside what the module was trained for:
``assemble`` and ``evaluate`` warn with one line each (``OutsideRangeWarning``), or refuse with
``strict=True``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

from calnet_core.api.attribute import TrainRange
from calnet_core.cascade.chain import Cascade
from calnet_core.tasks.compose import ComposedTask
from calnet_core.tasks.ranges import declared
from calnet_core.util.errors import IncompatibleError

TOLERANCE = 1e-9


class OutsideRangeWarning(UserWarning):
    """A task parameter lies outside the range a module of the cascade was trained for."""


@dataclass(frozen=True)
class Span:
    """A parameter's values as an absolute interval, and as a fraction of another's when it is one."""

    low: float
    high: float
    fraction: tuple[float, float] | None = None
    of: str | None = None

    def within(self, other: Span) -> bool:
        inside = other.low - TOLERANCE <= self.low and self.high <= other.high + TOLERANCE
        if other.fraction is not None and self.fraction is not None:
            inside = inside and other.fraction[0] - TOLERANCE <= self.fraction[0] and self.fraction[1] <= other.fraction[1] + TOLERANCE
        return inside

    def text(self) -> str:
        span = _interval(self.low, self.high)
        return f"{span} ({_interval(*self.fraction)} of {self.of})" if self.fraction is not None else span


def _interval(low: float, high: float) -> str:
    return f"{low:.3g}" if abs(high - low) <= TOLERANCE else f"{low:.3g}-{high:.3g}"


def spans(ranges: dict[str, TrainRange], points: dict[str, Any], own: dict[str, TrainRange]) -> dict[str, Span]:
    """The span of each declared parameter ``own``: its range in ``ranges``, else its value in ``points``."""
    out: dict[str, Span] = {}
    for name in sorted(own, key=lambda n: own[n].of is not None):  # a fraction after what it is of
        of = own[name].of
        base = out.get(of) if of else None
        if base is None and of in points:
            base = Span(float(points[of]), float(points[of]))
        r = ranges.get(name)
        if r is None:
            if name not in points:
                continue
            v = float(points[name])
            out[name] = Span(v, v, (v / base.high, v / base.low), of) if base is not None and base.low > 0 else Span(v, v)
        elif r.of is None:
            out[name] = Span(r.low, r.high)
        elif base is not None:
            out[name] = Span(r.low * base.low, r.high * base.high, (r.low, r.high), of)
    return out


def outside(cascade: Cascade, composed: ComposedTask) -> list[str]:
    """One line for each parameter of a task instance outside the range of the module bound to it."""
    instances = {a.instance: a for a in composed.attributes}
    lines = []
    for b in cascade.bindings:
        meta = cascade.modules[b.module].meta
        attribute = instances.get(b.instance)
        if attribute is None:
            continue
        own = declared(type(attribute.params))
        recorded = {n: TrainRange(r.low, r.high, r.of) for n, r in (meta.train_ranges or {}).items()}
        trained = spans(recorded, meta.attribute_params, own)
        wanted = spans(attribute.ranges, attribute.params.model_dump(), own)
        for name in own:
            if name not in trained or name not in wanted or wanted[name].within(trained[name]):
                continue
            lines.append(
                f"instance {b.instance!r} has {name} {wanted[name].text()}, outside the {trained[name].text()} "
                f"its {meta.attribute} module was trained for"
            )
    return lines


def check(cascade: Cascade, composed: ComposedTask, strict: bool = False) -> list[str]:
    """Warn (``OutsideRangeWarning``) for each line of ``outside``, or with ``strict`` refuse the task."""
    lines = outside(cascade, composed)
    if lines and strict:
        more = f" (and {len(lines) - 1} more)" if len(lines) > 1 else ""
        raise IncompatibleError(f"{lines[0]}{more}; expected every parameter inside its module's training range (strict)")
    for line in lines:
        warnings.warn(line, OutsideRangeWarning, stacklevel=3)
    return lines
