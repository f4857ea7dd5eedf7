"""The lean update computes what the reference update (autograd, per-parameter Adam) computes."""

import copy

import pytest
import torch
from ppo_oracle import ppo_update

from calnet_core.learn.lean import LeanUpdater
from calnet_core.learn.ppo import PPOConfig, Rollout
from calnet_core.policy.nets import GaussianPolicy, NetConfig, ValueNet


def make_case(net: NetConfig, seed: int = 0, steps: int = 32, envs: int = 16, obs: int = 9, act: int = 3, value_in: int = 11):
    torch.manual_seed(seed)
    policy = GaussianPolicy(obs + act, act, net, gate_inputs=obs)
    value = ValueNet(value_in, net)
    rollout = Rollout.empty(steps, envs, obs + act, value_in, act)
    rollout.policy_in.normal_()
    rollout.value_in.normal_()
    with torch.no_grad():
        mean = policy(rollout.policy_in)
        rollout.actions.copy_(mean + 0.6 * torch.randn_like(mean))
        rollout.log_probs.copy_(policy.log_prob(rollout.policy_in, rollout.actions)[0] + 0.05 * torch.randn(steps, envs))
        rollout.values.copy_(value(rollout.value_in) + 0.1 * torch.randn(steps, envs))
    advantages, returns = torch.randn(steps, envs), torch.randn(steps, envs)
    return policy, value, rollout, advantages, returns


@pytest.mark.parametrize(
    "case",
    [
        {"net": {}, "ppo": {}},
        {
            "net": {"gate": True, "out_init_scale": 1.0},
            "ppo": {"clip_value": 0.2, "ent_coef": 0.01},
            "gate_sparsity": 0.05,
            "output_l2": 0.1,
        },
        {"net": {"activation": "relu", "hidden": [32, 16, 8]}, "ppo": {"normalize_advantages": False, "clip_range": 0.05}},
        {"net": {"activation": "elu", "gate": True}, "ppo": {"clip_value": 0.5}, "gate_sparsity": 0.02},
    ],
)
def test_lean_update_matches_the_reference(case):
    net = NetConfig(**case["net"])
    cfg = PPOConfig(num_envs=16, rollout_steps=32, minibatch_size=128, epochs=3, learning_rate=3e-3, **case["ppo"])
    policy, value, rollout, adv, ret = make_case(net)
    ref_policy, ref_value = copy.deepcopy(policy), copy.deepcopy(value)
    extra = {k: case[k] for k in ("gate_sparsity", "output_l2") if k in case}

    ref_opt = torch.optim.Adam([*ref_policy.parameters(), *ref_value.parameters()], lr=cfg.learning_rate, eps=1e-5, fused=True)
    ref_stats = ppo_update(ref_policy, ref_value, ref_opt, rollout, adv, ret, cfg, torch.Generator().manual_seed(1), **extra)
    lean = LeanUpdater(policy, value, cfg.learning_rate)
    stats = lean.update(rollout, adv, ret, cfg, torch.Generator().manual_seed(1), **extra)

    initial = make_case(net)
    start = [*initial[0].parameters(), *initial[1].parameters()]
    for (name, p), (_, q), p0 in zip(
        [*policy.named_parameters(), *value.named_parameters()],
        [*ref_policy.named_parameters(), *ref_value.named_parameters()],
        start,
        strict=True,
    ):
        assert not torch.equal(q, p0), f"{name} did not move: the comparison would prove nothing"
        torch.testing.assert_close(p, q, atol=2e-5, rtol=1e-4, msg=name)
    for key in ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction"):
        assert stats[key] == pytest.approx(ref_stats[key], rel=1e-4, abs=1e-6), key
    if net.gate:
        assert stats["gate"] == pytest.approx(ref_stats["gate"], rel=1e-4)


def test_lean_update_moves_the_parameters_and_keeps_them_views_of_one_buffer():
    policy, value, rollout, adv, ret = make_case(NetConfig())
    before = [p.detach().clone() for p in policy.parameters()]
    lean = LeanUpdater(policy, value, 1e-3)
    for p in [*policy.parameters(), *value.parameters()]:
        assert p.data_ptr() >= lean.flat.data_ptr()  # a view into the flat buffer
    cfg = PPOConfig(num_envs=16, rollout_steps=32, minibatch_size=128, epochs=2)
    lean.update(rollout, adv, ret, cfg, torch.Generator().manual_seed(0))
    assert any(not torch.equal(b, p) for b, p in zip(before, policy.parameters(), strict=True))
    torch.testing.assert_close(torch.cat([p.detach().reshape(-1) for p in [*policy.parameters(), *value.parameters()]]), lean.flat.detach())


def test_lean_update_refuses_an_activation_it_does_not_know():
    from calnet_core.util.errors import ConfigError

    policy, value, *_ = make_case(NetConfig())
    policy.mean[1] = torch.nn.Sigmoid()  # no NetConfig makes it: a network built by hand
    with pytest.raises(ConfigError, match="expects tanh, relu or elu networks, found another activation"):
        LeanUpdater(policy, value, 1e-3)


def test_a_config_that_names_the_one_update_loads_and_the_removed_one_is_refused():
    from calnet_core.learn.config import TrainConfig, defaults_for
    from calnet_core.util.errors import ConfigError

    assert "update" not in TrainConfig.load(None, ["ppo.update='lean'"], defaults_for("base")).ppo.model_dump()
    with pytest.raises(ConfigError, match="the autograd update was removed"):
        TrainConfig.load(None, ["ppo.update='reference'"], defaults_for("base"))


def test_flat_adam_takes_torch_adams_steps_and_resumes_from_either_state():
    from calnet_core.learn.lean import FlatAdam

    torch.manual_seed(0)
    grads = [0.01 * torch.randn(500) for _ in range(60)]
    start = torch.randn(500)
    mine, theirs = torch.nn.Parameter(start.clone()), torch.nn.Parameter(start.clone())
    flat = FlatAdam(mine, 3e-3)
    adam = torch.optim.Adam([theirs], lr=3e-3, eps=1e-5, fused=True)
    for g in grads[:30]:
        mine.grad, theirs.grad = g.clone(), g.clone()
        flat.step(), adam.step()
    assert (mine.detach() - start).abs().min() > 1e-5  # every parameter moved ...
    torch.testing.assert_close(mine.detach(), theirs.detach(), rtol=0, atol=1e-6)  # ... as torch's did, to rounding
    # a state saved by torch's Adam (an old checkpoint) resumes here; ours resumes bit for bit
    resumed, again = FlatAdam(theirs.detach().clone().requires_grad_(), 1.0), FlatAdam(mine.detach().clone().requires_grad_(), 1.0)
    resumed.load_state_dict(adam.state_dict())
    again.load_state_dict(flat.state_dict())
    assert (resumed.steps, resumed.lr, again.steps, again.lr) == (30, 3e-3, 30, 3e-3)
    for g in grads[30:]:
        for opt in (flat, adam, resumed, again):
            opt_param = opt.param if isinstance(opt, FlatAdam) else theirs
            opt_param.grad = g.clone()
            opt.step()
    assert torch.equal(again.param.detach(), mine.detach())
    torch.testing.assert_close(resumed.param.detach(), theirs.detach(), rtol=0, atol=1e-6)
    torch.testing.assert_close(mine.detach(), theirs.detach(), rtol=0, atol=1e-6)


def test_statistics_taken_at_the_end_equal_those_taken_at_each_step():
    """A minibatch's KL taken at its step (what target_kl needs) and from the rows kept for the end of
    the update give the same mean to the bit, and the same update: target_kl = 1e9 never stops."""
    out = {}
    for target_kl in (None, 1e9):
        policy, value, rollout, adv, ret = make_case(NetConfig(gate=True))
        cfg = PPOConfig(num_envs=16, rollout_steps=32, minibatch_size=128, epochs=3, learning_rate=3e-3, target_kl=target_kl)
        lean = LeanUpdater(policy, value, cfg.learning_rate)
        stats = lean.update(rollout, adv, ret, cfg, torch.Generator().manual_seed(1))
        out[target_kl] = stats, lean.flat.detach().clone()
    (deferred, weights), (at_once, weights_at_once) = out[None], out[1e9]
    assert deferred["approx_kl"] > 0
    assert deferred == at_once
    assert torch.equal(weights, weights_at_once)
