"""The assembler: a cascade from a base module, compensate modules and (optionally) a task."""

from __future__ import annotations

from calnet_core.cascade import coverage, ordering
from calnet_core.cascade.chain import INSTANCE_MODES, Binding, Cascade, validate
from calnet_core.policy.module import PolicyModule
from calnet_core.tasks.compose import compose
from calnet_core.tasks.registry import Registry
from calnet_core.tasks.task import AttributeSpec, TaskSpec
from calnet_core.util.errors import IncompatibleError


def assemble(
    base: PolicyModule,
    modules: list[PolicyModule],
    task: TaskSpec | None = None,
    registry: Registry | None = None,
    order: str = "auto",
    instances: str = "shared",
    strict: bool = False,
) -> Cascade:
    """Chain ``base`` and ``modules`` into a cascade on ``task``.

    Without a task, the task is the base's training task with one instance of each module's
    attribute appended, in order (a module given twice makes two instances). With a task, each
    non-base instance takes the next module of its attribute, and the last one of an attribute is
    reused for further instances: one obstacle module serves every obstacle.

    ``order="auto"`` (the default) reorders the stages after the base by the rule of
    ``calnet_core.cascade.ordering`` (the most fragile module last, near-ties tried on the task);
    ``"given"`` keeps the order above and ``"search"`` tries every order on the task (instances of
    one module keep their task order either way); the cascade file records how.

    ``instances``: how a run of one module's instances is fed (``"shared"``: all with the action
    before the run, their corrections summed; ``"series"``: the plain chain; the module docstring).

    A task parameter outside the range its module was trained for is an ``OutsideRangeWarning``
    (``calnet_core.cascade.coverage``); with ``strict`` it is refused (IncompatibleError).
    """
    if instances not in INSTANCE_MODES:
        raise IncompatibleError(f"instances must be one of {', '.join(INSTANCE_MODES)}, found {instances!r}")
    if order not in ("given", "auto", "search"):
        raise IncompatibleError(f"order must be 'given', 'auto' or 'search', found {order!r}")
    if base.meta.kind != "base":
        raise IncompatibleError(f"the first module of a cascade must be a base module, found a {base.meta.describe()}")
    for m in modules:
        if m.meta.kind != "compensate":
            raise IncompatibleError(f"after the base, expected compensate modules, found a {m.meta.describe()}")
    if base.meta.task is None:
        raise IncompatibleError(f"{base.meta.describe()} is not a calnet task policy and cannot be assembled")
    unique: list[PolicyModule] = []
    for m in [base, *modules]:
        if not any(m is u for u in unique):
            unique.append(m)
    index = {id(m): k for k, m in enumerate(unique)}
    if task is None:
        base_task = TaskSpec.from_dict(base.meta.task, where="the base module's task")
        data = base_task.to_dict()
        data["attributes"] = [data["attributes"][0]] + [
            AttributeSpec(name=m.meta.attribute or "", params=m.meta.attribute_params).model_dump(exclude_none=True) for m in modules
        ]
        for a in data["attributes"]:
            a.pop("id", None)
        task = TaskSpec.from_dict(data, where="assembled task")
        bindings = [Binding(0, task.attributes[0].id or "")]
        bindings += [Binding(index[id(m)], a.id or "") for m, a in zip(modules, task.attributes[1:], strict=True)]
    else:
        by_attribute: dict[str, list[PolicyModule]] = {}
        for m in modules:
            by_attribute.setdefault(m.meta.attribute or "", []).append(m)
        used: dict[str, int] = {}
        bindings = [Binding(0, task.attributes[0].id or "")]
        for a in task.attributes[1:]:
            candidates = by_attribute.get(a.name)
            if not candidates:
                have = sorted(by_attribute) or ["none"]
                raise IncompatibleError(
                    f"task instance {a.id!r} is a {a.name!r}, and no module was given for it; modules given are for: {', '.join(have)}"
                )
            k = used.get(a.name, 0)
            used[a.name] = k + 1
            bindings.append(Binding(index[id(candidates[min(k, len(candidates) - 1)])], a.id or ""))
        unused = [m.meta.attribute for m in modules if not any(unique[b.module] is m for b in bindings)]
        if unused:
            raise IncompatibleError(
                f"modules for {unused} have no instance in the task (its attributes are {[a.name for a in task.attributes]})"
            )
    cascade = Cascade(task, unique, bindings, instances=instances)
    composed = compose(task, registry)
    validate(cascade, composed)
    coverage.check(cascade, composed, strict)
    if order == "given" or len(unique) <= 2:
        return cascade
    if order == "auto":
        return ordering.reordered(cascade, *ordering.auto_order(cascade, registry))
    chosen, scores = ordering.search_order(cascade, registry=registry)
    record = {
        "rule": f"search: the best clean success of each order over {ordering.SEARCH_EPISODES} episodes (seed {ordering.SEARCH_SEED})",
        "clean_success": scores,
    }
    return ordering.reordered(cascade, chosen, record)
