"""Parameter ranges: which parameters of an attribute instance are drawn per episode, and the draws.

An attribute declares, with :class:`~calnet_core.api.attribute.TrainRange` field metadata, the
range of each task parameter its modules are trained over. A task's attribute instance draws from
``ranges``: ``"declared"`` (the plugin's declared ranges), a table that names some of them with a
range of its own (``{radius = [0.1, 0.2]}``; the others stay at the parameter's value), or nothing
(the default: every parameter is the value the task gives). A drawn combination the plugin's
parameter model refuses (a door open for longer than its period) is drawn again.
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, TypeAdapter, ValidationError

from calnet_core.api.attribute import Attribute, TrainRange
from calnet_core.util.errors import InvalidParamsError, one_line_validation

REDRAWS = 50  # rounds of drawing again the environments whose draw the parameter model refuses


def declared(params_cls: type[BaseModel]) -> dict[str, TrainRange]:
    """The plugin's declared training ranges (none for a parameter model that is not calnet's)."""
    train_ranges = getattr(params_cls, "train_ranges", None)
    return dict(train_ranges()) if callable(train_ranges) else {}


def resolve(params_cls: type[BaseModel], params: BaseModel, ranges: Any, where: str) -> dict[str, TrainRange]:
    """The ranges an instance draws from: ``ranges`` of its task spec, checked against the plugin."""
    own = declared(params_cls)
    if ranges == "declared":
        chosen = own
    else:
        chosen = {}
        for name, span in dict(ranges or {}).items():
            if name not in own:
                have = ", ".join(sorted(own)) or "none"
                raise InvalidParamsError(f"{where}: ranges names {name!r}, expected a parameter declared with a TrainRange ({have})")
            low, high = (float(x) for x in span)
            if not (np.isfinite(low) and np.isfinite(high) and low <= high):
                raise InvalidParamsError(f"{where}: ranges.{name} must be [low, high] with low <= high, found {list(span)}")
            chosen[name] = TrainRange(low, high, own[name].of)
    base = params.model_dump()
    for name, span in chosen.items():
        if span.of is not None and span.of not in base:
            raise InvalidParamsError(f"{where}: the range of {name!r} is a fraction of {span.of!r}, which is not a parameter")
        info = params_cls.model_fields[name]
        field = TypeAdapter(Annotated[info.annotation, *info.metadata])  # the field's own constraints, not the model's
        for end in (span.low, span.high) if span.of is None else ():
            try:
                field.validate_python(end)
            except ValidationError as exc:
                raise InvalidParamsError(one_line_validation(f"{where}: the range of {name} ({span.text()})", exc)) from exc
    return chosen


def start_values(attribute: Attribute, n: int) -> None:
    """Every ranged parameter of ``attribute`` at its task value, in each of ``n`` environments."""
    attribute.values = {name: np.full(n, float(getattr(attribute.params, name))) for name in declared(type(attribute.params))}


def draw(attribute: Attribute, rng: np.random.Generator, ids: np.ndarray) -> None:
    """Draw this episode's value of each of the instance's ranges, for the environments ``ids``."""
    ranges = attribute.ranges
    if not ranges or not len(ids):
        return
    todo = np.asarray(ids)
    plain = [name for name, span in ranges.items() if span.of is None]
    order = plain + [name for name in ranges if name not in plain]  # a fraction after what it is of
    base = attribute.params.model_dump()
    for _ in range(REDRAWS):
        for name in order:
            span = ranges[name]
            value = rng.uniform(span.low, span.high, size=len(todo))
            if span.of is not None:
                value = value * (attribute.values[span.of][todo] if span.of in attribute.values else float(base[span.of]))
            attribute.values[name][todo] = value
        refused = np.array([not _accepted(attribute, base, e) for e in todo], dtype=bool)
        todo = todo[refused]
        if not len(todo):
            return
    spans = ", ".join(f"{n} {s.text()}" for n, s in ranges.items())
    raise InvalidParamsError(
        f"attribute {attribute.instance!r}: expected ranges whose draws its parameters accept, found {REDRAWS} draws "
        f"in a row refused ({spans})"
    )


def _accepted(attribute: Attribute, base: dict[str, Any], env: int) -> bool:
    drawn = {name: float(values[env]) for name, values in attribute.values.items()}
    try:
        type(attribute.params).model_validate({**base, **drawn})
    except ValidationError:
        return False
    return True
