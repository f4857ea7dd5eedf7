"""Every code block of the plugin guide runs: its attributes register, compose and step, its config
validates, and its commands train, plot, evaluate and assemble (with a small step budget)."""

import re
import shlex
import tomllib
import types
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from calnet_cli.main import app
from calnet_core import BatchEnv, TaskSpec
from calnet_core.learn.config import TrainConfig, defaults_for
from calnet_core.tasks.registry import load_registry

ROOT = Path(__file__).parents[1]
GUIDE = ROOT / "docs" / "plugins.md"
SMALL = [
    "-q",
    "-s",
    "total_steps=4096",
    "-s",
    "min_steps=4096",
    "-s",
    "ppo.num_envs=16",
    "-s",
    "ppo.rollout_steps=32",
    "-s",
    "ppo.minibatch_size=256",
    "-s",
    "compensate.weight_ramp_steps=1024",
    "-s",
    "checkpoint_every=0",
]


def blocks(lang):
    return re.findall(rf"```{lang}\n(.*?)```", GUIDE.read_text(), flags=re.S)


@pytest.fixture(scope="module")
def registry():
    plugins = []
    for k, source in enumerate(blocks("python")):
        module = types.ModuleType(f"guide_plugin_{k}")
        exec(compile(source, str(GUIDE), "exec"), module.__dict__)
        plugins.append((f"guide_{k}", module))
    registry = load_registry(extra_plugins=plugins)
    assert registry.broken == []
    assert {"ceiling", "wall"} <= set(registry.attributes)
    return registry


def test_every_python_block_is_a_plugin_that_states_its_api(registry):
    sources = blocks("python")
    assert len(sources) == 2
    assert all('CALNET_PLUGIN_API = "1.2"' in source for source in sources)


def test_the_ceiling_attribute_composes_and_steps(registry):
    task_toml = [b for b in blocks("toml") if 'name = "ceiling"' in b][0]
    env = BatchEnv(TaskSpec.from_dict(tomllib.loads(task_toml)), num_envs=8, seed=0, registry=registry)
    obs, _ = env.reset()
    np.testing.assert_allclose(obs["ceiling"][:, -1], 0.4 - env.robot.ee_pos[:, 2], rtol=1e-5)
    above = 0
    rng = np.random.default_rng(0)
    for _ in range(50):
        _, reward, _, _, info = env.step(rng.uniform(-1, 1, (8, 3)))
        np.testing.assert_allclose(reward, sum(info["reward_terms"].values()))
        above += info["violation"]["ceiling"].sum()
    assert above > 0


def test_the_wall_stands_across_the_way_turned_and_is_hit(registry):
    task_toml = [b for b in blocks("toml") if 'name = "wall"' in b and "[[attributes]]" in b][0]
    env = BatchEnv(TaskSpec.from_dict(tomllib.loads(task_toml)), num_envs=16, seed=0, registry=registry)
    obs, _ = env.reset()
    wall = env.attributes[1]
    assert obs["wall"].shape == (16, 8 + 7)
    middle = env.sim.plane(env.sim.start + 0.5 * (env.sim.goal - env.sim.start))
    shift = np.linalg.norm(wall.pos - middle, axis=1)
    assert (shift <= wall.params.offset + 1e-9).all() and shift.max() > 0.05  # halfway, shifted along itself
    assert np.ptp(wall.quat[:, 3]) > 0.1  # each environment's wall has its own angle
    hits = 0
    for _ in range(60):  # head straight for the target: the wall is in the way
        delta = obs["reaching"][:, -2:]
        obs, _, _, _, info = env.step(np.clip(5 * delta, -1, 1))
        hits += info["violation"]["wall"].sum()
    assert hits > 0
    from calnet_core.util.errors import IncompatibleError

    spatial = TaskSpec.from_dict({**tomllib.loads(task_toml), "robot": "arm3d"})
    with pytest.raises(IncompatibleError, match="wall needs a planar robot"):
        BatchEnv(spatial, num_envs=1, registry=registry)


def test_the_walls_length_is_drawn_per_environment_and_its_slab_follows(registry):
    task_toml = [b for b in blocks("toml") if 'name = "wall"' in b and "[[attributes]]" in b][0]
    data = tomllib.loads(task_toml)
    data["attributes"][1]["ranges"] = "declared"
    env = BatchEnv(TaskSpec.from_dict(data), num_envs=16, seed=0, registry=registry)
    obs, _ = env.reset()
    wall = env.attributes[1]
    assert ((wall.half_length >= 0.08) & (wall.half_length <= 0.2)).all() and np.ptp(wall.half_length) > 0.05
    slab = env.model.geom("wall/slab").id
    sizes = env.batch.expanded("geom_size")[:, slab]
    np.testing.assert_allclose(sizes[:, 1], wall.half_length)  # the length alone
    np.testing.assert_allclose(sizes[:, 0], wall.params.half_thickness)
    np.testing.assert_allclose(obs["wall"][:, -1], wall.half_length, rtol=1e-6)


def test_the_entry_point_tables_parse():
    tables = [tomllib.loads(b) for b in blocks("toml") if "entry-points" in b]
    assert tables
    for table in tables:
        (target,) = table["project"]["entry-points"]["calnet"].values()
        assert re.fullmatch(r"[a-z_]+(\.[a-z_]+)+", target)  # a module path, the plugin object


@pytest.mark.slow
def test_the_config_and_the_commands_run(registry, tmp_path, monkeypatch):
    (config,) = [b for b in blocks("toml") if "[attribute]" in b]
    TrainConfig.load(None, None, {**defaults_for("attribute"), **tomllib.loads(config)})  # validates whole
    (tmp_path / "wall.toml").write_text(config)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("calnet_core.tasks.registry._REGISTRY", registry)
    commands = [line for b in blocks("bash") for line in b.splitlines() if line.startswith("calnet ")]
    assert [c.split()[1] for c in commands] == ["train", "plot", "eval", "assemble", "eval"]
    for command in commands:
        args = shlex.split(command.replace("examples/", f"{ROOT}/examples/"))[1:]
        if args[0] == "train":
            args += SMALL
        if args[0] == "eval":
            args += ["--episodes", "10", "--num-envs", "10"]
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 0, f"{command}: {result.output}"
    assert (tmp_path / "wall_training.png").stat().st_size > 1000
    assert (tmp_path / "wall_obstacle.safetensors").is_file()


@pytest.mark.parametrize("path", sorted((ROOT / "examples" / "configs").glob("*.toml")), ids=lambda p: p.name)
def test_every_example_config_validates(path):
    """The configs the docs cite load as they are (a renamed field would break a documented command)."""
    kind = "attribute" if "attribute" in tomllib.loads(path.read_text()) else "base"
    config = TrainConfig.load(path, None, defaults_for(kind))
    assert (config.attribute is not None) == (kind == "attribute")
