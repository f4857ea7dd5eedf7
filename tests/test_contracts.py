"""Plugin contracts are checked where they can be: each bad plugin here is built and refused with a
PluginError that names it (and its distribution), while the other plugins keep working."""

import numpy as np
import pytest
from pydantic import Field
from typer.testing import CliRunner

from calnet_core import Attribute, AttributeParams, AttributeStep, BatchEnv, StateField, hookimpl
from calnet_core.tasks.registry import load_registry
from calnet_core.tasks.task import TaskSpec
from calnet_core.util.errors import PluginError, UnknownNameError


def _plugin(*classes):
    class Plugin:
        @hookimpl
        def calnet_register_attributes(self, register):
            for cls in classes:
                register(cls)

    return Plugin()


def _env(name, registry, n=3):
    spec = TaskSpec.from_dict({"robot": "ball2d", "attributes": [{"name": "reaching"}, {"name": name}]})
    env = BatchEnv(spec, num_envs=n, seed=0, registry=registry)
    return env


class BadDefaultParams(AttributeParams):
    radius: float = Field(-0.1, gt=0)


class BadDefault(Attribute):
    name = "bad_default"
    Params = BadDefaultParams


def test_a_params_default_that_breaks_its_constraint_is_refused_at_registration():
    registry = load_registry(extra_plugins=[("bad_default", _plugin(BadDefault))])
    assert "bad_default" not in registry.attributes and "obstacle" in registry.attributes
    (broken,) = [b for b in registry.broken if b.plugin == "bad_default"]
    assert "breaks its own constraint" in broken.error and "radius" in broken.error


class WrongWidth(Attribute):
    name = "wrong_width"

    def state_fields(self):
        return [StateField("one", 1)]

    def observe(self, sim):
        return np.zeros((sim.n, 5))


class UndeclaredTerm(Attribute):
    name = "undeclared_term"
    reward_terms = ("declared",)

    def after_step(self, sim):
        return AttributeStep(rewards={"declared": np.zeros(sim.n), "other": np.zeros(sim.n)})


class HiddenViolation(Attribute):
    name = "hidden_violation"

    def after_step(self, sim):
        return AttributeStep(rewards={}, violation=np.ones(sim.n, dtype=bool))


class WrongShape(Attribute):
    name = "wrong_shape"
    reward_terms = ("r",)

    def after_step(self, sim):
        return AttributeStep(rewards={"r": np.zeros(sim.n + 1)})


class Crashes(Attribute):
    name = "crashes"

    def after_step(self, sim):
        raise ZeroDivisionError("division by zero")


@pytest.mark.parametrize(
    "cls, when, message",
    [
        (WrongWidth, "reset", r"observe must return an array of shape \(3, 1\) as its state_fields\(\) declare, found \(3, 5\)"),
        (UndeclaredTerm, "step", r"reward terms \['other'\] that reward_terms does not declare"),
        (HiddenViolation, "step", "has_violation is False but after_step returned a violation"),
        (WrongShape, "step", r"rewards\['r'\] must have shape \(3,\), found \(4,\)"),
        (Crashes, "step", "after_step raised ZeroDivisionError: division by zero"),
    ],
)
def test_run_time_contracts_name_the_instance_and_the_plugin(cls, when, message):
    registry = load_registry(extra_plugins=[(cls.name, _plugin(cls))])
    env = _env(cls.name, registry)
    with pytest.raises(PluginError, match=message) as info:
        env.reset()
        if when == "step":
            env.step(np.zeros((3, 2)))
    text = str(info.value)
    assert f"attribute instance {cls.name!r} ({cls.name}, plugin {cls.name!r} from (in process))" in text
    assert "\n" not in text


class NoDocs(Attribute):
    name = "no_docs"


NoDocs.__doc__ = None


def test_calnet_plugins_lists_a_plugin_without_description_or_docstring(monkeypatch):
    from calnet_cli.main import app

    registry = load_registry(extra_plugins=[("no_docs", _plugin(NoDocs))])
    monkeypatch.setattr("calnet_core.tasks.registry._REGISTRY", registry)
    result = CliRunner().invoke(app, ["plugins", "--json"])
    assert result.exit_code == 0, result.output
    import json

    rows = {p["name"]: p for p in json.loads(result.stdout)["plugins"]}
    assert rows["no_docs"]["description"] == "" and {"reaching", "ball2d"} <= set(rows)


class FailsToLoad:
    @hookimpl
    def calnet_register_attributes(self, register):
        raise ImportError("No module named 'shapely'")


def test_unknown_attribute_errors_name_the_plugins_that_failed_to_load():
    registry = load_registry(extra_plugins=[("typo_wall", FailsToLoad())])
    with pytest.raises(UnknownNameError) as info:
        registry.attribute("typo_wall")
    text = str(info.value)
    assert "Plugins that failed to load" in text and "typo_wall ((in process)): ImportError" in text
    assert "shapely" in text and "\n" not in text


@pytest.mark.parametrize("reserved", ["all", "obs"])
def test_reserved_instance_ids_are_refused_in_tasks(reserved):
    from calnet_core.util.errors import TaskFileError

    with pytest.raises(TaskFileError, match=f"attribute id '{reserved}' is reserved"):
        TaskSpec.from_dict({"robot": "ball2d", "attributes": [{"name": "reaching", "id": reserved}]})


def test_module_scope_is_explicit_and_old_files_still_load(tmp_path):
    """A module says what it sees (``scope``); files from before say it with a magic instance id."""
    import json

    import safetensors.torch

    from calnet_core.cascade.chain import FlatPolicy, load_policy
    from calnet_core.policy.module import PolicyModule, read_file

    tensors, meta = read_file("examples/modules/ball2d_base.safetensors")
    assert PolicyModule.load("examples/modules/ball2d_base.safetensors").meta.scope == "instance"
    old = {k: v for k, v in meta.items() if k != "scope"}
    old_flat = {**old, "instance": "all"}
    path = tmp_path / "old_flat.safetensors"
    safetensors.torch.save_file(tensors, str(path), metadata={"calnet": json.dumps(old_flat)})
    assert PolicyModule.load(path).meta.scope == "task"
    assert isinstance(load_policy(path), FlatPolicy)  # the baseline kind, recognised from the old file


class Wind(Attribute):
    name = "wind_api"


def _versioned(api):
    plugin = _plugin(Wind)
    type(plugin).CALNET_PLUGIN_API = api
    return plugin


def test_a_plugin_for_another_major_api_version_is_refused_and_a_newer_minor_warns():
    from calnet_core import PLUGIN_API
    from calnet_core.tasks.registry import PluginAPIWarning

    assert PLUGIN_API.split(".")[0] == "1"
    registry = load_registry(extra_plugins=[("future", _versioned("2.0"))])
    (broken,) = [b for b in registry.broken if b.plugin == "future"]
    assert "written for calnet plugin API 2.x; this calnet implements 1.2" in broken.error
    assert "wind_api" not in registry.attributes and "obstacle" in registry.attributes
    with pytest.warns(PluginAPIWarning, match="plugin API 1.9, newer than this calnet's 1.2"):
        registry = load_registry(extra_plugins=[("newer", _versioned("1.9"))])
    assert "wind_api" in registry.attributes
    registry = load_registry(extra_plugins=[("junk", _versioned("one"))])
    assert any("CALNET_PLUGIN_API must be a version like '1.0', found 'one'" in b.error for b in registry.broken)


def test_the_built_in_plugins_state_the_api_they_are_written_for():
    import importlib
    import importlib.metadata as md

    for ep in md.entry_points(group="calnet"):
        if ep.dist is not None and ep.dist.name == "calnet":
            assert importlib.import_module(ep.value).CALNET_PLUGIN_API == "1.2", ep.value


def test_gymnasium_ids_come_from_the_registry_for_any_robot():
    import gymnasium as gym

    from calnet_core import Robot, RobotParams
    from calnet_core.adapters.gym_env import register_envs, robot_id
    from calnet_robots.ball2d import Ball2D

    assert [robot_id(n) for n in ("ball2d", "arm3d", "my_arm", "x")] == ["Ball2D", "Arm3D", "MyArm", "X"]

    class Puck(Ball2D):
        name = "puck_2d"

    class Plugin:
        @hookimpl
        def calnet_register_robots(self, register):
            register(Puck)

    registry = load_registry(extra_plugins=[("puck", Plugin())])
    assert issubclass(registry.robot("puck_2d"), Robot) and RobotParams
    register_envs(list(registry.robots))
    assert "calnet/Puck2D-Obstacle-v0" in gym.registry and "calnet/Ball2D-Obstacle-v0" in gym.registry
    assert gym.spec("calnet/Puck2D-Obstacle-v0").kwargs == {"robot": "puck_2d", "attributes": ["reaching", "obstacle"]}


def test_two_force_disturbances_add_their_forces():
    spec = TaskSpec.from_dict(
        {
            "robot": "ball2d",
            "attributes": [{"name": "reaching"}, {"name": "force_disturbance"}, {"name": "force_disturbance", "params": {"period": 1.7}}],
        }
    )
    env = BatchEnv(spec, num_envs=4, seed=0)
    env.reset()
    for _ in range(5):
        obs, *_ = env.step(np.zeros((4, 2)))
    a, b = env.attributes[1], env.attributes[2]
    applied = env.batch.bind("qfrc_applied")
    np.testing.assert_allclose(applied, (a.current + b.current) * a.gear)  # both act, neither overwrites
    assert not np.allclose(a.current, b.current)


class Counter(Attribute):
    """Counts before_step calls per environment; the env must call it once per step."""

    name = "counter"

    def bind(self, sim):
        self.calls = np.zeros(sim.n, dtype=int)

    def before_step(self, sim):
        self.calls += 1


def test_before_step_runs_once_per_step_even_when_environments_reset():
    plugin = _plugin(Counter)
    type(plugin).CALNET_PLUGIN_API = "1.0"  # written for the API where before_step runs once per step
    registry = load_registry(extra_plugins=[("counter", plugin)])
    spec = TaskSpec.from_dict({"robot": "ball2d", "max_episode_steps": 3, "attributes": [{"name": "reaching"}, {"name": "counter"}]})
    env = BatchEnv(spec, num_envs=4, seed=0, registry=registry)
    env.reset()
    for _ in range(10):  # every third step resets every environment
        env.step(np.zeros((4, 2)))
    assert env.attributes[1].calls.tolist() == [10, 10, 10, 10]


def test_mocap_and_contact_helpers():
    spec = TaskSpec.from_dict(
        {
            "robot": "ball2d",
            "random_level": 0.0,
            "attributes": [{"name": "reaching"}, {"name": "obstacle", "params": {"placement": "fixed", "position": [0.0, 0.0, 0.0]}}],
        }
    )
    env = BatchEnv(spec, num_envs=2, seed=0)
    env.reset()
    obstacle = env.attributes[1]
    quat = obstacle.mocap_quat(env.sim, "obstacle")
    quat[:] = Attribute.yaw_quat(np.array([0.0, np.pi / 2]))
    index = int(env.model.body("obstacle/obstacle").mocapid[0])
    np.testing.assert_allclose(env.batch.bind("mocap_quat")[1, index], [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    obstacle.pos[:] = env.robot.ee_pos  # put the ball on the end effector: they touch
    env.step(np.zeros((2, 2)))
    assert obstacle.touching(env.sim, "contact").all()
    np.testing.assert_array_equal(env.robot.ee_in_plane, env.robot.ee_pos[:, :2])


class OldStyle(Attribute):
    """Written before API 1.0: relies on before_step running at reset."""

    name = "old_style"

    def before_step(self, sim):
        pass


def test_a_plugin_relying_on_changed_semantics_loads_with_a_warning():
    from calnet_core.tasks.registry import PluginAPIWarning

    with pytest.warns(PluginAPIWarning, match="before_step is no longer called at reset"):
        registry = load_registry(extra_plugins=[("old", _plugin(OldStyle))])
    assert "old_style" in registry.attributes  # deprecated, not broken
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", PluginAPIWarning)
        load_registry(extra_plugins=[("new", _versioned("1.0"))])  # a plugin that states its API: no warning


def test_a_robot_needs_no_actuator_or_sensor_code_and_is_checked_for_base_and_ee():
    import mujoco

    from calnet_core.util.errors import IncompatibleError
    from calnet_robots.ball2d import Ball2D

    class NoSite(Ball2D):
        name = "no_site"

        def mjcf(self):
            spec = mujoco.MjSpec()
            base = spec.worldbody.add_body(name="base")
            for joint, axis in zip(self.joints, ([1, 0, 0], [0, 1, 0]), strict=True):
                base.add_joint(name=joint, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis)
            base.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.05, 0, 0])
            return spec

    class Plugin:
        @hookimpl
        def calnet_register_robots(self, register):
            register(NoSite)

    registry = load_registry(extra_plugins=[("no_site", Plugin())])
    spec = TaskSpec.from_dict({"robot": "no_site", "attributes": [{"name": "reaching"}]})
    with pytest.raises(IncompatibleError, match="robot 'no_site': mjcf\\(\\) must define a site 'ee'"):
        BatchEnv(spec, num_envs=1, registry=registry)
    env = BatchEnv(TaskSpec.from_dict({"robot": "ball2d", "attributes": [{"name": "reaching"}]}), num_envs=2)
    assert env.model.nu == 2 and env.model.nsensor >= 2  # added by Robot.build, not by ball2d's mjcf
    env.reset()
    pos, quat = env.attributes[0].body_pose(env.sim, env.robot.prefix + "base")
    np.testing.assert_allclose(pos[:, :2], env.robot.ee_pos[:, :2], atol=1e-9)
    assert quat.shape == (2, 4)


def test_a_base_attribute_that_does_not_set_the_goal_is_refused_naming_it(monkeypatch):
    from calnet_core import BatchEnv, PluginError, simple_task
    from calnet_plugins.reaching import Reaching

    original = Reaching.initialize_episode

    def half(self, sim, ids):
        original(self, sim, ids[1:])  # forgets the first environment it resets

    monkeypatch.setattr(Reaching, "initialize_episode", half)
    with pytest.raises(
        PluginError, match=r"attribute instance 'reaching' .*must set sim.goal of every environment it resets, found 1 of 4"
    ):
        BatchEnv(simple_task("ball2d", "reaching"), 4, seed=0).reset(seed=0)


class NaNObservation(Attribute):
    name = "nan_observation"

    def state_fields(self):
        return [StateField("fine", 1), StateField("gust", 1)]

    def observe(self, sim):
        out = np.zeros((sim.n, 2))
        out[1, 1] = np.nan if sim.steps.max() >= 3 else 0.0  # goes wrong at the third step, in environment 1
        return out


class HugeReward(Attribute):
    name = "huge_reward"
    reward_terms = ("push",)

    def after_step(self, sim):
        return AttributeStep(rewards={"push": np.where(np.arange(sim.n) == 2, np.inf, 0.0)})


class HugeObservation(Attribute):
    name = "huge_observation"

    def state_fields(self):
        return [StateField("far", 1)]

    def observe(self, sim):
        return np.full((sim.n, 1), 1e300)  # finite in float64, infinite in the float32 a policy sees


@pytest.mark.parametrize(
    ("cls", "message"),
    [
        (
            NaNObservation,
            r"nan_observation.*observe must return finite numbers \(in float32\), found nan in state field 'gust' of environment 1",
        ),
        (HugeReward, r"huge_reward.*reward term 'push' must be finite, found inf in environment 2"),
        (HugeObservation, r"huge_observation.*found inf in state field 'far' of environment 0"),
    ],
)
def test_a_non_finite_observation_or_reward_is_caught_where_the_plugin_returns_it(cls, message):
    registry = load_registry(extra_plugins=[(cls.name, _plugin(cls))])
    env = BatchEnv(
        TaskSpec.from_dict({"robot": "ball2d", "attributes": [{"name": "reaching"}, {"name": cls.name}]}),
        num_envs=3,
        seed=0,
        registry=registry,
    )
    with pytest.raises(PluginError, match=message):
        env.reset(seed=0)
        for _ in range(5):
            env.step(np.zeros((3, 2)))


def test_task_penalties_are_bounded_so_that_rewards_stay_finite():
    from calnet_core.util.errors import InvalidParamsError

    spec = TaskSpec.from_dict(
        {"robot": "ball2d", "attributes": [{"name": "reaching"}, {"name": "obstacle", "params": {"collision_penalty": 1e308}}]}
    )
    with pytest.raises(InvalidParamsError, match="collision_penalty: Input should be less than or equal to 1000000"):
        BatchEnv(spec, num_envs=1)
