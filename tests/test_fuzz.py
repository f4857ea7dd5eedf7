"""Property-based fuzzing (hypothesis) of task specs, module metadata and actions: whatever comes
in, calnet either works or raises a one-line CalnetError; nothing else escapes. Bounded in time:
a fixed number of examples each, derandomized so that CI sees the same ones every run."""

import json
import math

import numpy as np
import pytest
import safetensors.torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from calnet_core import BatchEnv
from calnet_core.cascade.chain import load_policy
from calnet_core.cascade.evaluate import evaluate
from calnet_core.policy.module import read_file
from calnet_core.tasks.compose import compose
from calnet_core.tasks.task import TaskSpec
from calnet_core.util.errors import CalnetError

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")  # an overflow is a finding too
FUZZ = settings(
    max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
ROBOTS = ["ball2d", "arm2d", "arm3d", "ball3d", ""]
ATTRIBUTES = ["reaching", "obstacle", "door", "speed_limit", "force_disturbance", "obstcle"]
PARAMS = [
    "radius",
    "between_range",
    "placement",
    "position",
    "jitter",
    "clearance",
    "half_size",
    "period",
    "open_duration",
    "amplitude",
    "base",
    "shaping",
    "target",
    "target_radius",
    "proximity_penalty",
    "nope",
]

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**12), 10**12),
    st.sampled_from([0.0, -0.0, 1e-300, 1e300, 0.05, 0.5, 1.0, 2.0]),
)
values = st.one_of(
    numbers, st.booleans(), st.none(), st.text(max_size=5), st.lists(numbers, max_size=4), st.sampled_from(["between", "uniform", "fixed"])
)
# near-valid values: mostly in the range a user would type, sometimes NaN, infinite, huge or negative
near = st.one_of(st.floats(0.01, 1.0), st.floats(0.01, 1.0), st.floats(0.01, 1.0), numbers)
PARAMS_OF = {
    "reaching": ["shaping", "target_radius", "success_reward", "target"],
    "obstacle": ["radius", "between_range", "placement", "position", "jitter", "clearance", "proximity_penalty"],
    "door": ["half_size", "period", "open_duration", "hit_penalty"],
    "speed_limit": ["base", "amplitude", "period", "penalty"],
    "force_disturbance": ["amplitude", "period"],
}


def _param_value(key: str):
    if key in ("between_range",):
        return st.lists(near, min_size=2, max_size=2)
    if key in ("position", "target"):
        return st.one_of(st.none(), st.lists(near, min_size=3, max_size=3))
    if key == "placement":
        return st.sampled_from(["between", "uniform", "fixed"])
    return near


@st.composite
def attribute_of(draw, name):
    keys = draw(st.lists(st.sampled_from(PARAMS_OF[name]), max_size=3, unique=True))
    return {"name": name, "params": {k: draw(_param_value(k)) for k in keys}}


@st.composite
def task(draw):
    """Mostly the shape of a real task (a base first, known names), with fuzzed values; sometimes wild."""
    if draw(st.integers(0, 4)) == 0:  # wild: any structure
        wild_attribute = st.fixed_dictionaries(
            {"name": st.sampled_from(ATTRIBUTES)},
            optional={
                "params": st.dictionaries(st.sampled_from(PARAMS), values, max_size=3),
                "id": st.one_of(st.text(max_size=4), st.sampled_from(["a", "b_1"])),
            },
        )
        return draw(
            st.fixed_dictionaries(
                {"robot": st.sampled_from(ROBOTS), "attributes": st.lists(wild_attribute, max_size=4)},
                optional={
                    "control": st.sampled_from(["position", "force", "torque"]),
                    "max_episode_steps": numbers,
                    "control_dt": numbers,
                    "timestep": numbers,
                    "random_level": numbers,
                },
            )
        )
    others = draw(st.lists(st.sampled_from(list(PARAMS_OF)[1:]), max_size=3))
    spec = {
        "robot": draw(st.sampled_from(ROBOTS[:3])),
        "control": draw(st.sampled_from(["position", "force"])),
        "attributes": [draw(attribute_of("reaching"))] + [draw(attribute_of(n)) for n in others],
    }
    extra = draw(st.dictionaries(st.sampled_from(["random_level", "timestep", "robot_params"]), near, max_size=1))
    if "timestep" in extra:
        spec["timestep"] = spec["control_dt"] = extra["timestep"]
    if "random_level" in extra:
        spec["random_level"] = extra["random_level"]
    if "robot_params" in extra:
        spec["robot_params"] = {draw(st.sampled_from(["position_step", "position_kp", "force_scale"])): extra["robot_params"]}
    return spec


def _calnet_or_nothing(run):
    try:
        run()
    except CalnetError as exc:
        assert "\n" not in str(exc).strip(), str(exc)


@FUZZ
@given(spec=task(), seed=st.integers(0, 2**31))
def test_any_task_spec_composes_steps_or_is_refused(spec, seed):
    def run():
        env = BatchEnv(TaskSpec.from_dict(spec), num_envs=2, seed=seed)
        env.reset()
        rng = np.random.default_rng(seed)
        for _ in range(3):
            _, reward, _, _, info = env.step(rng.uniform(-1, 1, (2, env.robot.nu)))
            assert np.isfinite(reward).all()
            assert not (info["success"] & info["diverged"]).any()

    _calnet_or_nothing(run)


@FUZZ
@given(
    action=st.one_of(
        st.none(),
        numbers,
        st.text(max_size=3),
        st.lists(st.one_of(numbers, st.none()), max_size=5),
        st.lists(st.lists(numbers, min_size=2, max_size=3), min_size=1, max_size=3),
    )
)
def test_any_action_steps_or_is_refused(action):
    env = BatchEnv(TaskSpec.from_dict({"robot": "ball2d", "attributes": [{"name": "reaching"}, {"name": "obstacle"}]}), num_envs=2, seed=0)
    env.reset()
    _calnet_or_nothing(lambda: env.step(action))
    obs, reward, *_ = env.step(np.zeros((2, 2)))  # a refused action changed nothing: the env still works
    assert np.isfinite(reward).all() and all(np.isfinite(v).all() for v in obs.values())


SOURCE = "examples/modules/ball2d_base.safetensors"
FIELDS = [
    "kind",
    "robot",
    "control",
    "instance",
    "state_fields",
    "action_size",
    "sees_prev_action",
    "weight",
    "net",
    "value_inputs",
    "value_input_size",
    "task",
    "train_config",
    "random_level",
    "steps",
    "format_version",
    "normalization",
    "attribute",
    "status",
    "provider",
]
json_values = st.recursive(
    st.one_of(numbers, st.booleans(), st.none(), st.text(max_size=6)),
    lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=8,
)


@FUZZ
@given(
    edits=st.dictionaries(st.sampled_from(FIELDS), json_values, min_size=1, max_size=3),
    net=st.one_of(st.none(), st.fixed_dictionaries({"hidden": st.lists(st.integers(-5, 10**9), max_size=3)})),
)
def test_any_module_metadata_loads_evaluates_or_is_refused(tmp_path_factory, edits, net):
    tensors, meta = read_file(SOURCE)
    meta.update(edits)
    if net is not None and isinstance(meta.get("net"), dict):
        meta["net"] = {**meta["net"], **net}
    path = tmp_path_factory.mktemp("fuzz") / "module.safetensors"
    safetensors.torch.save_file(tensors, str(path), metadata={"calnet": json.dumps(meta)})

    def run():
        policy = load_policy(path)
        report = evaluate(policy, episodes=2, num_envs=2)
        assert 0.0 <= report.clean_success.rate <= report.success.rate <= 1.0
        assert math.isfinite(report.episode_return.mean)

    _calnet_or_nothing(run)


@pytest.mark.parametrize(
    "spec",
    [
        {"robot": "ball2d", "attributes": [{"name": "reaching"}, {"name": "obstacle", "params": {"radius": 5.0}}]},
        {"robot": "arm3d", "attributes": [{"name": "reaching"}, {"name": "door", "params": {"half_size": 5.0}}]},
    ],
)
def test_the_largest_allowed_attributes_still_compose(spec):
    compose(TaskSpec.from_dict(spec))
