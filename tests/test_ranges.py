"""Parameter ranges: declared in the plugin API, drawn per environment and episode, recorded by
modules, and checked by the assembler and the evaluator."""

import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from calnet_core.api import TrainRange
from calnet_core.cascade.assemble import assemble
from calnet_core.cascade.coverage import OutsideRangeWarning
from calnet_core.cascade.evaluate import evaluate
from calnet_core.learn.config import TrainConfig, defaults_for
from calnet_core.learn.train import train_attribute, train_base
from calnet_core.policy.module import PolicyModule, RangeRecord
from calnet_core.tasks.env import BatchEnv
from calnet_core.tasks.registry import get_registry
from calnet_core.tasks.task import TaskSpec
from calnet_core.util.errors import IncompatibleError, InvalidParamsError
from calnet_plugins.door import DoorParams
from calnet_plugins.obstacle import ObstacleParams
from calnet_plugins.speed_limit import SpeedLimitParams

TINY = ["total_steps=256", "ppo.num_envs=8", "ppo.rollout_steps=16", "ppo.minibatch_size=64", "ppo.epochs=2", "checkpoint_every=0"]
POINT = TrainConfig.load(None, [*TINY, 'attribute={name="obstacle", ranges={}}'], defaults_for("attribute"))  # at the default radius


def task(name, ranges=None, **params):
    attribute = {"name": name, "params": params}
    if ranges is not None:
        attribute["ranges"] = ranges
    return TaskSpec.from_dict({"robot": "ball2d", "attributes": [{"name": "reaching"}, attribute]})


def test_attributes_declare_the_ranges_of_their_task_parameters():
    assert ObstacleParams.train_ranges() == {"radius": TrainRange(0.05, 0.30)}
    assert DoorParams.train_ranges() == {
        "half_size": TrainRange(0.08, 0.25),
        "period": TrainRange(2.0, 8.0),
        "open_duration": TrainRange(0.8, 3.0),
    }
    assert SpeedLimitParams.train_ranges()["amplitude"] == TrainRange(0.0, 0.5, of="base")
    with pytest.raises(ValueError, match=r"low <= high, found \(2, 1\)"):
        TrainRange(2, 1)


def test_each_environment_draws_its_own_radius_at_each_episode_and_its_ball_has_that_size():
    env = BatchEnv(task("obstacle", "declared"), num_envs=16, seed=0)
    obs, _ = env.reset(seed=0)
    obstacle = env.attributes[1]
    first = obstacle.radius.copy()
    assert ((first >= 0.05) & (first <= 0.30)).all() and len(np.unique(first)) == 16
    ball = env.model.geom("obstacle/ball").id
    np.testing.assert_allclose(env.batch.expanded("geom_size")[:, ball, 0], first)
    np.testing.assert_allclose(env.batch.expanded("geom_rbound")[:, ball], first)
    np.testing.assert_allclose(obs["obstacle"][:, -1], first, rtol=1e-6)  # s_i carries the radius
    env.reset(seed=1)
    assert not np.allclose(obstacle.radius, first)


def test_contact_follows_each_environments_drawn_radius():
    env = BatchEnv(task("obstacle", {"radius": [0.1, 0.25]}), num_envs=2, seed=0)
    env.reset(seed=0)
    obstacle = env.attributes[1]
    obstacle.radius[:] = [0.1, 0.25]
    obstacle.scale_geom(env.sim, "ball", np.arange(2), obstacle.radius / obstacle.params.radius)
    # a ball 0.2 m (plus the end effector's radius, less 1 cm) away touches the larger ball only
    obstacle.pos[:] = env.sim.plane(env.robot.ee_pos + np.array([0.2 + env.robot.ee_radius - 0.01, 0.0, 0.0]))
    *_, info = env.step(np.zeros((2, 2)))
    assert info["violation"]["obstacle"].tolist() == [False, True]


def test_a_task_without_ranges_draws_nothing_and_keeps_one_model():
    env = BatchEnv(task("obstacle", radius=0.2), num_envs=4, seed=0)
    env.reset(seed=0)
    assert env.attributes[1].ranges == {}
    assert (env.attributes[1].radius == 0.2).all()
    assert env.batch.expanded("geom_size") is None


def test_a_fraction_range_follows_the_parameter_it_is_of_and_refused_draws_are_drawn_again():
    env = BatchEnv(task("speed_limit", "declared"), num_envs=64, seed=0)
    env.reset(seed=0)
    limit = env.attributes[1]
    assert ((limit.base >= 0.25) & (limit.base <= 1.0)).all()
    assert ((limit.amplitude >= 0) & (limit.amplitude <= 0.5 * limit.base + 1e-12)).all()
    env = BatchEnv(task("door", {"period": [2.0, 8.0], "open_duration": [0.8, 3.0]}), num_envs=64, seed=0)
    env.reset(seed=0)
    door = env.attributes[1]
    assert (door.open_duration < door.period).all()  # DoorParams refuses the others; they were drawn again
    assert (door.period < 3.0).any()


@pytest.mark.parametrize(
    ("ranges", "message"),
    [
        ({"jitter": [0.0, 0.1]}, r"ranges names 'jitter', expected a parameter declared with a TrainRange \(radius\)"),
        ({"radius": [0.3, 0.1]}, r"ranges.radius must be \[low, high\] with low <= high, found \[0.3, 0.1\]"),
        ({"radius": [-0.1, 0.2]}, r"the range of radius \(-0.1-0.2\).*greater than 0"),
    ],
)
def test_a_bad_range_is_one_line_naming_what_was_expected(ranges, message):
    with pytest.raises(InvalidParamsError, match=message) as caught:
        BatchEnv(task("obstacle", ranges), num_envs=2, seed=0)
    assert "\n" not in str(caught.value)


def test_a_checkpoint_keeps_the_draws_and_the_scaled_geoms():
    spec = task("obstacle", "declared")
    env = BatchEnv(spec, num_envs=4, seed=0)
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.full((4, 2), 0.3))
    arrays, facts = env.get_state()
    other = BatchEnv(spec, num_envs=4, seed=5)
    other.reset(seed=5)
    other.set_state(arrays, facts)
    np.testing.assert_array_equal(other.attributes[1].radius, env.attributes[1].radius)
    rng = np.random.default_rng(0)
    for _ in range(60):  # through resets, which draw again from the restored generator
        action = rng.uniform(-1, 1, (4, 2))
        a, b = env.step(action), other.step(action)
        np.testing.assert_array_equal(a[0]["obstacle"], b[0]["obstacle"])
        np.testing.assert_array_equal(a[1], b[1])


@pytest.fixture(scope="module")
def base_file(tmp_path_factory):
    root = tmp_path_factory.mktemp("ranges")
    train_base(TrainConfig.load(None, TINY, defaults_for("base")), root / "base", progress=False)
    return root / "base" / "module.safetensors"


def test_a_module_records_the_ranges_it_was_trained_over(base_file, tmp_path):
    config = TrainConfig.load(None, [*TINY, 'attribute={name="obstacle", ranges={radius=[0.1, 0.2]}}'], defaults_for("attribute"))
    train_attribute(config, base_file, tmp_path / "ranged", progress=False)
    module = PolicyModule.load(tmp_path / "ranged" / "module.safetensors")
    assert module.meta.train_ranges == {"radius": RangeRecord(low=0.1, high=0.2)}
    point = train_attribute(POINT, base_file, progress=False)
    assert point.module.meta.train_ranges == {}
    default = train_attribute(
        TrainConfig.load(None, [*TINY, 'attribute={name="obstacle"}'], defaults_for("attribute")), base_file, progress=False
    )
    assert default.module.meta.train_ranges == {"radius": RangeRecord(low=0.05, high=0.30)}  # no ranges said: the declared ones


def _assembled(base, module, spec, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assemble(base, [module], spec, **kw)
    return [str(w.message) for w in caught if issubclass(w.category, OutsideRangeWarning)]


def test_assembling_outside_a_modules_training_range_warns_and_strict_refuses(base_file, tmp_path):
    base = PolicyModule.load(base_file)
    config = TrainConfig.load(None, [*TINY, 'attribute={name="obstacle", ranges={radius=[0.1, 0.2]}}'], defaults_for("attribute"))
    ranged = train_attribute(config, base_file, progress=False).module
    assert _assembled(base, ranged, task("obstacle", radius=0.12)) == []
    assert _assembled(base, ranged, task("obstacle", {"radius": [0.12, 0.18]})) == []
    (line,) = _assembled(base, ranged, task("obstacle", radius=0.25))
    assert line == "instance 'obstacle' has radius 0.25, outside the 0.1-0.2 its obstacle module was trained for"
    (line,) = _assembled(base, ranged, task("obstacle", "declared"))
    assert "radius 0.05-0.3, outside the 0.1-0.2" in line
    with pytest.raises(IncompatibleError, match=r"radius 0.25, outside the 0.1-0.2 .*\(strict\)"):
        assemble(base, [ranged], task("obstacle", radius=0.25), strict=True)


def test_a_module_file_from_before_ranges_holds_at_its_one_point(base_file):
    base = PolicyModule.load(base_file)
    point = train_attribute(POINT, base_file, progress=False)
    point.module.meta.train_ranges = None  # as an old file loads
    assert _assembled(base, point.module, task("obstacle")) == []
    (line,) = _assembled(base, point.module, task("obstacle", radius=0.12))
    assert line == "instance 'obstacle' has radius 0.12, outside the 0.15 its obstacle module was trained for"


def test_cli_warns_in_one_line_and_strict_exits_nonzero(base_file, tmp_path):
    point = train_attribute(POINT, base_file, tmp_path / "o", progress=False)
    assert point.module.meta.train_ranges == {}
    spec = tmp_path / "small.toml"
    task("obstacle", radius=0.12).save(spec)
    args = [
        sys.executable,
        "-m",
        "calnet_cli.main",
        "assemble",
        str(base_file),
        str(tmp_path / "o" / "module.safetensors"),
        "--task",
        str(spec),
    ]
    done = subprocess.run([*args, "--out", str(tmp_path / "c.safetensors")], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stderr.strip() == "warning: instance 'obstacle' has radius 0.12, outside the 0.15 its obstacle module was trained for"
    refused = subprocess.run([*args, "--out", str(tmp_path / "d.safetensors"), "--strict"], capture_output=True, text=True)
    assert refused.returncode == 2 and "Traceback" not in refused.stderr
    assert refused.stderr.startswith("error: instance 'obstacle' has radius 0.12") and not (tmp_path / "d.safetensors").exists()
    evaluated = subprocess.run(
        [sys.executable, "-m", "calnet_cli.main", "eval", str(tmp_path / "c.safetensors"), "--episodes", "2", "--strict"],
        capture_output=True,
        text=True,
    )
    assert evaluated.returncode == 2 and "outside the 0.15" in evaluated.stderr


def test_cli_training_keeps_the_configs_ranges(base_file, tmp_path):
    from typer.testing import CliRunner

    from calnet_cli.main import app

    config = tmp_path / "ranged.toml"
    config.write_text('[attribute]\nname = "obstacle"\nparams = { collision_penalty = 30 }\nranges = { radius = [0.1, 0.2] }\n')
    sets = [arg for item in TINY for arg in ("--set", item)]
    args = ["train", "attribute", "obstacle", "--on", str(base_file), "--config", str(config), "--out", str(tmp_path / "run"), "-q", *sets]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    meta = PolicyModule.load(tmp_path / "run" / "module.safetensors").meta
    assert meta.train_ranges == {"radius": RangeRecord(low=0.1, high=0.2)}
    assert meta.attribute_params["collision_penalty"] == 30


MODULES = Path(__file__).parents[1] / "examples" / "modules"


@pytest.mark.parametrize(
    ("attribute", "params"),
    [
        ("obstacle", {"radius": 0.05}),
        ("obstacle", {"radius": 0.30}),
        ("door", {"half_size": 0.25, "sees_size": True}),
        ("door", {"period": 2.0, "sees_size": True}),
        ("speed_limit", {"base": 1.0, "amplitude": 0.5}),
        ("speed_limit", {"period": 2.0}),
    ],
)
def test_the_range_trained_modules_hold_at_the_ends_of_their_ranges(attribute, params):
    """examples/modules/ranges (docs/results.md, "Modules over their parameter ranges"): clean success
    at least 85% at the ends of the declared ranges (measured 89.5-100% over 1,600 episodes)."""
    base = PolicyModule.load(MODULES / "ball2d_base.safetensors")
    module = PolicyModule.load(MODULES / "ranges" / f"ball2d_{attribute}.safetensors")
    assert set(module.meta.train_ranges) == set(get_registry().attribute(attribute).Params.train_ranges())
    spec = task(attribute, **params)
    with warnings.catch_warnings():
        warnings.simplefilter("error", OutsideRangeWarning)  # inside the module's ranges: no warning
        report = evaluate(assemble(base, [module], spec), spec, episodes=100, seed=7000)
    assert report.clean_success.rate >= 0.85, report.lines()


def test_the_module_trained_at_one_point_does_not_hold_at_the_end_of_the_obstacles_range():
    """The same check of the shipped obstacle module (trained at radius 0.15 alone) fails: it can fail."""
    base = PolicyModule.load(MODULES / "ball2d_base.safetensors")
    module = PolicyModule.load(MODULES / "ball2d_obstacle.safetensors")
    spec = task("obstacle", radius=0.30)
    with pytest.warns(OutsideRangeWarning, match="radius 0.3, outside the 0.15"):
        cascade = assemble(base, [module], spec)
    with pytest.warns(OutsideRangeWarning):  # evaluating it says so again
        assert evaluate(cascade, spec, episodes=100, seed=7000).clean_success.rate < 0.5


def test_a_configs_ranges_survive_its_run_folder_copy(tmp_path):
    """config.toml is what a resume reads: an explicit 'no ranges' must stay that, not become the default."""
    for ranges, expected in (("{}", {}), ('"declared"', "declared"), ("{ radius = [0.1, 0.2] }", {"radius": (0.1, 0.2)})):
        path = tmp_path / "c.toml"
        path.write_text(f'[attribute]\nname = "obstacle"\nranges = {ranges}\n')
        config = TrainConfig.load(path, None, defaults_for("attribute"))
        path.write_text(config.to_toml())
        assert TrainConfig.load(path, None, defaults_for("attribute")).attribute.ranges == expected
    path.write_text('[attribute]\nname = "obstacle"\n')
    assert TrainConfig.load(path, None, defaults_for("attribute")).attribute.ranges is None  # training takes it as declared
