"""The cascade: modules chained in series on the attribute instances of a task.

a_0 = pi_0(s_0);  a_i = clip(a_{i-1} + w_i * pi_i(s_i, a_{i-1}), -1, 1)

Each stage's output is a valid action, the one the robot would get if the later modules were
absent. One module may be bound to several instances: an obstacle module bound to ``obstacle_0``
and ``obstacle_1`` avoids two obstacles, a task it never saw in training.

Instances of one module next to each other in the chain (a *run*, bindings i..j) act, by default,
on one input, the action before the run, and their corrections are summed, each as it would act
alone (``instances = "shared"``):

d_k = clip(a_{i-1} + w * pi(s_k, a_{i-1}), -1, 1) - a_{i-1};  a_j = clip(a_{i-1} + sum_{k=i..j} d_k, -1, 1)

A module's output moves with the a_{i-1} it is fed (it scales the action it gets down by about a
quarter where it acts, docs/results.md), so in series each later instance also shrinks the earlier
instances' corrections, and the first-bound obstacle collides most; with a shared input no
instance comes before another, and their order does not matter. ``instances = "series"`` is the
plain chain; a cascade file records which, and files written before the choice existed read as
``"series"``, the way they were made.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from calnet_core.policy.module import FORMAT_VERSION, PolicyModule, now, parse_meta, read_file, versions, write_file
from calnet_core.tasks.compose import ComposedTask, compose
from calnet_core.tasks.registry import Registry
from calnet_core.tasks.spaces import flat_obs
from calnet_core.tasks.task import TaskSpec
from calnet_core.util.errors import IncompatibleError, ModuleFileError
from calnet_core.util.keys import under

INSTANCE_MODES = ("shared", "series")  # how a run of one module's instances is fed (the module docstring)


@dataclass(frozen=True)
class Binding:
    module: int  # index into Cascade.modules
    instance: str  # attribute instance id of the task


def presence_mask(present: Mapping[str, np.ndarray] | None, instance: str) -> torch.Tensor | float:
    """(n, 1): 1 where ``instance`` is in the episode, 0 where it is not (``BatchEnv.presence()``); 1.0
    when nothing says it can be absent. A module's output times this is what the cascade adds."""
    if present is None or instance not in present:
        return 1.0
    return torch.as_tensor(present[instance], dtype=torch.float32)[:, None]


class Cascade:
    """Modules bound to the instances of a task; ``cascade(obs)`` gives the action."""

    def __init__(
        self,
        task: TaskSpec,
        modules: list[PolicyModule],
        bindings: list[Binding],
        order: dict[str, Any] | None = None,
        instances: str = "shared",
    ):
        if instances not in INSTANCE_MODES:
            raise IncompatibleError(f"instances must be one of {', '.join(INSTANCE_MODES)}, found {instances!r}")
        self.task = task
        self.modules = modules
        self.bindings = bindings
        self.order = order or {"rule": "given"}  # how the bindings were ordered (calnet_core.cascade.ordering)
        self.instances = instances  # how a run of one module's instances is fed
        for m in modules:
            m.eval()
            m.requires_grad_(False)

    @classmethod
    def of_base(cls, module: PolicyModule) -> Cascade:
        """A base module alone, on the task it was trained on."""
        if module.meta.task is None:
            raise ModuleFileError(f"{module.meta.describe()} is a plain Gymnasium policy, not a calnet cascade")
        task = TaskSpec.from_dict(module.meta.task, where="the module's task")
        return cls(task, [module], [Binding(0, module.meta.instance)])

    @property
    def action_size(self) -> int:
        return self.modules[0].meta.action_size

    def __call__(
        self,
        obs: dict[str, np.ndarray],
        deterministic: bool = True,
        generator: torch.Generator | None = None,
        present: Mapping[str, np.ndarray] | None = None,
    ) -> np.ndarray:
        return self.act(obs, deterministic, generator, present=present).numpy()

    def act(
        self,
        obs: dict[str, np.ndarray],
        deterministic: bool = True,
        generator: torch.Generator | None = None,
        upto: int | None = None,
        present: Mapping[str, np.ndarray] | None = None,
    ) -> torch.Tensor:
        """Action of the first ``upto`` bindings (all by default), clipped to [-1, 1]. ``present``
        (``BatchEnv.presence()``) says where an instance is not in the episode: there its module
        adds nothing."""
        action: torch.Tensor | None = None
        run_input: torch.Tensor | None = None  # the action before the current run of one module
        total: torch.Tensor | None = None  # the run's summed deltas, from its second instance on
        for k, b in enumerate(self.bindings[:upto]):
            module = self.modules[b.module]
            if action is None:
                action = module.act(torch.as_tensor(obs[b.instance]), None, deterministic, generator).clamp(-1.0, 1.0)
                continue
            first = self.instances == "series" or k == 1 or b.module != self.bindings[k - 1].module
            if first:
                run_input, total = action, None
            assert run_input is not None
            out = module.act(torch.as_tensor(obs[b.instance]), run_input, deterministic, generator)
            alone = (run_input + module.meta.weight * out * presence_mask(present, b.instance)).clamp(-1.0, 1.0)
            if first:  # the plain chain's step, to the bit
                action = alone
                continue
            # each instance's correction as it would act alone (clipped into the box), summed
            total = (action - run_input if total is None else total) + (alone - run_input)
            action = (run_input + total).clamp(-1.0, 1.0)
        assert action is not None
        return action

    def describe(self) -> list[str]:
        lines = [f"{b.instance}: {self.modules[b.module].meta.describe()}" for b in self.bindings]
        runs: list[list[str]] = []  # instances of one module side by side after the base
        for k, b in enumerate(self.bindings[1:], 1):
            if k > 1 and b.module == self.bindings[k - 1].module:
                runs[-1].append(b.instance)
            else:
                runs.append([b.instance])
        runs = [r for r in runs if len(r) > 1]
        if runs:
            how = "fed the same input, their corrections summed" if self.instances == "shared" else "in series, each fed the one before"
            lines.append(f"instances of one module ({'; '.join(', '.join(r) for r in runs)}): {how} (instances = {self.instances!r})")
        return lines

    # --- files -----------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        tensors: dict[str, torch.Tensor] = {}
        for k, module in enumerate(self.modules):
            module.sync_meta()
            tensors.update({f"modules.{k}.{name}": t for name, t in module.tensors().items()})
        meta = {
            "format": "calnet.cascade",
            "format_version": FORMAT_VERSION,
            "task": self.task.to_dict(),
            "modules": [m.meta.model_dump(mode="json") for m in self.modules],
            "bindings": [{"module": b.module, "instance": b.instance} for b in self.bindings],
            "order": self.order,
            "instances": self.instances,
            "versions": versions(),
            "created": now(),
        }
        return write_file(path, tensors, meta)


class FlatPolicy:
    """A monolithic PPO policy (the paper's baseline): one network on every instance's state,
    concatenated in task order. It evaluates like a cascade but cannot be assembled."""

    def __init__(self, module: PolicyModule):
        self.module = module
        self.task = TaskSpec.from_dict(module.meta.task or {}, where="the baseline's task")
        self.ids = [a.id or "" for a in self.task.attributes]
        module.eval()
        module.requires_grad_(False)

    def __call__(
        self,
        obs: dict[str, np.ndarray],
        deterministic: bool = True,
        generator: torch.Generator | None = None,
        present: Mapping[str, np.ndarray] | None = None,
    ) -> np.ndarray:
        """``present`` is ignored: one network sees every instance's state."""
        flat = torch.as_tensor(flat_obs(obs, self.ids))
        return self.module.act(flat, None, deterministic, generator).clamp(-1.0, 1.0).numpy()

    def describe(self) -> list[str]:
        return [f"all instances ({', '.join(self.ids)}): monolithic PPO policy (baseline)"]


def check_flat(policy: FlatPolicy, composed: ComposedTask) -> None:
    want = [(f"{a.instance}.{f.name}", f.size) for a in composed.attributes for f in composed.robot.state_fields() + a.state_fields()]
    if _fields(policy.module.meta.state_fields) != want:
        raise IncompatibleError(
            f"the baseline policy's inputs do not match the task: expected {want}, found {_fields(policy.module.meta.state_fields)}"
        )


def load_policy(path: str | Path, registry: Registry | None = None) -> Cascade | FlatPolicy | PolicyModule:
    """What ``calnet eval`` runs, from one read of the file: a cascade (or a base module as one), a
    monolithic baseline policy, or a plain Gymnasium policy (a PolicyModule with ``env_id``)."""
    tensors, meta = read_file(path)
    if meta.get("format") == "calnet.module":
        parsed = parse_meta(meta, str(path))
        if parsed.scope != "instance":
            module = PolicyModule.from_tensors(parsed, tensors, str(path))
            return module if parsed.scope == "gym" else FlatPolicy(module)
    return _cascade_from(tensors, meta, str(path), registry)


def load_cascade(path: str | Path, registry: Registry | None = None) -> Cascade:
    """A cascade file, or a base module file (a cascade of one on its training task)."""
    tensors, meta = read_file(path)
    return _cascade_from(tensors, meta, str(path), registry)


def _cascade_from(tensors: dict[str, torch.Tensor], meta: dict[str, Any], where: str, registry: Registry | None) -> Cascade:
    if meta.get("format") == "calnet.module":
        module = PolicyModule.from_tensors(parse_meta(meta, where), tensors, where)
        if module.meta.scope == "task":
            raise ModuleFileError(
                f"{where} is a monolithic PPO policy (the paper's baseline, one network on every "
                "instance's state); it is not a cascade and cannot be assembled (load_policy evaluates it)"
            )
        if module.meta.kind != "base":
            raise ModuleFileError(
                f"{where} is a compensate module ({module.meta.attribute}); it acts only on "
                "top of a base: assemble it first (calnet assemble BASE MODULE --out FILE), "
                "or use the cascade.safetensors its training run wrote"
            )
        return Cascade.of_base(module)
    if meta.get("format") != "calnet.cascade":
        raise ModuleFileError(f"{where}: expected a calnet module or cascade file, found format {meta.get('format')!r}")
    if meta.get("format_version") != FORMAT_VERSION:
        raise ModuleFileError(f"{where}: expected cascade format version {FORMAT_VERSION}, found {meta.get('format_version')!r}")
    try:
        task = TaskSpec.from_dict(meta["task"], where=f"{where}: task")
        modules = []
        for k, m in enumerate(meta["modules"]):
            own = under(tensors, f"modules.{k}.")
            modules.append(PolicyModule.from_tensors(parse_meta(m, f"{where} module {k}"), own, f"{where} module {k}"))
        bindings = [Binding(int(b["module"]), str(b["instance"])) for b in meta["bindings"]]
        order = meta.get("order")
        if order is not None and not isinstance(order, dict):
            raise TypeError(f"order must be an object, found {type(order).__name__}")
    except (KeyError, TypeError, ValueError) as exc:
        raise ModuleFileError(f"{where}: cascade metadata is incomplete ({type(exc).__name__}: {exc})") from exc
    instances = meta.get("instances", "series")  # written before the choice existed: the plain chain
    if instances not in INSTANCE_MODES:
        raise ModuleFileError(f"{where}: expected instances to be one of {', '.join(INSTANCE_MODES)}, found {instances!r}")
    cascade = Cascade(task, modules, bindings, order, instances)
    validate(cascade, compose(task, registry))
    return cascade


def _fields(fields: Any) -> list[tuple[str, int]]:
    return [(f.name, f.size) if hasattr(f, "name") else (str(f[0]), int(f[1])) for f in fields]


def validate(cascade: Cascade, composed: ComposedTask) -> None:
    """Check every binding against the task: robot, control, action size and declared state spaces."""
    spec, robot = composed.spec, composed.robot
    instances = {a.instance: a for a in composed.attributes}
    if not cascade.bindings or cascade.bindings[0].instance != composed.base.instance:
        raise IncompatibleError(
            f"a cascade starts with the base module on {composed.base.instance!r}, "
            f"found {cascade.bindings[0].instance if cascade.bindings else 'no bindings'}"
        )
    for k, b in enumerate(cascade.bindings):
        if not 0 <= b.module < len(cascade.modules):
            raise IncompatibleError(f"binding {k} names module {b.module}; the cascade has {len(cascade.modules)}")
        meta = cascade.modules[b.module].meta
        what = meta.describe()
        if b.instance not in instances:
            raise IncompatibleError(f"{what} is bound to {b.instance!r}; the task's instances are {sorted(instances)}")
        attribute = instances[b.instance]
        want_kind = "base" if k == 0 else "compensate"
        if meta.kind != want_kind:
            raise IncompatibleError(f"position {k} of a cascade takes a {want_kind} module, found a {what}")
        if meta.robot != spec.robot or meta.control != spec.control:
            raise IncompatibleError(
                f"{what} does not fit the task: expected robot {spec.robot!r} with "
                f"{spec.control} control, found {meta.robot!r} with {meta.control} control"
            )
        if meta.attribute != attribute.name:
            raise IncompatibleError(
                f"{what} is bound to {b.instance!r}, an instance of {attribute.name!r}; expected a module for {attribute.name!r}"
            )
        if meta.action_size != robot.nu:
            raise IncompatibleError(f"{what}: expected action size {robot.nu} for {robot.name}, found {meta.action_size}")
        declared = _fields(robot.state_fields() + attribute.state_fields())
        if _fields(meta.state_fields) != declared:
            raise IncompatibleError(
                f"{what}: its state space does not match {b.instance!r}: expected {declared}, found {_fields(meta.state_fields)}"
            )
