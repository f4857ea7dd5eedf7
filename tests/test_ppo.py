"""Unit tests of the learning pieces: GAE, the weight ramp, the curriculum rule, the normalizer, one update."""

import numpy as np
import pytest
import torch
from ppo_oracle import ppo_update

from calnet_core.learn.curriculum import Curriculum, CurriculumConfig
from calnet_core.learn.ppo import PPOConfig, Rollout, compute_gae, learning_rate_at, ramp
from calnet_core.policy.nets import GaussianPolicy, NetConfig, RunningNorm, ValueNet, gaussian_log_prob
from calnet_core.tasks.episodes import Episodes


def reference_gae(rewards, values, dones, last, gamma, lam):
    """GAE written out step by step, one environment at a time."""
    steps, envs = rewards.shape
    adv = np.zeros((steps, envs))
    for e in range(envs):
        gae = 0.0
        for t in reversed(range(steps)):
            next_v = last[e] if t == steps - 1 else values[t + 1, e]
            nonterminal = 1.0 - dones[t, e]
            delta = rewards[t, e] + gamma * next_v * nonterminal - values[t, e]
            gae = delta + gamma * lam * nonterminal * gae
            adv[t, e] = gae
    return adv


def test_gae_by_hand_one_step():
    adv, ret = compute_gae(torch.tensor([[1.0]]), torch.tensor([[0.5]]), torch.tensor([[0.0]]), torch.tensor([2.0]), gamma=0.9, lam=0.8)
    assert adv.item() == pytest.approx(1.0 + 0.9 * 2.0 - 0.5)
    assert ret.item() == pytest.approx(1.0 + 0.9 * 2.0)


def test_gae_in_float32_is_a_loop_of_torch_ops_bit_for_bit():
    """compute_gae's vectorised deltas and numpy recursion give what a loop of per-step torch ops
    gives (the implementation of earlier releases), so trainings did not move."""

    def torch_loop(rewards, values, dones, last, gamma, lam):
        advantages, running = torch.zeros_like(rewards), torch.zeros_like(last)
        for t in reversed(range(rewards.shape[0])):
            next_value = last if t == rewards.shape[0] - 1 else values[t + 1]
            keep = 1.0 - dones[t]
            running = rewards[t] + gamma * next_value * keep - values[t] + gamma * lam * keep * running
            advantages[t] = running
        return advantages

    g = torch.Generator().manual_seed(0)
    for steps, envs in ((64, 32), (8, 512), (200, 3)):
        rewards, values, last = torch.randn(steps, envs, generator=g), torch.randn(steps, envs, generator=g), torch.randn(envs, generator=g)
        dones = (torch.rand(steps, envs, generator=g) < 0.1).float()
        adv, ret = compute_gae(rewards, values, dones, last, 0.99, 0.95)
        assert adv.dtype == torch.float32 and torch.equal(adv, torch_loop(rewards, values, dones, last, 0.99, 0.95))
        assert torch.equal(ret, adv + values)


def test_gae_stops_at_episode_ends_and_matches_the_reference():
    rng = np.random.default_rng(0)
    rewards, values = rng.normal(size=(7, 3)), rng.normal(size=(7, 3))
    dones = (rng.uniform(size=(7, 3)) < 0.3).astype(float)
    last = rng.normal(size=3)
    adv, ret = compute_gae(*(torch.tensor(x, dtype=torch.float64) for x in (rewards, values, dones, last)), gamma=0.99, lam=0.95)
    np.testing.assert_allclose(adv.numpy(), reference_gae(rewards, values, dones, last, 0.99, 0.95), rtol=1e-10)
    np.testing.assert_allclose(ret.numpy(), adv.numpy() + values)
    # an episode end at the last step ignores the bootstrap value
    dones[-1] = 1.0
    a1, _ = compute_gae(*(torch.tensor(x) for x in (rewards, values, dones, last)), gamma=0.99, lam=0.95)
    a2, _ = compute_gae(*(torch.tensor(x) for x in (rewards, values, dones, last + 100)), gamma=0.99, lam=0.95)
    torch.testing.assert_close(a1, a2)


def test_lambda_one_gives_discounted_returns_minus_values():
    rewards = torch.tensor([[1.0], [2.0], [3.0]])
    values = torch.tensor([[0.1], [0.2], [0.3]])
    adv, ret = compute_gae(rewards, values, torch.zeros(3, 1), torch.tensor([4.0]), gamma=0.5, lam=1.0)
    expected_return0 = 1 + 0.5 * 2 + 0.25 * 3 + 0.125 * 4
    assert ret[0, 0].item() == pytest.approx(expected_return0)


def test_weight_ramp():
    assert ramp(0.1, 0, 1000) == pytest.approx(0.1)
    assert ramp(0.1, 500, 1000) == pytest.approx(0.55)
    assert ramp(0.1, 1000, 1000) == 1.0
    assert ramp(0.1, 5000, 1000) == 1.0
    assert ramp(0.3, 10, 0) == 1.0
    values = [ramp(0.2, s, 100) for s in range(0, 150, 10)]
    assert values == sorted(values)


def test_learning_rate_schedule():
    cfg = PPOConfig(learning_rate=1e-3, lr_schedule="linear")
    assert learning_rate_at(cfg, 0, 100) == pytest.approx(1e-3)
    assert learning_rate_at(cfg, 50, 100) == pytest.approx(5e-4)
    assert learning_rate_at(cfg.model_copy(update={"lr_schedule": "constant"}), 50, 100) == pytest.approx(1e-3)


def test_curriculum_raises_by_lambda_and_clears_the_queue():
    cur = Curriculum(CurriculumConfig(initial_level=0.1, rate=0.5, threshold=5.0, min_episodes=4, hold_iterations=2))
    assert not cur.update([9.0, 9.0])  # too few episodes to judge
    assert cur.level == pytest.approx(0.1)
    assert cur.update([9.0, 9.0])  # 4 episodes averaging 9 > 5
    assert cur.level == pytest.approx(0.15)  # times lambda = 1.5
    assert len(cur.queue) == 0
    assert not cur.update([1.0, 1.0, 1.0, 1.0])  # average 1 < 5: the level stays
    assert cur.level == pytest.approx(0.15)
    assert not cur.update([9.0] * 4)  # queue: four 1s and four 9s average exactly 5, not above
    assert cur.update([9.0])
    assert cur.level == pytest.approx(0.225)


def test_curriculum_caps_at_terminal_and_holds():
    cur = Curriculum(CurriculumConfig(initial_level=0.8, rate=0.5, terminal_level=1.0, threshold=0.0, min_episodes=1, hold_iterations=2))
    assert cur.update([1.0])
    assert cur.level == 1.0 and cur.at_terminal and not cur.finished
    cur.update([1.0])
    assert not cur.finished
    cur.update([1.0])
    assert cur.finished


def test_curriculum_queue_keeps_only_the_latest_episodes():
    cur = Curriculum(CurriculumConfig(initial_level=0.1, threshold=5.0, min_episodes=4, queue_size=4))
    cur.update([-100.0] * 10)  # a bad start ...
    assert cur.update([9.0] * 4)  # ... is forgotten once 4 newer episodes are in


def test_clean_success_counts_an_episode_that_reached_with_no_violation():
    episodes = Episodes(3)
    # env 0 reaches cleanly, env 1 reaches after touching the door, env 2 violates and does not reach
    episodes.add(
        np.zeros(3), np.zeros(3, dtype=bool), {"success": np.zeros(3, dtype=bool), "violation": {"door": np.array([False, True, True])}}
    )
    episodes.add(
        np.zeros(3), np.ones(3, dtype=bool), {"success": np.array([True, True, False]), "violation": {"door": np.zeros(3, dtype=bool)}}
    )
    done = episodes.take()
    assert [e["success"] for e in done] == [True, True, False] and [e["clean"] for e in done] == [True, False, False]
    cur = Curriculum(CurriculumConfig(initial_level=0.5, metric="clean", threshold=0.5, min_episodes=3))
    assert not cur.update([float(e["clean"]) for e in done])  # 1 in 3 clean: not above 0.5
    assert cur.update([1.0, 1.0, 1.0])


def test_a_rate_metric_refuses_a_threshold_it_can_never_pass():
    with pytest.raises(ValueError, match=r"threshold must be a rate in \[0, 1\) with metric = 'clean'.*found 8.0"):
        CurriculumConfig(metric="clean")  # the default threshold is a return's


def test_the_numpy_normalization_is_the_torch_one_bit_for_bit():
    # forward() normalizes a float32 CPU tensor in numpy: the values must be torch's arithmetic's,
    # also on variances where numpy's and torch's float32 square roots differ by an ulp (about 0.6%
    # of values); a tensor that needs gradients takes the torch path
    rng = np.random.default_rng(0)
    norm = RunningNorm(12)
    norm.var.copy_(torch.tensor([0.5072684, 2.042826, 0.509612, 2.1286418, 0.78193, *rng.uniform(0, 4, 6), 0.0], dtype=torch.float64))
    norm.mean.copy_(torch.from_numpy(rng.normal(0, 3, 12)))
    x = rng.normal(0, 3, (256, 12)).astype(np.float32)
    z = (torch.from_numpy(x) - norm.mean.float()) / torch.sqrt(norm.var.float() + norm.eps)
    torch_way = z.clamp(-norm.clip, norm.clip)
    np.testing.assert_array_equal(norm.normalize_np(x), torch_way.numpy())
    np.testing.assert_array_equal(norm(torch.from_numpy(x)).numpy(), torch_way.numpy())
    needs_grad = torch.from_numpy(x.copy()).requires_grad_()
    assert norm(needs_grad).requires_grad and torch.equal(norm(needs_grad).detach(), torch_way)


def test_the_rollout_mean_is_mean_and_gate_bit_for_bit_and_follows_in_place_updates():
    # the rollout looks the layers up once (FrozenMLP); its values must be mean_and_gate's, with
    # and without the gate, also after the parameters change in place (as an update changes them)
    torch.manual_seed(0)
    x = torch.randn(32, 8)
    for gate in (False, True):
        policy = GaussianPolicy(8, 2, NetConfig(gate=gate, out_init_scale=1.0), gate_inputs=6 if gate else None)
        frozen = policy.frozen_mean()
        with torch.no_grad():
            assert torch.equal(frozen(x), policy.mean_and_gate(x)[0])
            for p in policy.parameters():
                p.add_(0.1 * torch.randn_like(p))
            assert torch.equal(frozen(x), policy.mean_and_gate(x)[0])


def test_copy_moments_takes_the_other_normalizers_moments():
    a, b = RunningNorm(3), RunningNorm(3)
    a.update(np.random.default_rng(0).normal(2.0, 3.0, (50, 3)))
    b.copy_moments(a)
    assert all(torch.equal(getattr(a, k), getattr(b, k)) for k in ("mean", "var", "count"))
    assert float(b.count) == pytest.approx(50.0001)


def test_curriculum_disabled_starts_at_terminal():
    cur = Curriculum(CurriculumConfig(enabled=False, hold_iterations=0))
    assert cur.level == 1.0 and cur.finished


def test_curriculum_config_rejects_a_start_above_the_end():
    with pytest.raises(ValueError, match="initial_level"):
        CurriculumConfig(initial_level=0.9, terminal_level=0.5)


def test_running_norm_matches_numpy():
    rng = np.random.default_rng(1)
    batches = [rng.normal(3.0, 2.0, size=(50, 4)) for _ in range(5)]
    norm = RunningNorm(4)
    for b in batches:
        norm.update(b)
    data = np.concatenate(batches)
    np.testing.assert_allclose(norm.mean.numpy(), data.mean(0), rtol=1e-5)
    np.testing.assert_allclose(norm.var.numpy(), data.var(0), rtol=1e-4)
    z = norm(torch.tensor(data, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(z.mean(0), 0.0, atol=1e-4)
    np.testing.assert_allclose(z.std(0), 1.0, atol=1e-3)


def test_a_batchs_moments_are_numpys_mean_and_var_bit_for_bit():
    # moments() calls numpy's reductions directly (a rollout takes them every step): the values
    # must stay np.mean's and np.var's, for float32 and float64 batches of any size
    rng = np.random.default_rng(2)
    for rows, cols, dtype in [(1, 3, np.float32), (32, 6, np.float32), (257, 11, np.float64), (64, 40, np.float32)]:
        x = (rng.normal(5.0, 3.0, (rows, cols)) * 10.0 ** rng.uniform(-3, 3, cols)).astype(dtype)
        mean, var, count = RunningNorm(cols).moments(x)
        wide = x.astype(np.float64)
        np.testing.assert_array_equal(mean, wide.mean(0))
        np.testing.assert_array_equal(var, wide.var(0))
        assert count == rows


def test_ppo_update_moves_the_mean_toward_advantaged_actions():
    torch.manual_seed(0)
    cfg = PPOConfig(num_envs=4, rollout_steps=64, minibatch_size=64, epochs=4, learning_rate=1e-2)
    policy, value = GaussianPolicy(3, 1, NetConfig()), ValueNet(3, NetConfig())
    obs = torch.randn(64, 4, 3)
    with torch.no_grad():
        mean = policy(obs.reshape(-1, 3))
        actions = (mean + policy.log_std.exp() * torch.randn_like(mean)).reshape(64, 4, 1)
        logp = policy.log_prob(obs.reshape(-1, 3), actions.reshape(-1, 1))[0].reshape(64, 4)
        before = policy(obs.reshape(-1, 3)).mean().item()
    rollout = Rollout(obs, obs, actions, logp, torch.zeros(64, 4), torch.zeros(64, 4), torch.zeros(64, 4))
    advantages = actions[..., 0].clone()  # larger actions were better
    stats = ppo_update(
        policy,
        value,
        torch.optim.Adam([*policy.parameters(), *value.parameters()], lr=1e-2),
        rollout,
        advantages,
        advantages,
        cfg,
        torch.Generator().manual_seed(0),
    )
    with torch.no_grad():
        after = policy(obs.reshape(-1, 3)).mean().item()
    assert after > before + 0.05
    # the policy moved, so the statistics of the update say so; an update that cannot move it reports none
    assert stats["approx_kl"] > 1e-4 and 0.0 < stats["clip_fraction"] < 1.0
    with torch.no_grad():
        logp = policy.log_prob(obs.reshape(-1, 3), actions.reshape(-1, 1))[0].reshape(64, 4)
    frozen = Rollout(obs, obs, actions, logp, torch.zeros(64, 4), torch.zeros(64, 4), torch.zeros(64, 4))
    still = ppo_update(
        policy,
        value,
        torch.optim.SGD([*policy.parameters(), *value.parameters()], lr=0.0),
        frozen,
        advantages,
        advantages,
        cfg,
        torch.Generator().manual_seed(0),
    )
    assert still["approx_kl"] == pytest.approx(0.0, abs=1e-7) and still["clip_fraction"] == 0.0


def test_gaussian_log_prob_matches_torch_distributions():
    mean, log_std, action = torch.randn(5, 3), torch.randn(3), torch.randn(5, 3)
    expected = torch.distributions.Normal(mean, log_std.exp()).log_prob(action).sum(-1)
    torch.testing.assert_close(gaussian_log_prob(mean, log_std, action), expected)
    policy = GaussianPolicy(2, 3, NetConfig())
    assert policy.entropy().item() == pytest.approx(torch.distributions.Normal(0, policy.log_std.exp()).entropy().sum().item())


def test_minibatch_larger_than_the_batch_is_refused():
    with pytest.raises(ValueError, match="minibatch_size"):
        PPOConfig(num_envs=2, rollout_steps=4, minibatch_size=64)


def test_one_normalizer_standing_for_both_collects_what_two_do():
    """Where the value network sees the module's own state (a base), the collector merges and
    applies the policy's normalizer once a step and copies its moments into the value's: the
    rollouts and both normalizers come out as with the two merged and applied apart, bit for bit."""
    from calnet_core.cascade.chain import load_cascade
    from calnet_core.learn.collector import Collector
    from calnet_core.learn.config import TrainConfig, default_base_task, defaults_for
    from calnet_core.learn.train import new_module
    from calnet_core.tasks.env import BatchEnv
    from calnet_core.tasks.registry import load_registry
    from calnet_core.tasks.task import TaskSpec

    registry = load_registry()
    cfg = TrainConfig.load(None, ["ppo.num_envs=8", "ppo.rollout_steps=16", "ppo.minibatch_size=32"], defaults_for("base"))
    runs = []
    for one in (True, False):
        env = BatchEnv(default_base_task("ball2d"), num_envs=8, seed=0, registry=registry)
        torch.manual_seed(0)
        module = new_module(env, "reaching", "base", cfg, registry)
        collector = Collector(env, module, cfg.ppo, cfg.compensate, cfg.seed, None, torch.Generator().manual_seed(0))
        assert collector.one_norm  # a new base: the value sees its own state, the moments agree
        collector.one_norm = one
        runs.append(([collector.collect(1.0, 0.0) for _ in range(3)], module))
    (mine, one_module), (theirs, two_module) = runs
    for (a, adv_a, ret_a), (b, adv_b, ret_b) in zip(mine, theirs, strict=True):
        for name in ("policy_in", "value_in", "actions", "log_probs", "values", "rewards", "dones"):
            assert torch.equal(getattr(a, name), getattr(b, name)), name
        assert torch.equal(adv_a, adv_b) and torch.equal(ret_a, ret_b)
    for norm in ("obs_norm", "value_norm"):
        for k in ("mean", "var", "count"):
            assert torch.equal(getattr(getattr(one_module, norm), k), getattr(getattr(two_module, norm), k)), (norm, k)
    assert float(one_module.value_norm.count) > 100  # the value's normalizer did take the steps
    # a compensate module's value sees the whole task (value_sees = "task"): two normalizers
    task = TaskSpec.from_dict({"robot": "ball2d", "attributes": [{"name": "reaching"}, {"name": "obstacle"}]})
    cfg = TrainConfig.load(None, ["ppo.num_envs=8", "ppo.rollout_steps=16", "ppo.minibatch_size=32"], defaults_for("attribute"))
    env = BatchEnv(task, num_envs=8, seed=0, registry=registry)
    module = new_module(env, env.attributes[1].instance, "compensate", cfg, registry)
    frozen = load_cascade("examples/modules/ball2d_base.safetensors", registry)
    assert not Collector(env, module, cfg.ppo, cfg.compensate, cfg.seed, frozen, torch.Generator().manual_seed(0)).one_norm


def _returns_seen(rewards: np.ndarray, ends: np.ndarray, gamma: float) -> np.ndarray:
    """Every discounted return the scaler sees, by hand: r_t + gamma * R_{t-1}, restarted after an end."""
    ret, seen = np.zeros(rewards.shape[1]), []
    for r, end in zip(rewards, ends, strict=True):
        ret = ret * gamma + r
        seen.append(ret.copy())
        ret[end] = 0.0
    return np.concatenate(seen)


def test_reward_scaling_divides_by_the_std_of_the_discounted_returns_and_clips():
    from calnet_core.learn.collector import RewardScaler

    rng = np.random.default_rng(0)
    rewards, ends = rng.normal(3.0, 2.0, size=(60, 8)), rng.random((60, 8)) < 0.1
    scaler = RewardScaler(8, 0.9, clip=10.0)
    out = [scaler(r, e) for r, e in zip(rewards, ends, strict=True)]
    seen = _returns_seen(rewards, ends, 0.9)
    assert np.isclose(scaler.var, seen.var(), rtol=1e-5) and np.isclose(scaler.mean, seen.mean(), rtol=1e-5)
    # each step is scaled by the std of the returns up to and including it
    assert np.allclose(out[-1], rewards[-1] / np.sqrt(seen.var() + RewardScaler.EPSILON), rtol=1e-5)
    assert np.allclose(out[9], rewards[9] / np.sqrt(_returns_seen(rewards[:10], ends[:10], 0.9).var() + 1e-8), rtol=1e-3)
    tight = RewardScaler(8, 0.9, clip=0.5)
    assert max(np.abs(tight(r, e)).max() for r, e in zip(rewards, ends, strict=True)) == pytest.approx(0.5)


def test_reward_scaling_is_sb3_vecnormalize_step_for_step():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    from calnet_core.learn.collector import RewardScaler

    rng = np.random.default_rng(1)
    scaler, rms, ret = RewardScaler(4, 0.99, clip=10.0), RunningMeanStd(shape=()), np.zeros(4)
    for _ in range(100):
        r, end = rng.normal(0.0, 5.0, size=4), rng.random(4) < 0.05
        ret = ret * 0.99 + r  # VecNormalize.step_wait: _update_reward, normalize_reward, returns[dones] = 0
        rms.update(ret)
        expected = np.clip(r / np.sqrt(rms.var + 1e-8), -10.0, 10.0)
        ret[end] = 0.0
        assert np.allclose(scaler(r, end), expected, rtol=1e-12)


def test_reward_scaling_with_workers_is_refused():
    from calnet_core.learn.config import TrainConfig, defaults_for
    from calnet_core.util.errors import ConfigError

    with pytest.raises(ConfigError, match="workers > 1 and ppo.normalize_rewards = true do not go together"):
        TrainConfig.load(None, ["workers=2", "ppo.normalize_rewards=true"], defaults_for("base"))


def test_torch_init_is_nn_linears_own_and_orthogonal_is_the_default():
    torch.manual_seed(3)
    expected = [torch.nn.Linear(4, 16), torch.nn.Linear(16, 2)]
    torch.manual_seed(3)
    policy = GaussianPolicy(4, 2, NetConfig(hidden=(16,), init="torch"))
    linears = [m for m in policy.mean if isinstance(m, torch.nn.Linear)]
    for got, want in zip(linears, expected, strict=True):
        assert torch.equal(got.weight, want.weight) and torch.equal(got.bias, want.bias)
    ortho = GaussianPolicy(4, 2, NetConfig(hidden=(16,)))
    first = ortho.mean[0]
    assert torch.count_nonzero(first.bias) == 0
    assert torch.allclose(first.weight.T @ first.weight, 2.0 * torch.eye(4), atol=1e-5)  # gain sqrt(2)
    with pytest.raises(ValueError, match="init"):
        NetConfig(init="xavier")
