"""Bad input from users and files is refused with a one-line CalnetError; physics that blows up is
detected, ends the episode and is never a success."""

import json
import logging
import math

import numpy as np
import pytest
import safetensors.torch

from calnet_core import BatchEnv, CalnetEnv
from calnet_core.cascade.chain import Cascade
from calnet_core.cascade.evaluate import evaluate
from calnet_core.learn.config import TrainConfig
from calnet_core.policy.module import PolicyModule, read_file
from calnet_core.tasks.compose import compose
from calnet_core.tasks.task import TaskSpec
from calnet_core.util.errors import ActionError, CalnetError, ConfigError, InvalidParamsError, ModuleFileError, TaskFileError

BASE = "examples/modules/ball2d_base.safetensors"
OBSTACLE = "examples/modules/ball2d_obstacle.safetensors"


def _task(**kw):
    return {"robot": "ball2d", "attributes": [{"name": "reaching"}], **kw}


@pytest.mark.parametrize(
    "field,value,expected",
    [
        ("control_dt", math.inf, "finite"),
        ("control_dt", math.nan, "finite"),
        ("timestep", 1e-300, "greater than"),
        ("max_episode_steps", 10**15, "less than"),
        ("random_level", 2.0, "less than"),
        ("random_level", math.nan, "finite"),
    ],
)
def test_task_fields_must_be_finite_and_in_range(field, value, expected):
    with pytest.raises(TaskFileError, match=f"{field}: .*{expected}"):
        TaskSpec.from_dict(_task(**{field: value}))


def test_too_many_substeps_is_refused():
    with pytest.raises(TaskFileError, match="at most 10000, found 100000"):
        TaskSpec.from_dict(_task(control_dt=1.0, timestep=1e-5))


@pytest.mark.parametrize(
    "params,expected",
    [
        ({"radius": math.inf}, "radius: Input should be a finite number"),
        ({"radius": 1e30}, "radius: Input should be less than or equal to 5"),
        ({"between_range": [0.7, 0.3]}, r"low <= high, found \(0.7, 0.3\)"),
        ({"between_range": [-1.0, 0.3]}, "between_range.0"),
        ({"placement": "fixed"}, "needs a position"),
        ({"position": [0.0, math.nan, 0.0], "placement": "fixed"}, "position.1"),
    ],
)
def test_attribute_params_are_checked(params, expected):
    spec = TaskSpec.from_dict({"robot": "ball2d", "attributes": [{"name": "reaching"}, {"name": "obstacle", "params": params}]})
    with pytest.raises(InvalidParamsError, match=expected) as info:
        compose(spec)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    "override,expected",
    [
        ("ppo.learning_rate=nan", "finite"),
        ("ppo.learning_rate=inf", "finite"),
        ("ppo.num_envs=100000000", "less than"),
        ("curriculum.threshold=nan", "finite"),
        ("net.hidden=[1000000000, 64]", "less than"),
        ("net.hidden=[-4]", "greater"),
        ("seed=-1", "greater"),
        ("compensate.weight_init=nan", "finite"),
    ],
)
def test_training_config_fields_must_be_finite_and_in_range(override, expected):
    with pytest.raises(ConfigError, match=expected):
        TrainConfig.load(None, [override])


def _edited(tmp_path, edit_meta=None, edit_tensors=None, source=OBSTACLE):
    tensors, meta = read_file(source)
    if edit_meta:
        edit_meta(meta)
    if edit_tensors:
        edit_tensors(tensors)
    path = tmp_path / "edited.safetensors"  # written by hand: calnet itself never writes NaN into metadata
    safetensors.torch.save_file(tensors, str(path), metadata={"calnet": json.dumps(meta)})
    return path


@pytest.mark.parametrize("weight", [math.nan, math.inf, -50.0, 3.0])
def test_a_module_weight_must_be_finite_and_in_range(tmp_path, weight):
    path = _edited(tmp_path, lambda m: m.update(weight=weight))
    with pytest.raises(ModuleFileError, match="weight"):
        PolicyModule.load(path)


@pytest.mark.parametrize(
    "hidden,expected", [([6000, 6000], "less than or equal to 4096"), ([128, 128], "has shape"), ([-3, 64], "greater than 0")]
)
def test_declared_sizes_are_checked_before_anything_is_built(tmp_path, hidden, expected):
    def edit(meta):
        meta["net"]["hidden"] = hidden

    with pytest.raises(ModuleFileError, match=expected):
        PolicyModule.load(_edited(tmp_path, edit))


def test_a_file_declaring_huge_sizes_allocates_nothing(tmp_path, monkeypatch):
    """Within bounds but larger than the tensors the file holds: refused before any real network
    (one that holds memory) is initialized."""
    import torch

    def edit(meta):
        meta["net"]["hidden"] = [4096, 4096]

    path = _edited(tmp_path, edit)
    real = []
    original = torch.nn.init.orthogonal_

    def spy(tensor, *args, **kwargs):
        if not tensor.is_meta:
            real.append(tuple(tensor.shape))
        return original(tensor, *args, **kwargs)

    monkeypatch.setattr(torch.nn.init, "orthogonal_", spy)
    with pytest.raises(ModuleFileError, match="has shape"):
        PolicyModule.load(path)
    assert real == []
    PolicyModule.load(OBSTACLE)  # and a good file loads without initializing anything either
    assert real == []


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_non_finite_tensors_are_refused(tmp_path, value):
    def edit(tensors):
        tensors["policy.log_std"][0] = value

    with pytest.raises(ModuleFileError, match="policy.log_std.*NaN or infinite"):
        PolicyModule.load(_edited(tmp_path, edit_tensors=edit))


def test_non_finite_numbers_in_module_metadata_are_refused(tmp_path):
    def edit(meta):
        meta["task"]["control_dt"] = math.inf

    with pytest.raises(ModuleFileError, match="task must hold finite numbers"):
        PolicyModule.load(_edited(tmp_path, edit))


def test_module_metadata_with_a_huge_episode_length_is_refused_when_evaluated(tmp_path):
    def edit(meta):
        meta["task"]["max_episode_steps"] = 10**15

    module = PolicyModule.load(_edited(tmp_path, edit, source=BASE))
    with pytest.raises(CalnetError, match="max_episode_steps"):
        Cascade.of_base(module)


@pytest.mark.parametrize("action", [None, "left", [math.nan, 0.0], [0.0, math.inf], [1.0, 2.0, 3.0]])
def test_the_gymnasium_env_refuses_bad_actions(action):
    env = CalnetEnv(robot="ball2d", attributes=["reaching"])
    env.reset(seed=0)
    with pytest.raises(ActionError) as info:
        env.step(action)
    assert isinstance(info.value, CalnetError) and "\n" not in str(info.value)


def test_the_batched_env_refuses_non_finite_actions_and_bad_sizes():
    env = BatchEnv(TaskSpec.from_dict(_task()), num_envs=3, seed=0)
    env.reset()
    action = np.zeros((3, 2))
    action[2, 1] = np.nan
    with pytest.raises(ActionError, match=r"found nan at index \(2, 1\)"):
        env.step(action)
    with pytest.raises(ConfigError, match="num_envs must be between 1 and"):
        BatchEnv(TaskSpec.from_dict(_task()), num_envs=0)


def _unstable():
    """Position control with a stiffness and a timestep that MuJoCo cannot integrate."""
    return TaskSpec.from_dict(_task(robot_params={"position_kp": 10_000}, timestep=0.5, control_dt=0.5))


def test_divergence_ends_the_episode_and_is_never_a_success(tmp_path, monkeypatch, caplog):
    monkeypatch.chdir(tmp_path)
    env = BatchEnv(_unstable(), num_envs=4, seed=0)
    env.reset()
    seen = np.zeros(4, dtype=bool)
    with caplog.at_level(logging.WARNING):
        for k in range(20):
            _, reward, terminated, _, info = env.step(np.full((4, 2), (-1.0) ** k))
            d = info["diverged"]
            seen |= d
            assert not (info["success"] & d).any() and (terminated[d]).all() and (reward[d] == 0).all()
    assert seen.all()
    assert any(r.name == "calnet.env" and "diverged" in r.getMessage() for r in caplog.records)
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()  # MuJoCo's warnings go to logging


def test_evaluation_counts_diverged_episodes():
    report = evaluate(Cascade.of_base(PolicyModule.load(BASE)), _unstable(), episodes=20, num_envs=10, seed=0)
    assert report.diverged is not None and report.diverged.rate > 0.5
    assert report.success.rate <= 1 - report.diverged.rate
    assert any("physics diverged" in line for line in report.lines())
