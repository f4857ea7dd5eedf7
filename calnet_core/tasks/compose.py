"""Composition: a task spec becomes one robot, its attribute instances and one MuJoCo model.

The model is assembled with ``mujoco.MjSpec``: the robot and each attribute build a spec of their
own with local names, attached under a prefix (``robot/``, ``obstacle_0/``...), so the same
fragment can appear twice without a clash.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
from pydantic import BaseModel, ValidationError

from calnet_core.api.attribute import Attribute
from calnet_core.api.robot import Robot
from calnet_core.tasks import ranges
from calnet_core.tasks.registry import Registry, get_registry
from calnet_core.tasks.task import TaskSpec
from calnet_core.util.checks import non_finite
from calnet_core.util.errors import CalnetError, IncompatibleError, InvalidParamsError, one_line_validation


@dataclass
class ComposedTask:
    spec: TaskSpec
    robot: Robot
    attributes: list[Attribute]
    mjspec: mujoco.MjSpec
    model: mujoco.MjModel

    @property
    def base(self) -> Attribute:
        return self.attributes[0]


def validate_params(model: type[BaseModel], data: dict[str, Any], where: str) -> BaseModel:
    try:
        params = model.model_validate(data)
    except ValidationError as exc:
        raise InvalidParamsError(one_line_validation(where, exc)) from exc
    bad = non_finite(params.model_dump())  # also for a plugin whose model does not derive from calnet's
    if bad is not None:
        raise InvalidParamsError(f"{where}: {bad} must be a finite number, found {_at(params.model_dump(), bad)!r}")
    return params


def _at(data: dict[str, Any], path: str) -> Any:
    value: Any = data
    for part in path.replace("[", ".").replace("]", "").split("."):
        value = value[int(part)] if isinstance(value, (list, tuple)) else value[part]
    return value


def compose(spec: TaskSpec, registry: Registry | None = None) -> ComposedTask:
    """Resolve plugins, validate parameters, check fit, and compile the model."""
    registry = registry or get_registry()
    robot_cls = registry.robot(spec.robot)
    robot = robot_cls(validate_params(robot_cls.Params, spec.robot_params, f"robot {spec.robot!r}"), spec.control)
    attributes: list[Attribute] = []
    for index, a in enumerate(spec.attributes):
        cls = registry.attribute(a.name)
        if index == 0 and not cls.is_base:
            bases = sorted(n for n, e in registry.attributes.items() if e.cls.is_base)
            raise IncompatibleError(
                f"the first attribute of a task must be a base attribute ({', '.join(bases)}); found {a.name!r}: put the base first"
            )
        if index > 0 and cls.is_base:
            raise IncompatibleError(f"a task has one base attribute, first; found base attribute {a.name!r} again at position {index}")
        assert a.id is not None
        params = validate_params(cls.Params, a.params, f"attribute {a.id!r} ({a.name})")
        attribute = cls(params, a.id, robot)
        attribute.ranges = ranges.resolve(cls.Params, params, a.ranges, f"attribute {a.id!r} ({a.name})")
        attribute.check(robot)
        attributes.append(attribute)

    root = _world(spec, robot)
    root.attach(robot.build(), prefix=robot.prefix, frame=root.worldbody.add_frame())
    for attribute in attributes:
        fragment = attribute.mjcf()
        if fragment is not None:
            root.attach(fragment, prefix=attribute.prefix, frame=root.worldbody.add_frame())
    for attribute in attributes:
        attribute.connect(root)
    try:
        model = root.compile()
    except ValueError as exc:
        raise CalnetError(f"the task's MuJoCo model does not compile: {exc}".splitlines()[0]) from exc
    return ComposedTask(spec, robot, attributes, root, model)


def _world(spec: TaskSpec, robot: Robot) -> mujoco.MjSpec:
    """The scene every task shares: options, a visual floor, a light and a camera."""
    root = mujoco.MjSpec()
    root.compiler.degree = False
    root.modelname = f"{spec.robot}-" + "-".join(a.id or a.name for a in spec.attributes)
    root.option.timestep = spec.timestep
    root.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    root.visual.global_.offwidth = 640
    root.visual.global_.offheight = 480
    radius = robot.view_extent
    cx, cy, cz = robot.view_center
    floor = root.worldbody.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[2 * radius + 0.5, 2 * radius + 0.5, 0.05],
        pos=[cx, cy, robot.plane_z - 0.06 if robot.planar else 0.0],
        rgba=[0.85, 0.87, 0.9, 1],
    )
    floor.contype = 0  # visual only: attributes and robots never rest on it
    floor.conaffinity = 0
    light = root.worldbody.add_light(
        name="sun", pos=[cx, cy, cz + 4 * radius + 2], dir=[0, 0, -1], diffuse=[0.6, 0.6, 0.6], specular=[0.1, 0.1, 0.1]
    )
    light.castshadow = False  # software renderers here are ~8x slower with shadows
    root.visual.headlight.ambient = [0.3, 0.3, 0.3]
    root.visual.headlight.diffuse = [0.3, 0.3, 0.3]
    if robot.planar:
        root.worldbody.add_camera(name="view", pos=[cx, cy, cz + 2.45 * radius])
    else:
        cam = root.worldbody.add_camera(name="view", pos=[cx + 1.5 * radius, cy - 1.5 * radius, cz + 1.2 * radius])
        cam.mode = mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODY
        cam.targetbody = "world"
    return root
