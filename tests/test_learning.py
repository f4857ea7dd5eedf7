"""Training, module files, the assembler, evaluation and the learning CLI, at tiny budgets."""

import json
import subprocess
import sys

import numpy as np
import pytest
import safetensors.torch
import torch
from typer.testing import CliRunner

from calnet_cli.main import app
from calnet_core.cascade.assemble import assemble
from calnet_core.cascade.chain import Binding, Cascade, load_cascade
from calnet_core.cascade.evaluate import evaluate, wilson
from calnet_core.learn.config import TrainConfig, defaults_for
from calnet_core.learn.train import finetune, train_attribute, train_base, train_gym
from calnet_core.policy.module import PolicyModule
from calnet_core.tasks.task import TaskSpec
from calnet_core.util.errors import ConfigError, IncompatibleError, ModuleFileError

TINY = [
    "total_steps=256",
    "ppo.num_envs=8",
    "ppo.rollout_steps=16",
    "ppo.minibatch_size=64",
    "ppo.epochs=2",
    "curriculum.hold_iterations=0",
    "compensate.weight_ramp_steps=128",
    "checkpoint_every=1",
]
TWO_OBSTACLES = {
    "robot": "ball2d",
    "attributes": [
        {"name": "reaching"},
        {"name": "obstacle", "params": {"between_range": [0.25, 0.45]}},
        {"name": "obstacle", "params": {"between_range": [0.55, 0.75]}},
    ],
}
runner = CliRunner()


def tiny(kind="base", *extra):
    return TrainConfig.load(None, [*TINY, *extra], defaults_for(kind))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny base, then a tiny obstacle module on it: run folders and results."""
    root = tmp_path_factory.mktemp("runs")
    base = train_base(tiny("base"), root / "base", progress=False)
    base_file = root / "base" / "module.safetensors"
    before = safetensors.torch.load_file(base_file)
    obstacle = train_attribute(tiny("attribute", 'attribute={name="obstacle"}'), base_file, root / "obstacle", progress=False)
    return {"root": root, "base": base, "obstacle": obstacle, "base_file": base_file, "base_before": before}


@pytest.mark.slow
def test_run_folder_has_config_metrics_checkpoints_and_module(trained):
    run = trained["root"] / "obstacle"
    for name in ("config.toml", "metrics.jsonl", "metrics.csv", "module.safetensors", "cascade.safetensors"):
        assert (run / name).is_file(), name
    assert sorted(p.name for p in (run / "checkpoints").glob("*.safetensors")) == [
        "iter_00001.safetensors",
        "iter_00002.safetensors",
        "state_00001.safetensors",
        "state_00002.safetensors",
    ]
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2]
    for key in ("random_level", "weight", "episode_return" if rows[-1]["episodes"] else "episodes", "approx_kl"):
        assert key in rows[-1]
    assert rows[0]["weight"] == pytest.approx(0.1) and rows[1]["weight"] == pytest.approx(1.0)
    assert TrainConfig.load(run / "config.toml").attribute.name == "obstacle"


@pytest.mark.slow
def test_module_metadata_records_what_made_it(trained):
    meta = PolicyModule.load(trained["root"] / "obstacle" / "module.safetensors").meta
    assert meta.kind == "compensate" and meta.robot == "ball2d" and meta.control == "position"
    assert meta.attribute == "obstacle" and meta.attribute_params["radius"] == 0.15
    assert meta.state_fields[-3:] == [("obstacle_pos", 2), ("obstacle_rel", 2), ("obstacle_radius", 1)]
    assert meta.sees_prev_action and meta.action_size == 2 and meta.steps == 256 and meta.seed == 0
    assert set(meta.versions) >= {"calnet", "mujoco", "torch"}
    assert meta.provider.distribution == "calnet" and meta.provider.plugin
    assert meta.train_config["ppo"]["num_envs"] == 8 and meta.task["attributes"][1]["name"] == "obstacle"
    assert len(meta.normalization["mean"]) == meta.obs_size
    assert meta.random_level is not None


@pytest.mark.slow
def test_earlier_modules_stay_bit_identical(trained):
    after = trained["obstacle"].cascade.modules[0].tensors()
    before = trained["base_before"]
    assert before.keys() == after.keys()
    for k in before:
        assert torch.equal(before[k], after[k]), k
    reloaded = load_cascade(trained["root"] / "obstacle" / "cascade.safetensors").modules[0].tensors()
    for k in before:
        assert torch.equal(before[k], reloaded[k]), k


@pytest.mark.slow
def test_cascade_action_is_the_clipped_weighted_sum(trained):
    cascade = trained["obstacle"].cascade
    base, comp = cascade.modules
    rng = np.random.default_rng(0)
    obs = {
        k: rng.normal(size=(5, n)).astype(np.float32) * 3 for k, n in (("reaching", base.meta.obs_size), ("obstacle", comp.meta.obs_size))
    }
    a0 = base.act(torch.as_tensor(obs["reaching"])).clamp(-1, 1)
    ac = comp.act(torch.as_tensor(obs["obstacle"]), a0)
    expected = (a0 + comp.meta.weight * ac).clamp(-1, 1)
    torch.testing.assert_close(cascade.act(obs), expected)


@pytest.mark.slow
def test_zero_shot_assembly_binds_one_module_twice_and_evaluates(trained, tmp_path):
    task = TaskSpec.from_dict(TWO_OBSTACLES)
    cascade = assemble(trained["base"].module, [trained["obstacle"].module], task)
    assert [b.instance for b in cascade.bindings] == ["reaching", "obstacle_0", "obstacle_1"]
    assert [b.module for b in cascade.bindings] == [0, 1, 1] and len(cascade.modules) == 2
    cascade.save(tmp_path / "two.safetensors")
    loaded = load_cascade(tmp_path / "two.safetensors")
    obs = {
        "reaching": np.zeros((1, 12), np.float32),
        "obstacle_0": np.zeros((1, 13), np.float32),
        "obstacle_1": np.ones((1, 13), np.float32),
    }
    np.testing.assert_array_equal(loaded(obs), cascade(obs))
    report = evaluate(loaded, episodes=12, num_envs=4)
    assert report.episodes == 12
    assert set(report.violations) == {"obstacle_0", "obstacle_1"} and set(report.violations_by_attribute) == {"obstacle"}
    # an episode that touched either obstacle collided: the attribute's rate is their union
    each = [v.rate for v in report.violations.values()]
    assert max(each) <= report.violations_by_attribute["obstacle"].rate <= sum(each) + 1e-12
    assert report.clean_success.rate <= report.success.rate
    assert report.success.count == round(report.success.rate * report.episodes)
    assert evaluate(loaded, episodes=12, num_envs=4) == report  # deterministic actions, one seed: the same episodes


@pytest.mark.slow
def test_assembly_without_a_task_appends_one_instance_per_module(trained):
    cascade = assemble(trained["base"].module, [trained["obstacle"].module] * 2)
    assert [a.name for a in cascade.task.attributes] == ["reaching", "obstacle", "obstacle"]
    assert [b.instance for b in cascade.bindings] == ["reaching", "obstacle_0", "obstacle_1"]


def _with_meta(module, **changes):
    copy = PolicyModule(module.meta.model_copy(update=changes, deep=True))
    copy.load_state_dict(module.state_dict())
    return copy


@pytest.mark.slow
@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"robot": "arm2d"}, "expected robot 'ball2d' with position control, found 'arm2d'"),
        ({"control": "force"}, "found 'ball2d' with force control"),
        ({"attribute": "door"}, "no module was given for it"),
    ],
)
def test_assembler_refuses_modules_that_do_not_fit(trained, changes, message):
    bad = _with_meta(trained["obstacle"].module, **changes)
    with pytest.raises(IncompatibleError, match=message.replace("(", r"\(").replace(")", r"\)")):
        assemble(trained["base"].module, [bad], TaskSpec.from_dict(TWO_OBSTACLES))


@pytest.mark.slow
def test_assembler_refuses_a_wrong_state_space(trained):
    meta = trained["obstacle"].module.meta
    bad = PolicyModule(meta.model_copy(update={"state_fields": [*meta.state_fields[:-1], ("obstacle_size", 1)]}))
    with pytest.raises(IncompatibleError, match="state space does not match 'obstacle_0'"):
        assemble(trained["base"].module, [bad], TaskSpec.from_dict(TWO_OBSTACLES))


@pytest.mark.slow
def test_assembler_refuses_unused_modules_and_wrong_order(trained):
    reaching_only = TaskSpec.from_dict({"robot": "ball2d", "attributes": [{"name": "reaching"}]})
    with pytest.raises(IncompatibleError, match="have no instance in the task"):
        assemble(trained["base"].module, [trained["obstacle"].module], reaching_only)
    with pytest.raises(IncompatibleError, match="must be a base module"):
        assemble(trained["obstacle"].module, [])


@pytest.mark.slow
def test_bad_module_files_give_one_line_errors(trained, tmp_path):
    good = (trained["root"] / "base" / "module.safetensors").read_bytes()
    cut = tmp_path / "cut.safetensors"
    cut.write_bytes(good[: len(good) // 2])
    text = tmp_path / "notes.safetensors"
    text.write_text("not a module\n")
    bare = tmp_path / "bare.safetensors"
    safetensors.torch.save_file({"x": torch.zeros(2)}, str(bare))
    edited = tmp_path / "edited.safetensors"
    tensors = safetensors.torch.load_file(trained["base_file"])
    tensors["policy.log_std"] = torch.zeros(5)
    with safetensors.safe_open(str(trained["base_file"]), "pt") as f:
        safetensors.torch.save_file(tensors, str(edited), metadata=f.metadata())
    for path, message in [
        (cut, "truncated"),
        (text, "expected a safetensors file"),
        (bare, "without calnet metadata"),
        (edited, "has shape \\[5\\], its metadata declares \\[2\\]"),
        (tmp_path / "missing.safetensors", "no such module file"),
    ]:
        with pytest.raises(ModuleFileError, match=message):
            load_cascade(path)
    with pytest.raises(ModuleFileError, match="compensate module"):
        load_cascade(trained["root"] / "obstacle" / "module.safetensors")


@pytest.mark.slow
def test_same_seed_same_weights_other_seed_other_weights():
    runs = [train_base(tiny("base", f"seed={s}"), progress=False).module.tensors() for s in (3, 3, 4)]
    for k in runs[0]:
        assert torch.equal(runs[0][k], runs[1][k]), k
    assert any(not torch.equal(runs[0][k], runs[2][k]) for k in runs[0] if "count" not in k)


@pytest.mark.slow
def test_state_only_compensate_network_has_no_action_input(trained):
    result = train_attribute(
        tiny("attribute", 'attribute={name="obstacle"}', "compensate.sees_prev_action=false"), trained["base_file"], progress=False
    )
    meta = result.module.meta
    assert not meta.sees_prev_action and meta.policy_input_size == meta.obs_size
    assert result.module.policy.mean[0].in_features == meta.obs_size


@pytest.mark.slow
def test_reverse_curriculum_starts_episodes_around_the_target(tmp_path):
    """Not only recorded: at random level 0.05 around the target nearly every first episode
    reaches it at once, while from around home none does within the same steps."""
    quick = ["ppo.rollout_steps=32", "total_steps=512", "curriculum.initial_level=0.05"]
    reverse = train_base(tiny("base", 'curriculum.init_mode="reverse"', *quick), tmp_path, progress=False)
    forward = train_base(tiny("base", *quick), progress=False)
    assert reverse.module.meta.init_mode == "reverse"
    assert reverse.metrics[0]["success_rate"] > 0.8 and reverse.metrics[0]["episode_length"] < 10
    assert all(r.get("success_rate", 0.0) < 0.2 for r in forward.metrics)


@pytest.mark.slow
def test_finetune_changes_only_the_last_module(trained, tmp_path):
    path = trained["root"] / "obstacle" / "cascade.safetensors"
    before = load_cascade(path)
    result = finetune(tiny("finetune"), path, tmp_path, progress=False)
    after = result.cascade
    for k, t in before.modules[0].tensors().items():
        assert torch.equal(t, after.modules[0].tensors()[k])
    changed = [k for k, t in before.modules[1].tensors().items() if not torch.equal(t, after.modules[1].tensors()[k])]
    assert any(k.startswith("policy.") for k in changed)
    assert after.modules[1].meta.weight == before.modules[1].meta.weight


@pytest.mark.slow
def test_plain_ppo_on_a_gymnasium_id(tmp_path):
    cfg = TrainConfig.load(None, [*TINY, 'env_id="Pendulum-v1"'], defaults_for("ppo"))
    result = train_gym(cfg, tmp_path, progress=False)
    meta = PolicyModule.load(tmp_path / "module.safetensors").meta
    assert meta.env_id == "Pendulum-v1" and meta.action_low == [-2.0] and meta.task is None
    assert result.metrics[-1]["steps"] == 256
    r = runner.invoke(app, ["eval", str(tmp_path / "module.safetensors"), "--episodes", "2", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["mean"] < 0  # Pendulum's rewards are costs


def test_config_errors_are_one_line(tmp_path):
    with pytest.raises(ConfigError, match="ppo.learning_rat"):
        TrainConfig.load(None, ["ppo.learning_rat=1"])
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        TrainConfig.load(None, ["total_steps"])
    bad = tmp_path / "bad.toml"
    bad.write_text("[ppo\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        TrainConfig.load(bad)


def test_wilson_interval():
    low, high = wilson(95, 100)
    assert 0.88 < low < 0.90 and 0.97 < high < 0.99
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == pytest.approx(1.0)


# --- the CLI ---------------------------------------------------------------------------------
@pytest.mark.slow
def test_cli_train_assemble_eval_end_to_end(tmp_path):
    sets = [x for s in TINY for x in ("--set", s)]
    r = runner.invoke(app, ["train", "base", "--out", str(tmp_path / "base"), "--quiet", *sets])
    assert r.exit_code == 0, r.output
    r = runner.invoke(
        app,
        [
            "train",
            "attribute",
            "obstacle",
            "--on",
            str(tmp_path / "base" / "module.safetensors"),
            "--out",
            str(tmp_path / "obs"),
            "--quiet",
            "--param",
            "radius=0.12",
            *sets,
        ],
    )
    assert r.exit_code == 0, r.output
    assert PolicyModule.load(tmp_path / "obs" / "module.safetensors").meta.attribute_params["radius"] == 0.12
    task = tmp_path / "two.toml"
    TaskSpec.from_dict(TWO_OBSTACLES).save(task)
    r = runner.invoke(
        app,
        [
            "assemble",
            str(tmp_path / "base" / "module.safetensors"),
            str(tmp_path / "obs" / "module.safetensors"),
            "--task",
            str(task),
            "--out",
            str(tmp_path / "two.safetensors"),
        ],
    )
    assert r.exit_code == 0, r.output
    assert "obstacle_1" in r.output
    r = runner.invoke(app, ["eval", str(tmp_path / "two.safetensors"), "--episodes", "8", "--num-envs", "4", "--json"])
    assert r.exit_code == 0, r.output
    report = json.loads(r.output)
    assert report["episodes"] == 8 and set(report["violations"]) == {"obstacle_0", "obstacle_1"}
    r = runner.invoke(app, ["plot", str(tmp_path / "base"), str(tmp_path / "obs"), "--out", str(tmp_path / "p.png")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "p.png").stat().st_size > 10_000


@pytest.mark.slow
def test_cli_trains_a_module_on_a_cascade_of_modules(tmp_path):
    """The paper's sequential training: the next module on the cascade of the base and an earlier
    module. The earlier module's recorded params hold a None (the obstacle's position), which TOML
    cannot write; the run's config.toml leaves it out and reads back as the same config."""
    cascade = tmp_path / "base_obstacle.safetensors"
    r = runner.invoke(
        app, ["assemble", "examples/modules/ball2d_base.safetensors", "examples/modules/ball2d_obstacle.safetensors", "--out", str(cascade)]
    )
    assert r.exit_code == 0, r.output
    sets = [x for s in TINY for x in ("--set", s)]
    r = runner.invoke(app, ["train", "attribute", "door", "--on", str(cascade), "--out", str(tmp_path / "door"), "--quiet", *sets])
    assert r.exit_code == 0, r.output
    trained = load_cascade(tmp_path / "door" / "cascade.safetensors")
    assert [b.instance for b in trained.bindings] == ["reaching", "obstacle", "door"]
    written = TrainConfig.load(tmp_path / "door" / "config.toml")
    assert [a.name for a in written.task.attributes] == ["reaching", "obstacle", "door"]
    assert written.task.attributes[1].params.get("position") is None


def _calnet(*args):
    return subprocess.run([sys.executable, "-m", "calnet_cli.main", *args], capture_output=True, text=True)


@pytest.mark.slow
def test_cli_bad_input_is_one_line_and_overwrites_nothing(trained, tmp_path):
    base = str(trained["base_file"])
    out = tmp_path / "keep.safetensors"
    out.write_bytes(b"precious")
    arm = tmp_path / "arm.toml"
    TaskSpec.from_dict({"robot": "arm2d", "attributes": [{"name": "reaching"}, {"name": "obstacle"}]}).save(arm)
    cut = tmp_path / "cut.safetensors"
    cut.write_bytes(trained["base_file"].read_bytes()[:100])
    unknown = tmp_path / "unknown.toml"
    unknown.write_text('robot = "ball2d"\n[[attributes]]\nname = "reaching"\n[[attributes]]\nname = "obstacles"\n')
    cases = [
        (["eval", base, "--task", str(unknown)], "unknown attribute 'obstacles'"),
        (
            [
                "assemble",
                base,
                str(trained["root"] / "obstacle" / "module.safetensors"),
                "--task",
                str(arm),
                "--out",
                str(tmp_path / "new.safetensors"),
            ],
            "expected robot 'arm2d'",
        ),
        (["assemble", base, "--out", str(out)], "exists"),
        (["eval", str(cut)], "truncated"),
        (["eval", base, "--task", str(arm)], "expected robot 'arm2d'"),
        (["train", "attribute", "obstacel", "--on", base, "--out", str(tmp_path / "r")], "Did you mean 'obstacle'"),
        (["train", "base", "--set", "ppo.epochs=0", "--out", str(tmp_path / "r2")], "ppo.epochs"),
    ]
    for args, message in cases:
        proc = _calnet(*args)
        assert proc.returncode == 2, (args, proc.stderr)
        assert message in proc.stderr, (args, proc.stderr)
        assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert out.read_bytes() == b"precious"
    assert not (tmp_path / "new.safetensors").exists() and not (tmp_path / "r").exists()


@pytest.mark.slow
def test_demo_quick_writes_the_report(tmp_path):
    r = runner.invoke(app, ["demo", "--quick", "--quiet", "--out", str(tmp_path / "demo")])
    assert r.exit_code == 0, r.output
    report = (tmp_path / "demo" / "report.md").read_text()
    assert "zero-shot" in report and "training.png" in report
    assert (tmp_path / "demo" / "training.png").is_file()
    assert (tmp_path / "demo" / "two_obstacles.mp4").stat().st_size > 1000
    data = json.loads((tmp_path / "demo" / "report.json").read_text())
    assert data["reports"]["base + obstacle x2, two obstacles (zero-shot)"]["episodes"] == 20


@pytest.mark.slow
def test_a_cascade_of_modules_with_mismatched_bindings_is_refused(trained):
    c = trained["obstacle"].cascade
    with pytest.raises(IncompatibleError, match="position 1 of a cascade takes a compensate module"):
        from calnet_core.cascade.chain import validate
        from calnet_core.tasks.compose import compose

        validate(Cascade(c.task, c.modules, [Binding(0, "reaching"), Binding(0, "obstacle")]), compose(c.task))


@pytest.mark.slow
def test_baseline_ppo_on_a_whole_task_with_reverse_curriculum(tmp_path):
    from calnet_core.learn.train import train_flat

    task = TaskSpec.from_dict({"robot": "ball2d", "attributes": [{"name": "reaching"}, {"name": "obstacle"}]})
    cfg = tiny("base", 'curriculum.init_mode="reverse"').model_copy(update={"task": task})
    result = train_flat(cfg, tmp_path, progress=False)
    meta = result.module.meta
    assert meta.instance == "all" and meta.obs_size == 12 + 13 and meta.init_mode == "reverse"
    assert meta.state_fields[0] == ("reaching.qpos", 2) and meta.state_fields[-1] == ("obstacle.obstacle_radius", 1)
    assert "random_level" in result.metrics[-1]
    with pytest.raises(ModuleFileError, match="monolithic PPO policy"):
        load_cascade(tmp_path / "module.safetensors")
    from calnet_core.cascade.chain import load_policy

    report = evaluate(load_policy(tmp_path / "module.safetensors"), episodes=4, num_envs=2)
    assert report.episodes == 4 and "obstacle" in report.violations
    with pytest.raises(IncompatibleError, match="inputs do not match the task"):
        evaluate(load_policy(tmp_path / "module.safetensors"), TaskSpec.from_dict(TWO_OBSTACLES), episodes=2)


@pytest.mark.slow
def test_cli_train_ppo_needs_exactly_one_of_env_and_task():
    r = runner.invoke(app, ["train", "ppo"])
    assert r.exit_code == 2 and "exactly one of --env" in r.output


@pytest.mark.slow
def test_attribute_training_on_an_explicit_task(trained):
    sparse = TaskSpec.from_dict(
        {
            "robot": "ball2d",
            "attributes": [{"name": "reaching", "params": {"success_reward": 5.0}}, {"name": "obstacle", "params": {"radius": 0.1}}],
        }
    )
    cfg = tiny("attribute", 'attribute={name="obstacle"}').model_copy(update={"task": sparse})
    result = train_attribute(cfg, trained["base_file"], progress=False)
    meta = result.module.meta
    assert meta.attribute_params["radius"] == 0.1 and meta.task["attributes"][0]["params"]["success_reward"] == 5.0
    wrong = TaskSpec.from_dict({"robot": "ball2d", "attributes": [{"name": "reaching", "id": "goal"}, {"name": "obstacle"}]})
    with pytest.raises(IncompatibleError, match="must start with the cascade's instances"):
        train_attribute(cfg.model_copy(update={"task": wrong}), trained["base_file"], progress=False)
    with pytest.raises(ConfigError, match="expected 'door'"):
        train_attribute(
            tiny("attribute", 'attribute={name="door"}').model_copy(update={"task": sparse}), trained["base_file"], progress=False
        )


def test_shipped_modules_still_solve_their_tasks():
    """The modules in examples/modules (made by examples/reproduce_results.sh) against the
    environments as they are now: a change to the robots or attributes that breaks them shows here."""
    from pathlib import Path

    root = Path(__file__).parent.parent / "examples"
    base = PolicyModule.load(root / "modules" / "ball2d_base.safetensors")
    obstacle = PolicyModule.load(root / "modules" / "ball2d_obstacle.safetensors")
    reach = evaluate(Cascade.of_base(base), episodes=100)
    assert reach.success.rate >= 0.95
    one = evaluate(assemble(base, [obstacle], TaskSpec.load(root / "tasks" / "ball2d_obstacle.toml")), episodes=100)
    assert one.success.rate >= 0.9 and one.violations_by_attribute["obstacle"].rate <= 0.1
    two = evaluate(assemble(base, [obstacle], TaskSpec.load(root / "tasks" / "ball2d_two_obstacles.toml")), episodes=100)
    assert two.clean_success.rate >= 0.8


SHIPPED_ATTRIBUTE_MODULES = [  # (base, module) in examples/modules; docs/results.md has their 400-episode numbers
    *[("ball2d_base", f"ball2d_{a}") for a in ("obstacle", "door", "speed_limit", "force_disturbance")],
    *[("ball2d_force_base", f"ball2d_force_{a}") for a in ("obstacle", "door", "speed_limit", "force_disturbance")],
    *[(f"{arm}_base", f"{arm}_{a}") for arm in ("arm2d", "arm3d") for a in ("speed_limit", "force_disturbance")],
    ("arm3d_base", "arm3d_door"),
    *[("arm2d_force_base", f"arm2d_force_{a}") for a in ("obstacle", "speed_limit", "force_disturbance")],
    *[("arm3d_force_base", f"arm3d_force_{a}") for a in ("door", "speed_limit", "force_disturbance")],
]


@pytest.mark.parametrize(("base_name", "module_name"), SHIPPED_ATTRIBUTE_MODULES)
def test_each_shipped_attribute_module_solves_its_task(base_name, module_name):
    """Issue 11: every shipped module, on its own task (its base's plus its attribute), clean at
    least 80% over 60 episodes and far above the base alone where the attribute can be violated."""
    from pathlib import Path

    root = Path(__file__).parent.parent / "examples" / "modules"
    base, module = (PolicyModule.load(root / f"{n}.safetensors") for n in (base_name, module_name))
    assert (module.meta.robot, module.meta.control) == (base.meta.robot, base.meta.control)
    cascade = assemble(base, [module])
    with_module = evaluate(cascade, episodes=60, seed=1000, random_level=1.0)
    base_alone = evaluate(Cascade.of_base(base), cascade.task, episodes=60, seed=1000, random_level=1.0)
    assert with_module.clean_success.rate >= 0.8
    if base_alone.violations_by_attribute:  # the force disturbance has no violation: the base already reaches
        assert with_module.clean_success.rate >= base_alone.clean_success.rate + 0.3


BELOW_TARGET_MODULES = [
    ("arm2d_base", "arm2d_obstacle"),
    ("arm2d_base", "arm2d_door"),
    ("arm2d_force_base", "arm2d_force_door"),
    ("arm3d_base", "arm3d_obstacle"),
    ("arm3d_force_base", "arm3d_force_obstacle"),
]


@pytest.mark.parametrize(("base_name", "module_name"), BELOW_TARGET_MODULES)
def test_each_below_target_module_still_beats_its_base(base_name, module_name):
    """Issue 11's cells that miss the target ship their best module (examples/modules/below_target):
    each on its own task at least 10 points of clean success above the base alone (60 episodes)."""
    from pathlib import Path

    root = Path(__file__).parent.parent / "examples" / "modules"
    base = PolicyModule.load(root / f"{base_name}.safetensors")
    module = PolicyModule.load(root / "below_target" / f"{module_name}.safetensors")
    cascade = assemble(base, [module])
    with_module = evaluate(cascade, episodes=60, seed=1000, random_level=1.0)
    base_alone = evaluate(Cascade.of_base(base), cascade.task, episodes=60, seed=1000, random_level=1.0)
    assert with_module.clean_success.rate >= base_alone.clean_success.rate + 0.1


def test_shipped_modules_compose_across_attributes():
    """Issue 7: different attributes keep their protection in one cascade. The modules shipped
    before the gate failed the first and last checks (obstacle > speed limit: 19% collisions; three
    obstacles: 60% clean success), those before the speed limit's margin the second (the force
    disturbance with the speed limit: 42.5% clean success, 57.5% over the limit), and the
    evaluation before this release the third and fourth."""
    from pathlib import Path

    from calnet_core.apps.composition import ModuleSet, composition_task

    modules = ModuleSet.from_pattern(
        "shipped",
        str(Path(__file__).parent.parent / "examples" / "modules" / "ball2d_{attr}.safetensors"),
        ("obstacle", "door", "speed_limit", "force_disturbance"),
    )
    names = ("obstacle", "speed_limit")
    mixed = evaluate(modules.cascade(names, composition_task(names)), episodes=100)
    assert mixed.clean_success.rate >= 0.8
    assert mixed.violations["obstacle"].rate <= 0.12 and mixed.violations["speed_limit"].rate <= 0.12
    names = ("speed_limit", "force_disturbance")
    pushed = evaluate(modules.cascade(names, composition_task(names), order="auto"), episodes=100)
    assert pushed.clean_success.rate >= 0.9 and pushed.violations["speed_limit"].rate <= 0.1
    # before a cascade skipped the module of an obstacle with no place in the episode, and before
    # the door stopped closing on a robot starting in the doorway: 83.5% clean, 16% door hits
    names = ("obstacle", "door")
    bent = evaluate(modules.cascade(names, composition_task(names), order="auto"), episodes=200)
    assert bent.clean_success.rate >= 0.86 and bent.violations["door"].rate <= 0.13
    names = ("obstacle",) * 3  # 77% before
    three = evaluate(modules.cascade(names, composition_task(names)), episodes=200)
    assert three.clean_success.rate >= 0.8


@pytest.mark.slow
def test_finetune_a_cascade_on_another_task_rebinds_and_refits(trained, tmp_path):
    two = assemble(
        trained["base"].module, [trained["obstacle"].module, _with_meta(trained["obstacle"].module)], TaskSpec.from_dict(TWO_OBSTACLES)
    )
    two.save(tmp_path / "two.safetensors")
    result = finetune(tiny("finetune"), tmp_path / "two.safetensors", tmp_path / "run", progress=False)
    meta = result.module.meta
    assert meta.instance == "obstacle_1" and meta.value_inputs == ["reaching", "obstacle_0", "obstacle_1"]
    assert meta.task["attributes"][2]["id"] == "obstacle_1"
    arm = TaskSpec.from_dict({"robot": "arm2d", "attributes": [{"name": "reaching"}, {"name": "obstacle"}]})
    with pytest.raises(IncompatibleError, match="expected robot 'arm2d'"):
        finetune(tiny("finetune").model_copy(update={"task": arm}), tmp_path / "two.safetensors", progress=False)


@pytest.mark.slow
def test_a_curriculum_on_a_gymnasium_id_is_refused_not_ignored():
    cfg = TrainConfig.load(None, ["env_id=InvertedPendulum-v5", "curriculum.enabled=true"], defaults_for("ppo"))
    with pytest.raises(ConfigError, match="expected curriculum.enabled = false"):
        train_gym(cfg, progress=False)
    from calnet_core.learn.sources import GymSource

    source = GymSource("InvertedPendulum-v5", 2)
    source.set_random_level(1.0)  # the terminal level is every Gymnasium env's own
    with pytest.raises(ConfigError, match="a curriculum needs a calnet task"):
        source.set_random_level(0.3)
    source.close()


@pytest.mark.slow
def test_overlapped_collection_is_deterministic_and_keeps_the_collectors_normalizer():
    def run():
        cfg = TrainConfig.load(None, [*TINY, "total_steps=512", "ppo.overlap=true", "checkpoint_every=0"], defaults_for("base"))
        return train_base(cfg, progress=False)

    a, b = run(), run()
    for name, tensor in a.module.tensors().items():
        assert torch.equal(tensor, b.module.tensors()[name]), name
    assert float(a.module.obs_norm.count) == pytest.approx(512, abs=1e-3)  # every collected step, synced back
    assert [r["iteration"] for r in a.metrics] == [1, 2, 3, 4] and a.module.meta.steps == 512
    sync = train_base(TrainConfig.load(None, [*TINY, "total_steps=512", "checkpoint_every=0"], defaults_for("base")), progress=False)
    assert not torch.equal(sync.module.policy.mean[0].weight, a.module.policy.mean[0].weight)  # its own noise, one update behind


@pytest.mark.slow
def test_overlapped_checkpoints_and_evaluations_hold_the_normalizer_of_the_rollout_learned_from(tmp_path):
    """While the learner checkpoints or evaluates, the collector is already stepping the next
    rollout; what is saved and evaluated must not depend on how far it has got."""

    def run(name):
        cfg = TrainConfig.load(
            None,
            [*TINY, "total_steps=1024", "ppo.overlap=true", "checkpoint_every=2", "eval.every=256", "eval.episodes=4"],
            defaults_for("base"),
        )
        result = train_base(cfg, tmp_path / name, progress=False)
        return result, sorted((tmp_path / name / "checkpoints").glob("iter_*.safetensors"))

    (a, a_files), (b, _) = run("a"), run("b")
    assert len(a_files) == 4
    for path in a_files:
        module = PolicyModule.load(path)
        assert float(module.obs_norm.count) == pytest.approx(module.meta.steps, abs=1e-3), path.name
        other = PolicyModule.load(tmp_path / "b" / "checkpoints" / path.name).tensors()
        assert module.tensors().keys() == other.keys()
        for name, tensor in module.tensors().items():
            assert torch.equal(tensor, other[name]), (path.name, name)
    evals = [[r["eval_success"] for r in result.metrics if "eval_success" in r] for result in (a, b)]
    assert len(evals[0]) == 4 and evals[0] == evals[1]


@pytest.mark.slow
def test_ppo_with_scaled_rewards_learns_reaching():
    cfg = TrainConfig.load(
        None,
        [
            "curriculum.enabled=false",
            "checkpoint_every=0",
            "ppo.num_envs=16",
            "ppo.rollout_steps=32",
            "ppo.minibatch_size=256",
            "total_steps=49152",
            "ppo.lr_schedule='constant'",
            "ppo.normalize_rewards=true",
        ],
        defaults_for("base"),
    )
    late = [row["success_rate"] for row in train_base(cfg, progress=False).metrics[-10:] if "success_rate" in row]
    assert late and sum(late) / len(late) >= 0.8, late
