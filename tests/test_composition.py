"""Composition: the gate, perturbed previous actions, the penalty options, the composition matrix."""

import itertools
from pathlib import Path

import numpy as np
import pytest
import torch
from ppo_oracle import ppo_update

from calnet_core.apps.composition import Cell, ModuleSet, alone_rates, composition_task, composition_tasks, meets_targets
from calnet_core.cascade.evaluate import EvalReport, Mean, Rate
from calnet_core.learn.config import CompensateConfig, TrainConfig
from calnet_core.learn.perturbation import PrevActionPerturbation
from calnet_core.learn.ppo import PPOConfig, Rollout
from calnet_core.policy.module import PolicyModule
from calnet_core.policy.nets import GaussianPolicy, NetConfig, ValueNet


def test_gated_policy_mean_is_the_gate_times_the_mlp_and_the_gate_sees_the_state_only():
    torch.manual_seed(0)
    policy = GaussianPolicy(5 + 2, 2, NetConfig(gate=True, out_init_scale=1.0), gate_inputs=5)
    x = torch.randn(8, 7)
    mean, gate = policy.mean_and_gate(x)
    assert gate.shape == (8, 1) and bool(((gate > 0) & (gate < 1)).all())
    torch.testing.assert_close(mean, gate * policy.mean(x))
    other_prev = x.clone()
    other_prev[:, 5:] = torch.randn(8, 2) * 5
    torch.testing.assert_close(policy.gate_value(other_prev), gate)  # a_{i-1} does not open or close it
    assert not torch.allclose(policy.mean_and_gate(other_prev)[0], mean)
    assert GaussianPolicy(7, 2, NetConfig()).gate_value(x) is None


def test_gate_sparsity_closes_the_gate_when_nothing_pays_for_it():
    torch.manual_seed(0)
    net = NetConfig(gate=True)
    policy, value = GaussianPolicy(4, 2, net, gate_inputs=4), ValueNet(4, net)
    cfg = PPOConfig(num_envs=8, rollout_steps=32, minibatch_size=64, epochs=4, learning_rate=1e-2)
    rollout = Rollout.empty(32, 8, 4, 4, 2)
    rollout.policy_in.normal_()
    rollout.value_in.copy_(rollout.policy_in)
    with torch.no_grad():
        rollout.log_probs.copy_(policy.log_prob(rollout.policy_in, rollout.actions)[0])
    zeros = torch.zeros(32, 8)
    optimizer = torch.optim.Adam([*policy.parameters(), *value.parameters()], lr=cfg.learning_rate)
    with torch.no_grad():
        before = float(policy.gate_value(rollout.policy_in).mean())
    stats = ppo_update(policy, value, optimizer, rollout, zeros, zeros, cfg, torch.Generator().manual_seed(0), gate_sparsity=1.0)
    with torch.no_grad():
        after = float(policy.gate_value(rollout.policy_in).mean())
    assert 0.0 < stats["gate"] < 1.0
    assert after < before - 0.1


def test_output_l2_pulls_the_mean_action_to_zero_when_nothing_pays_for_it():
    torch.manual_seed(0)
    net = NetConfig(out_init_scale=1.0)
    policy, value = GaussianPolicy(4, 2, net), ValueNet(4, net)
    cfg = PPOConfig(num_envs=8, rollout_steps=32, minibatch_size=64, epochs=4, learning_rate=1e-2)
    rollout = Rollout.empty(32, 8, 4, 4, 2)
    rollout.policy_in.normal_()
    with torch.no_grad():
        rollout.log_probs.copy_(policy.log_prob(rollout.policy_in, rollout.actions)[0])
        before = float(policy(rollout.policy_in).norm(dim=-1).mean())
    zeros = torch.zeros(32, 8)
    optimizer = torch.optim.Adam([*policy.parameters(), *value.parameters()], lr=cfg.learning_rate)
    ppo_update(policy, value, optimizer, rollout, zeros, zeros, cfg, torch.Generator().manual_seed(0), output_l2=1.0)
    with torch.no_grad():
        after = float(policy(rollout.policy_in).norm(dim=-1).mean())
    assert after < 0.5 * before


def test_perturbation_is_seeded_and_leaves_unperturbed_episodes_alone():
    cfg = CompensateConfig(prev_noise=0.3, prev_noise_prob=0.5, prev_scale_min=0.5)
    a, b = (PrevActionPerturbation(cfg, 64, 2, seed=3) for _ in range(2))
    prev = torch.full((64, 2), 0.4)
    for _ in range(5):
        a.step()
        b.step()
    torch.testing.assert_close(a.apply(prev), b.apply(prev))
    out = a.apply(prev)
    assert 0 < a.active.sum() < 64
    torch.testing.assert_close(out[~a.active], prev[~a.active])
    assert not torch.allclose(out[a.active], prev[a.active])
    assert bool((out.abs() <= 1).all())
    rows = np.array([1, 5, 9])
    torch.testing.assert_close(a.apply(prev[rows], rows), out[rows])


@pytest.mark.parametrize("mode", ["chain", "input", "hidden"])
def test_perturbation_mode_decides_who_gets_the_perturbed_previous_action(mode):
    from calnet_core.learn.collector import Collector

    class Frozen:
        def act(self, obs):
            return torch.full((16, 2), 0.4)

    cfg = CompensateConfig(prev_noise=0.3, prev_noise_prob=1.0, prev_noise_mode=mode)
    collector = Collector.__new__(Collector)  # previous() needs only the frozen cascade and the perturbation
    collector.frozen, collector.mode = Frozen(), mode
    collector.perturb = PrevActionPerturbation(cfg, 16, 2, seed=0)
    seen, robot = collector.previous({})
    true, changed = torch.full((16, 2), 0.4), collector.perturb.apply(torch.full((16, 2), 0.4))
    assert not torch.allclose(changed, true)
    want = {"chain": (changed, changed), "input": (changed, true), "hidden": (true, changed)}[mode]
    torch.testing.assert_close(seen, want[0])
    torch.testing.assert_close(robot, want[1])


def test_perturbation_offset_is_a_stationary_correlated_process():
    cfg = CompensateConfig(prev_noise=0.3, prev_noise_corr=0.9, prev_noise_prob=1.0)
    p = PrevActionPerturbation(cfg, 4000, 2, seed=0)
    first = p.offset.copy()
    p.step()
    assert abs(p.offset.std() - 0.3) < 0.02  # stationary: the std stays at prev_noise
    corr = np.corrcoef(first.ravel(), p.offset.ravel())[0, 1]
    assert abs(corr - 0.9) < 0.03
    assert not PrevActionPerturbation(CompensateConfig(), 4, 2, seed=0).enabled


def test_a_module_sets_task_params_reach_every_instance_of_the_attribute():
    base = PolicyModule.load("examples/modules/ball2d_base.safetensors")
    tasks = ModuleSet("st", base, {}, task_params={"obstacle": {"sees_target": True}})
    task = tasks.task(("obstacle", "door", "obstacle"))
    params = [a.params for a in task.attributes[1:]]
    assert params[0]["sees_target"] and params[2]["sees_target"] and "sees_target" not in params[1]
    assert params[0]["clearance"] == 0.35 and params[0]["between_range"] != params[2]["between_range"]
    assert ModuleSet("plain", base, {}).task(("obstacle",)) == composition_task(("obstacle",))


def test_braking_is_the_part_of_the_output_against_the_previous_action():
    from calnet_core.learn.collector import braking

    prev = torch.tensor([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.6, 0.8]])
    out = torch.tensor([[-0.3, 0.0], [0.0, 0.5], [0.4, -0.2], [-1.0, 1.0], [-0.6, -0.8]])
    torch.testing.assert_close(braking(out, prev), torch.tensor([0.3, 0.0, 0.0, 0.0, 1.0]))


@pytest.mark.slow
def test_penalty_options_are_validated_and_the_schedule_is_followed():
    from calnet_core.learn.config import defaults_for
    from calnet_core.learn.train import train_attribute, train_base
    from calnet_core.util.errors import ConfigError

    with pytest.raises(ConfigError, match="penalty_on"):
        TrainConfig.load(None, ["compensate.penalty_on=everything"])
    with pytest.raises(ConfigError, match="prev_noise_corr"):
        TrainConfig.load(None, ["compensate.prev_noise_corr=1.0"])
    tiny = [
        "total_steps=512",
        "ppo.num_envs=8",
        "ppo.rollout_steps=16",
        "ppo.minibatch_size=64",
        "ppo.epochs=1",
        "curriculum.hold_iterations=0",
        "min_steps=512",
    ]
    base = train_base(TrainConfig.load(None, tiny, defaults_for("base")), progress=False)
    from calnet_core.cascade.chain import Cascade

    cfg = TrainConfig.load(
        None,
        [
            *tiny,
            'attribute={name="obstacle"}',
            "compensate.action_penalty=0.0",
            "compensate.action_penalty_end=0.4",
            "compensate.penalty_on=weighted",
            "compensate.prev_noise=0.2",
            "compensate.prev_noise_prob=1.0",
            "net.gate=true",
            "compensate.gate_sparsity=0.1",
            "compensate.brake_penalty=0.5",
        ],
        defaults_for("attribute"),
    )
    result = train_attribute(cfg, Cascade.of_base(base.module), progress=False)
    penalties = [row["action_penalty"] for row in result.metrics]
    assert penalties == pytest.approx([0.4 * k / 4 for k in range(4)])
    assert all(0.0 < row["gate"] < 1.0 for row in result.metrics)
    assert result.module.meta.net.gate and result.module.policy.gate is not None


def test_task_params_parse_toml_values_and_refuse_what_is_not_attribute_key_value():
    from calnet_core.apps.composition import parse_task_params
    from calnet_core.util.errors import ConfigError

    assert parse_task_params(["obstacle.sees_target=true", "obstacle.between_range=[0.2, 0.8]", "door.period=3"]) == {
        "obstacle": {"sees_target": True, "between_range": [0.2, 0.8]},
        "door": {"period": 3},
    }
    for bad in ("obstacle.sees_target", "sees_target=true", "obstacle.=1"):
        with pytest.raises(ConfigError, match="expected ATTRIBUTE.KEY=VALUE"):
            parse_task_params([bad])
    with pytest.raises(ConfigError, match="expected a TOML value, found 'yes'"):
        parse_task_params(["obstacle.sees_target=yes"])


def test_composition_tasks_cover_every_ordered_pair_and_three_obstacles():
    tasks = composition_tasks()
    pairs = [t for t in tasks if len(t) == 2]
    assert len(pairs) == 12 and ("door", "obstacle") in pairs and ("obstacle", "door") in pairs
    assert ("obstacle", "obstacle", "obstacle") in tasks and ("speed_limit",) in tasks
    three = composition_task(("obstacle",) * 3)
    ranges = [a.params["between_range"] for a in three.attributes[1:]]
    assert [a.id for a in three.attributes] == ["reaching", "obstacle_0", "obstacle_1", "obstacle_2"]
    assert all(r0[1] < r1[0] for r0, r1 in itertools.pairwise(ranges))  # separate stretches of the way
    assert composition_task(("obstacle", "speed_limit")).attributes[1].params == {}
    assert composition_task(("door", "obstacle")).attributes[2].params == {"clearance": 0.35}


def test_the_three_obstacle_reference_trains_on_the_matrix_s_task_with_the_module_s_reward():
    """examples/three_obstacles_reference.py judges policies trained on this task on the matrix's
    three obstacles: the instances and stretches of the way must be the matrix's, the reward the
    obstacle module's training reward (shaped reaching, a collision ending the episode; the module's
    collision cost of 10 since is not in the reference, which was trained at the default 1)."""
    from calnet_core.tasks.task import TaskSpec

    ref = TaskSpec.load(Path(__file__).parents[1] / "examples" / "tasks" / "ball2d_three_obstacles_shaped.toml")
    three = composition_task(("obstacle",) * 3)
    assert [(a.id, a.name) for a in ref.attributes] == [(a.id, a.name) for a in three.attributes]
    assert [tuple(a.params["between_range"]) for a in ref.attributes[1:]] == [
        tuple(a.params["between_range"]) for a in three.attributes[1:]
    ]
    assert all(a.params["terminate_on_collision"] is True for a in ref.attributes[1:])
    assert ref.attributes[0].params == {"shaping": 2.0}
    shipped = PolicyModule.load(Path(__file__).parents[1] / "examples" / "modules" / "ball2d_obstacle.safetensors")
    trained_on = {a["name"]: a.get("params", {}) for a in shipped.meta.task["attributes"]}
    assert trained_on["reaching"].get("shaping") == 2.0 and trained_on["obstacle"]["terminate_on_collision"] is True
    # the same task at the shipped module's own collision cost
    same_care = TaskSpec.load(Path(__file__).parents[1] / "examples" / "tasks" / "ball2d_three_obstacles_penalty30.toml")
    assert [(a.id, a.name) for a in same_care.attributes] == [(a.id, a.name) for a in ref.attributes]
    assert [{k: v for k, v in a.params.items() if k != "collision_penalty"} for a in same_care.attributes] == [
        a.params for a in ref.attributes
    ]
    assert {a.params["collision_penalty"] for a in same_care.attributes[1:]} == {trained_on["obstacle"]["collision_penalty"]}


def _report(clean: float, violations: dict[str, float]) -> EvalReport:
    r = lambda x: Rate(rate=x, low=x, high=x, count=int(100 * x))  # noqa: E731
    m = Mean(mean=0.0, low=0.0, high=0.0)
    return EvalReport(
        clean_success=r(clean),
        success=r(1.0),
        task={},
        episodes=100,
        deterministic=True,
        random_level=1.0,
        seed=0,
        episode_return=m,
        episode_length=m,
        violations={},
        violations_by_attribute={k: r(v) for k, v in violations.items()},
        labels={},
        instances={},
    )


def test_targets_need_clean_success_and_each_violation_near_its_module_alone():
    alone = _report(0.9, {"obstacle": 0.03})
    cells = [
        Cell(names=("obstacle",), cascade=alone, base_alone=alone),
        Cell(names=("door",), cascade=_report(0.9, {"door": 0.08}), base_alone=alone),
    ]
    rates = alone_rates(cells)
    assert rates == {"obstacle": 0.03, "door": 0.08}
    ok = Cell(names=("obstacle", "door"), cascade=_report(0.86, {"obstacle": 0.07, "door": 0.1}), base_alone=alone)
    assert meets_targets(ok, rates)
    too_many = Cell(names=("obstacle", "door"), cascade=_report(0.86, {"obstacle": 0.09, "door": 0.1}), base_alone=alone)
    assert not meets_targets(too_many, rates)
    not_clean = Cell(names=("obstacle", "door"), cascade=_report(0.84, {"obstacle": 0.0, "door": 0.0}), base_alone=alone)
    assert not meets_targets(not_clean, rates)


@pytest.fixture(scope="module")
def tiny_set():
    """A tiny base with tiny obstacle and speed-limit modules on it (their numbers mean nothing)."""
    from calnet_core.cascade.chain import Cascade
    from calnet_core.learn.config import defaults_for
    from calnet_core.learn.train import train_attribute, train_base

    tiny = [
        "total_steps=256",
        "ppo.num_envs=8",
        "ppo.rollout_steps=16",
        "ppo.minibatch_size=64",
        "ppo.epochs=1",
        "curriculum.hold_iterations=0",
        "compensate.weight_ramp_steps=128",
    ]
    base = train_base(TrainConfig.load(None, tiny, defaults_for("base")), progress=False).module
    out = {"base": base}
    for name in ("obstacle", "speed_limit"):
        cfg = TrainConfig.load(None, [*tiny, f'attribute={{name="{name}"}}'], defaults_for("attribute"))
        out[name] = train_attribute(cfg, Cascade.of_base(base), progress=False).module
    return out


@pytest.mark.slow
def test_training_records_activity_and_fragility_and_auto_order_sorts_by_fragility(tiny_set, tmp_path):
    from calnet_core.cascade.assemble import assemble
    from calnet_core.cascade.chain import load_cascade
    from calnet_core.cascade.ordering import activity, fragility

    base, obstacle, speed = tiny_set["base"], tiny_set["obstacle"], tiny_set["speed_limit"]
    assert obstacle.meta.activity == pytest.approx(activity(obstacle, base)) and obstacle.meta.activity > 0
    assert obstacle.meta.fragility == pytest.approx(fragility(obstacle, base))  # recorded as measured
    assert -1.0 <= speed.meta.fragility <= 1.0
    task = composition_task(("speed_limit", "obstacle"))
    obstacle.meta.fragility, speed.meta.fragility = 0.5, 0.1
    cascade = assemble(base, [speed, obstacle], task, order="auto")
    assert [b.instance for b in cascade.bindings] == ["reaching", "speed_limit", "obstacle"]
    obstacle.meta.fragility, speed.meta.fragility = 0.1, 0.5
    cascade = assemble(base, [speed, obstacle], task, order="auto")
    assert [b.instance for b in cascade.bindings] == ["reaching", "obstacle", "speed_limit"]
    assert cascade.order["fragility"] == {"speed_limit": 0.5, "obstacle": 0.1}
    cascade.save(tmp_path / "c.safetensors")
    loaded = load_cascade(tmp_path / "c.safetensors")
    assert loaded.order == cascade.order and loaded.bindings == cascade.bindings
    assert assemble(base, [speed, obstacle], task).order == cascade.order  # auto is the default
    assert assemble(base, [speed, obstacle], task, order="given").order == {"rule": "given"}


@pytest.mark.slow
def test_auto_order_tries_the_orders_of_modules_whose_fragilities_it_cannot_tell_apart(tiny_set):
    from calnet_core.cascade import ordering
    from calnet_core.cascade.assemble import assemble

    assert ordering.tied_groups([3, 1, 2, 4], {3: 0.0, 1: 0.05, 2: 0.3, 4: 0.39}) == [[3, 1], [2, 4]]
    assert ordering.tied_groups([1, 2, 3], {1: 0.0, 2: 0.08, 3: 0.16}) == [[1, 2, 3]]  # a run, not pairs
    base, obstacle, speed = tiny_set["base"], tiny_set["obstacle"], tiny_set["speed_limit"]
    task = composition_task(("speed_limit", "obstacle"))
    obstacle.meta.fragility, speed.meta.fragility = 0.2, 0.15
    cascade = assemble(base, [speed, obstacle], task, order="auto")
    scores = cascade.order["clean_success"]
    assert cascade.order["tied"] == [["speed_limit", "obstacle"]]
    assert set(scores) == {"speed_limit > obstacle", "obstacle > speed_limit"}
    chosen = " > ".join(b.instance for b in cascade.bindings[1:])
    assert scores[chosen] == max(scores.values())  # the best on the task


def test_fragility_of_the_shipped_modules_puts_the_speed_limit_last():
    """Measured on real modules: a later offset breaks a speed limit more than an obstacle."""
    from pathlib import Path

    from calnet_core.cascade.ordering import fragility
    from calnet_core.policy.module import PolicyModule

    modules = Path(__file__).parent.parent / "examples" / "modules"
    base = PolicyModule.load(modules / "ball2d_base.safetensors")
    frag = {
        a: fragility(PolicyModule.load(modules / f"ball2d_{a}.safetensors"), base, episodes=50)
        for a in ("obstacle", "speed_limit", "force_disturbance")
    }
    assert frag["force_disturbance"] == 0.0  # no violations to break
    assert frag["speed_limit"] > frag["obstacle"] + 0.2


@pytest.mark.slow
def test_search_order_tries_every_order_and_keeps_the_best(tiny_set):
    from calnet_core.cascade import ordering
    from calnet_core.cascade.assemble import assemble
    from calnet_core.util.errors import IncompatibleError

    base, obstacle, speed = tiny_set["base"], tiny_set["obstacle"], tiny_set["speed_limit"]
    task = composition_task(("obstacle", "speed_limit"))
    given = assemble(base, [obstacle, speed], task)
    chosen, scores = ordering.search_order(given, episodes=8)
    assert set(scores) == {"obstacle > speed_limit", "speed_limit > obstacle"}
    best = max(scores.values())
    name = " > ".join(given.modules[m].meta.attribute for m in chosen)
    assert scores[name] == best
    searched = assemble(base, [obstacle, speed], task, order="search")
    assert searched.order["rule"].startswith("search") and set(searched.order["clean_success"]) == set(scores)
    with pytest.raises(IncompatibleError, match="order must be"):
        assemble(base, [obstacle, speed], task, order="random")


def test_a_cascade_skips_the_module_of_an_obstacle_that_is_not_in_the_episode():
    # presence 0.5: about half the environments put the obstacle aside, out of reach
    from calnet_core import BatchEnv
    from calnet_core.cascade.assemble import assemble
    from calnet_core.cascade.chain import Cascade
    from calnet_core.tasks.task import AttributeSpec, TaskSpec

    root = "examples/modules/ball2d_"
    base, obstacle = PolicyModule.load(root + "base.safetensors"), PolicyModule.load(root + "obstacle.safetensors")
    task = TaskSpec(robot="ball2d", attributes=[AttributeSpec(name="reaching"), AttributeSpec(name="obstacle", params={"presence": 0.5})])
    cascade = assemble(base, [obstacle], task)
    env = BatchEnv(task, num_envs=64, seed=0)
    obs, _ = env.reset(seed=0)
    present = env.presence()
    here = present["obstacle"]
    np.testing.assert_array_equal(here, env.attributes[1].pos[:, 2] < 5)
    assert 10 < here.sum() < 54
    alone = Cascade.of_base(base)(obs)
    full, skipped = cascade(obs), cascade(obs, present=present)
    np.testing.assert_array_equal(skipped[~here], alone[~here])  # the base alone where it is aside
    np.testing.assert_array_equal(skipped[here], full[here])
    assert np.abs(full[~here] - alone[~here]).max() > 1e-3  # the module acts on an obstacle put aside
    assert set(present) == {"obstacle"}  # reaching is always in the episode


def test_calnet_assemble_says_how_auto_ordered_the_shipped_obstacle_and_door(tmp_path):
    """Their recorded fragilities (0.14, 0.16) are within the tie: the order is tried on the task."""
    from typer.testing import CliRunner

    from calnet_cli.main import app
    from calnet_core.cascade.chain import load_cascade

    modules = str(Path(__file__).parent.parent / "examples" / "modules" / "ball2d_{}.safetensors")
    out = tmp_path / "c.safetensors"
    r = CliRunner().invoke(
        app, ["assemble", modules.format("base"), modules.format("door"), modules.format("obstacle"), "--order", "auto", "--out", str(out)]
    )
    assert r.exit_code == 0, r.output
    text = " ".join(r.output.split())
    assert "fragility: door 0.16, obstacle 0.14" in text and "too close to tell apart" in text
    order = load_cascade(out).order
    assert order["tied"] == [["obstacle", "door"]] and set(order["clean_success"]) == {"obstacle > door", "door > obstacle"}
    chosen = " > ".join(b.instance for b in load_cascade(out).bindings[1:])
    assert order["clean_success"][chosen] == max(order["clean_success"].values())


def _three_obstacles_cascade(instances):
    from calnet_core.cascade.assemble import assemble

    root = Path(__file__).parent.parent / "examples" / "modules"
    base, obstacle = (PolicyModule.load(root / f"ball2d_{n}.safetensors") for n in ("base", "obstacle"))
    names = ("obstacle",) * 3
    return assemble(base, [obstacle], composition_task(names), instances=instances)


def _obs(cascade, seed=0):
    from calnet_core import BatchEnv

    env = BatchEnv(cascade.task, num_envs=32, seed=seed)
    obs, _ = env.reset(seed=seed)
    return obs


def test_instances_of_one_module_share_the_action_before_them_and_their_corrections_add_up():
    """``instances = "shared"``: each instance of a run is fed a_{i-1} from before the run; the
    action is a_{i-1} plus each instance's correction as it would act alone (clipped into the
    box), clipped. ``"series"``: the plain chain a_i = clip(a_{i-1} + w pi(s_i, a_{i-1}))."""
    shared, series = _three_obstacles_cascade("shared"), _three_obstacles_cascade("series")
    obs = _obs(shared)
    base, module = shared.modules[0], shared.modules[1]
    w = module.meta.weight
    a0 = base.act(torch.as_tensor(obs["reaching"])).clamp(-1, 1)
    alone = [(a0 + w * module.act(torch.as_tensor(obs[f"obstacle_{k}"]), a0)).clamp(-1, 1) for k in range(3)]
    np.testing.assert_allclose(shared(obs), (a0 + sum(a - a0 for a in alone)).clamp(-1, 1).numpy(), atol=1e-6)
    np.testing.assert_array_equal(shared.act(obs, upto=2).numpy(), alone[0].numpy())  # one instance: the chain's step
    a = a0
    for k in range(3):
        a = (a + w * module.act(torch.as_tensor(obs[f"obstacle_{k}"]), a)).clamp(-1, 1)
    np.testing.assert_array_equal(series(obs), a.numpy())  # the chain as it always was, to the bit
    assert np.abs(shared(obs) - series(obs)).max() > 1e-3  # the two rules differ on these states


def test_with_a_shared_input_the_order_of_one_module_s_instances_does_not_matter():
    from calnet_core.cascade.chain import Cascade

    for instances in ("shared", "series"):
        c = _three_obstacles_cascade(instances)
        obs = _obs(c, seed=3)
        swapped = Cascade(c.task, c.modules, [c.bindings[0], *reversed(c.bindings[1:])], instances=instances)
        gap = np.abs(c(obs) - swapped(obs)).max()
        assert (gap < 1e-6) if instances == "shared" else (gap > 1e-3), (instances, gap)


def test_a_run_ends_where_another_module_comes_and_upto_ends_a_run_early():
    """obstacle > door > obstacle: the door breaks the run, so the second obstacle sees the door's
    correction; ``upto`` (the action of the first bindings) clips where it stops."""
    from calnet_core.cascade.assemble import assemble
    from calnet_core.tasks.task import AttributeSpec, TaskSpec

    root = Path(__file__).parent.parent / "examples" / "modules"
    base, obstacle, door = (PolicyModule.load(root / f"ball2d_{n}.safetensors") for n in ("base", "obstacle", "door"))
    task = TaskSpec(
        robot="ball2d",
        attributes=[
            AttributeSpec(name="reaching"),
            AttributeSpec(name="obstacle"),
            AttributeSpec(name="door"),
            AttributeSpec(name="obstacle"),
        ],
    )
    shared, series = (assemble(base, [obstacle, door], task, order="given", instances=i) for i in ("shared", "series"))
    assert [shared.modules[b.module].meta.attribute for b in shared.bindings[1:]] == ["obstacle", "door", "obstacle"]
    obs = _obs(shared)
    np.testing.assert_array_equal(shared(obs), series(obs))  # no two instances of one module side by side
    three = _three_obstacles_cascade("shared")
    obs = _obs(three)
    two = three.act(obs, upto=3)  # the base and the first two instances: their own run, clipped
    w, a0 = three.modules[1].meta.weight, three.act(obs, upto=1)
    alone = [(a0 + w * three.modules[1].act(torch.as_tensor(obs[f"obstacle_{k}"]), a0)).clamp(-1, 1) for k in range(2)]
    np.testing.assert_allclose(two.numpy(), (a0 + sum(a - a0 for a in alone)).clamp(-1, 1).numpy(), atol=1e-6)


def test_the_cascade_file_records_how_instances_are_fed_and_older_files_read_as_series(tmp_path):
    from calnet_core.cascade.chain import load_cascade
    from calnet_core.policy.module import read_file, write_file
    from calnet_core.util.errors import IncompatibleError, ModuleFileError

    for instances in ("shared", "series"):
        path = _three_obstacles_cascade(instances).save(tmp_path / f"{instances}.safetensors")
        assert load_cascade(path).instances == instances
    tensors, meta = read_file(tmp_path / "shared.safetensors")
    del meta["instances"]  # as written before the choice existed
    write_file(tmp_path / "old.safetensors", tensors, meta)
    assert load_cascade(tmp_path / "old.safetensors").instances == "series"
    meta["instances"] = "parallel"
    write_file(tmp_path / "bad.safetensors", tensors, meta)
    with pytest.raises(ModuleFileError, match="expected instances to be one of shared, series, found 'parallel'"):
        load_cascade(tmp_path / "bad.safetensors")
    with pytest.raises(IncompatibleError, match="instances must be one of shared, series"):
        _three_obstacles_cascade("parallel")


def test_calnet_assemble_records_how_instances_are_fed_and_refuses_another_word(tmp_path):
    from typer.testing import CliRunner

    from calnet_cli.main import app
    from calnet_core.cascade.chain import load_cascade

    root = Path(__file__).parent.parent / "examples"
    args = [
        "assemble",
        str(root / "modules" / "ball2d_base.safetensors"),
        str(root / "modules" / "ball2d_obstacle.safetensors"),
        "--task",
        str(root / "tasks" / "ball2d_two_obstacles.toml"),
    ]
    for extra, want in (([], "shared"), (["--instances", "series"], "series")):
        out = tmp_path / f"{want}.safetensors"
        r = CliRunner().invoke(app, [*args, "--out", str(out), *extra])
        assert r.exit_code == 0, r.output
        assert load_cascade(out).instances == want
        said = {"shared": "fed the same input, their corrections summed", "series": "in series, each fed the one before"}
        assert f"instances of one module (obstacle_0, obstacle_1): {said[want]}" in " ".join(r.output.split())
    r = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "bad.safetensors"), "--instances", "parallel"])
    assert r.exit_code != 0 and "instances must be one of shared, series, found 'parallel'" in r.output
    assert "Traceback" not in r.output and not (tmp_path / "bad.safetensors").exists()


def test_one_sets_cells_of_several_seeds_pool_into_the_episodes_of_all():
    from calnet_core.apps.composition import pooled_cells

    one = [Cell(names=("obstacle",), cascade=_report(0.9, {"obstacle": 0.05}), base_alone=_report(0.4, {"obstacle": 0.6}))]
    two = [Cell(names=("obstacle",), cascade=_report(0.8, {"obstacle": 0.15}), base_alone=_report(0.4, {"obstacle": 0.6}))]
    (cell,) = pooled_cells([one, two])
    assert cell.cascade.episodes == 200
    assert cell.cascade.clean_success.count == 170 and cell.cascade.clean_success.rate == pytest.approx(0.85)
    assert cell.cascade.violations_by_attribute["obstacle"].rate == pytest.approx(0.10)
    assert cell.cascade.clean_success.low < 0.85 < cell.cascade.clean_success.high
