"""Task specs: files, ids and the errors of bad input."""

import json

import pytest

from calnet_core import (
    Attribute,
    AttributeParams,
    IncompatibleError,
    InvalidParamsError,
    TaskFileError,
    UnknownNameError,
    compose,
    hookimpl,
    simple_task,
)
from calnet_core.tasks.registry import load_registry
from calnet_core.tasks.task import AttributeSpec, TaskSpec


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_round_trip(tmp_path, suffix):
    spec = TaskSpec(
        robot="arm2d",
        control="force",
        max_episode_steps=123,
        attributes=[
            AttributeSpec(name="reaching", params={"shaping": 0.5}),
            AttributeSpec(name="obstacle", params={"radius": 0.1}),
            AttributeSpec(name="obstacle"),
        ],
    )
    path = tmp_path / f"task{suffix}"
    spec.save(path)
    assert TaskSpec.load(path) == spec
    assert [a.id for a in spec.attributes] == ["reaching", "obstacle_0", "obstacle_1"]


def test_instances_get_their_own_prefix():
    task = compose(simple_task("ball2d", "reaching", "obstacle", "obstacle"))
    names = {task.model.body(i).name for i in range(task.model.nbody)}
    assert {"obstacle_0/obstacle", "obstacle_1/obstacle", "reaching/target", "robot/base"} <= names


@pytest.mark.parametrize(
    "text, message",
    [
        ("robot = ", "is not valid TOML"),
        ('robot = "ball2d"\nattributes = []', "attributes: List should have at least 1 item"),
        ('robot = "ball2d"\ncontrol = "torque"\nattributes = [{name = "reaching"}]', "control: Input should be 'position' or 'force'"),
        ('robot = "ball2d"\nattributes = [{name = "reaching", id = "a"}, {name = "obstacle", id = "a"}]', "ids must be unique"),
        ('robot = "ball2d"\ncontrol_dt = 0.01\ntimestep = 0.003\nattributes = [{name = "reaching"}]', "whole multiple"),
        ('robot = "ball2d"\nspeed = 3\nattributes = [{name = "reaching"}]', "speed: Extra inputs are not permitted"),
    ],
)
def test_malformed_task_files(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(TaskFileError, match=message) as info:
        TaskSpec.load(path)
    assert "\n" not in str(info.value)
    bad_json = tmp_path / "bad.json"
    bad_json.write_text("{nope")
    with pytest.raises(TaskFileError, match="is not valid JSON"):
        TaskSpec.load(bad_json)
    with pytest.raises(TaskFileError, match="cannot read"):
        TaskSpec.load(tmp_path / "missing.toml")


def test_composition_errors(registry):
    with pytest.raises(UnknownNameError, match="Did you mean 'door'"):
        compose(simple_task("ball2d", "reaching", "dor"), registry)
    with pytest.raises(UnknownNameError, match="unknown robot 'ball'"):
        compose(simple_task("ball", "reaching"), registry)
    with pytest.raises(IncompatibleError, match="must be a base attribute"):
        compose(simple_task("ball2d", "obstacle"), registry)
    with pytest.raises(IncompatibleError, match="one base attribute"):
        compose(simple_task("ball2d", "reaching", "reaching"), registry)
    bad = TaskSpec(
        robot="ball2d",
        attributes=[AttributeSpec(name="reaching"), AttributeSpec(name="door", params={"period": 1.0, "open_duration": 2.0})],
    )
    with pytest.raises(InvalidParamsError, match="attribute 'door' \\(door\\).*open_duration must be shorter"):
        compose(bad, registry)
    with pytest.raises(InvalidParamsError, match="robot 'ball2d': position_step"):
        compose(TaskSpec(robot="ball2d", robot_params={"position_step": -1}, attributes=[AttributeSpec(name="reaching")]), registry)


def test_attribute_that_does_not_fit_the_robot_says_so():
    class PlanarOnly(Attribute):
        name = "planar_only"
        Params = AttributeParams

        def check(self, robot):
            if not robot.planar:
                raise IncompatibleError(f"planar_only needs a planar robot, found {robot.name}")

    class Plugin:
        @hookimpl
        def calnet_register_attributes(self, register):
            register(PlanarOnly)

    registry = load_registry(extra_plugins=[("planar", Plugin())])
    compose(simple_task("arm2d", "reaching", "planar_only"), registry)
    with pytest.raises(IncompatibleError, match="found arm3d"):
        compose(simple_task("arm3d", "reaching", "planar_only"), registry)


def test_json_written_is_plain_data(tmp_path):
    path = tmp_path / "t.json"
    simple_task("ball2d", "reaching", "speed_limit").save(path)
    data = json.loads(path.read_text())
    assert data["attributes"][1] == {"name": "speed_limit", "id": "speed_limit", "params": {}}


def test_example_task_files_compose():
    from pathlib import Path

    for path in sorted((Path(__file__).parents[1] / "examples" / "tasks").glob("*.toml")):
        task = compose(TaskSpec.load(path))
        assert task.model.nbody > 1, path
