"""Data-parallel training (calnet_core.learn.group): workers that average gradients each minibatch."""

from __future__ import annotations

import multiprocessing as mp
import threading
import time

import numpy as np
import pytest
import torch

from calnet_core.learn.config import TrainConfig, default_base_task, defaults_for
from calnet_core.learn.group import WorkerError, channel_sizes, join_group, make_group
from calnet_core.learn.lean import LeanUpdater
from calnet_core.learn.ppo import PPOConfig, Rollout
from calnet_core.learn.train import train_base, train_flat
from calnet_core.policy.nets import GaussianPolicy, NetConfig, ValueNet
from calnet_core.util.errors import ConfigError


def small_config(*sets: str) -> TrainConfig:
    cfg = TrainConfig.load(
        None,
        ["curriculum.enabled=false", "checkpoint_every=0", "ppo.num_envs=16", "ppo.rollout_steps=32", "ppo.minibatch_size=256", *sets],
        defaults_for("base"),
    )
    return cfg.model_copy(update={"task": default_base_task("ball2d")})


def tensors(result) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in result.module.state_dict().items()}


@pytest.mark.slow
def test_two_workers_learn_reaching_and_a_seed_fixes_the_result():
    cfg = small_config("total_steps=49152", "workers=2", "ppo.lr_schedule='constant'")
    first, again = train_base(cfg, progress=False), train_base(cfg, progress=False)
    a, b = tensors(first), tensors(again)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    # every process's episodes count: 16 environments' worth, not rank 0's 8
    assert first.metrics[-1]["steps"] == 49152 and first.metrics[-1]["fps"] > 0
    late = [row["success_rate"] for row in first.metrics[-10:] if "success_rate" in row]
    assert late and sum(late) / len(late) >= 0.8, late
    assert first.module.meta.train_config["workers"] == 2


@pytest.mark.slow
def test_two_workers_split_by_networks_learn_reaching_and_a_seed_fixes_the_result():
    cfg = small_config("total_steps=49152", "workers=2", "worker_split='networks'", "ppo.lr_schedule='constant'")
    first, again = train_base(cfg, progress=False), train_base(cfg, progress=False)
    a, b = tensors(first), tensors(again)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    short = [
        tensors(train_base(small_config("total_steps=4096", "workers=2", f"worker_split='{split}'"), progress=False))
        for split in ("data", "networks")
    ]
    assert not all(torch.equal(short[0][k], short[1][k]) for k in a)  # a different split is a different run
    late = [row["success_rate"] for row in first.metrics[-10:] if "success_rate" in row]
    assert late and sum(late) / len(late) >= 0.8, late
    assert first.module.meta.train_config["worker_split"] == "networks"


@pytest.mark.slow
def test_the_start_method_does_not_change_a_training(monkeypatch):
    """Workers from the forkserver (calnet imported once) train what spawned ones do, bit for bit."""
    import calnet_core.learn.group as parallel

    cfg = small_config("total_steps=4096", "workers=2")
    forked = tensors(train_base(cfg, progress=False))
    assert parallel.context().get_start_method() == "forkserver"  # Linux has one
    monkeypatch.setattr(parallel, "context", lambda: mp.get_context("spawn"))
    spawned = tensors(train_base(cfg, progress=False))
    assert forked.keys() == spawned.keys() and all(torch.equal(forked[k], spawned[k]) for k in forked)


def _updated(policy: GaussianPolicy, value: ValueNet, rollout: Rollout, adv, ret, cfg: PPOConfig, group=None):
    updater = LeanUpdater(policy, value, 1e-3, group)
    updater.update(rollout, adv, ret, cfg, torch.Generator().manual_seed(0))
    return updater.flat.detach().clone()


def test_averaged_gradients_of_two_halves_are_the_update_on_the_whole_minibatch():
    """Two ranks (threads here, on one shared buffer), each with half the samples, take the step
    that one process takes on all of them: the gradient of a mean is the mean of the halves'."""
    torch.manual_seed(0)
    net = NetConfig(gate=True)
    policy, value = GaussianPolicy(6, 2, net, gate_inputs=4), ValueNet(6, net)
    rollout = Rollout.empty(8, 16, 6, 6, 2)
    rollout.policy_in.normal_()
    rollout.value_in.normal_()
    rollout.actions.normal_()
    with torch.no_grad():
        rollout.log_probs.copy_(policy.log_prob(rollout.policy_in, rollout.actions)[0] + 0.05)
    adv, ret = torch.randn(8, 16), torch.randn(8, 16)
    # one epoch, one minibatch of everything, no advantage normalization (a per-minibatch statistic)
    whole = PPOConfig(num_envs=16, rollout_steps=8, minibatch_size=128, epochs=1, normalize_advantages=False)
    half = PPOConfig(num_envs=8, rollout_steps=8, minibatch_size=64, epochs=1, normalize_advantages=False)
    initial = torch.cat([p.detach().reshape(-1) for net in (policy, value) for p in net.parameters()])
    reference = _updated(*_copies(policy, value), rollout, adv, ret, whole)
    assert (reference - initial).abs().max() > 1e-4  # the step moved the weights

    grad_size = sum(p.numel() for net in (policy, value) for p in net.parameters())
    group0, handles = make_group(2, channel_sizes(grad_size, 1, 64))
    groups = [group0, join_group(1, 2, handles)]
    results: list[torch.Tensor | None] = [None, None]

    def rank(r: int) -> None:
        cols = slice(8 * r, 8 * r + 8)
        results[r] = _updated(*_copies(policy, value), _envs(rollout, cols), adv[:, cols], ret[:, cols], half, groups[r])

    _on_two_ranks(rank)
    assert results[0] is not None and results[1] is not None
    assert torch.equal(results[0], results[1])  # both ranks hold the same weights, bit for bit
    assert torch.allclose(results[0], reference, atol=1e-6), (results[0] - reference).abs().max()


@pytest.mark.parametrize(
    "ppo",
    [
        {},
        {"clip_value": 0.2, "target_kl": 0.002, "ent_coef": 0.01},
    ],
)
def test_split_by_networks_is_the_one_process_update_on_the_whole_batch(ppo):
    """Two ranks (threads on one shared buffer), each with its half of the environments, swap
    their rollouts, and rank 0 updates the policy (gate included), rank 1 the value network: both
    end with the same weights, bit for bit, and with what one process updating both networks on
    the whole batch in the same minibatch order ends with (up to the rounding of the norm)."""
    torch.manual_seed(0)
    net = NetConfig(gate=True, out_init_scale=1.0)
    policy, value = GaussianPolicy(6, 2, net, gate_inputs=4), ValueNet(5, net)
    rollout = Rollout.empty(8, 16, 6, 5, 2)
    rollout.policy_in.normal_()
    rollout.value_in.normal_()
    with torch.no_grad():
        mean = policy(rollout.policy_in)
        rollout.actions.copy_(mean + 0.6 * torch.randn_like(mean))
        rollout.log_probs.copy_(policy.log_prob(rollout.policy_in, rollout.actions)[0] + 0.05 * torch.randn(8, 16))
        rollout.values.copy_(value(rollout.value_in) + 0.1 * torch.randn(8, 16))
    adv, ret = torch.randn(8, 16), torch.randn(8, 16)
    cfg = PPOConfig(num_envs=16, rollout_steps=8, minibatch_size=32, epochs=3, learning_rate=3e-3, **ppo)
    extra = {"gate_sparsity": 0.05, "output_l2": 0.1}
    initial = torch.cat([p.detach().reshape(-1) for net in (policy, value) for p in net.parameters()])
    one = LeanUpdater(*_copies(policy, value), cfg.learning_rate)
    one_stats = one.update(rollout, adv, ret, cfg, torch.Generator().manual_seed(3), **extra)
    reference = one.flat.detach().clone()
    assert (reference - initial).abs().max() > 1e-3  # the update moved the weights

    grad_size = initial.numel()
    width = 6 + 2 + 5 + 6  # the policy's and value's inputs, the actions and six columns
    group0, handles = make_group(2, channel_sizes(grad_size, 1, 64, 8 * 8 * width))
    groups = [group0, join_group(1, 2, handles)]
    results: list = [None, None]

    def rank(r: int) -> None:
        cols = slice(8 * r, 8 * r + 8)
        part = _envs(rollout, cols)
        updater = LeanUpdater(*_copies(policy, value), cfg.learning_rate, groups[r], split="networks")
        whole, whole_adv, whole_ret = updater._whole_batch(part, adv[:, cols], ret[:, cols])
        swapped = all(torch.equal(getattr(whole, k), getattr(rollout, k)) for k in rollout.__dataclass_fields__)
        swapped = swapped and torch.equal(whole_adv, adv) and torch.equal(whole_ret, ret)
        stats = updater.update(part, adv[:, cols], ret[:, cols], cfg, torch.Generator().manual_seed(3), **extra)
        results[r] = (updater.flat.detach().clone(), stats, updater.optimizer.exp_avg.numel(), swapped)

    _on_two_ranks(rank)
    assert results[0] is not None and results[1] is not None
    (w0, s0, adam0, swapped0), (w1, s1, adam1, swapped1) = results
    assert swapped0 and swapped1  # each rank rebuilt the whole rollout from the two halves
    assert torch.equal(w0, w1)  # both ranks hold the same weights, bit for bit
    torch.testing.assert_close(w0, reference, atol=1e-6, rtol=1e-5)
    assert adam0 + adam1 == grad_size and adam0 == sum(p.numel() for p in policy.parameters())  # each its own part
    assert s0 == s1  # the same statistics in both: the policy's from rank 0, the value loss from rank 1
    for key, value_ in one_stats.items():
        assert s0[key] == pytest.approx(value_, rel=1e-4, abs=1e-6), key


def _envs(rollout: Rollout, cols: slice) -> Rollout:
    """The rollout of the environments ``cols`` (a rank's share), as its own tensors."""
    return Rollout(**{k: getattr(rollout, k)[:, cols].clone() for k in rollout.__dataclass_fields__})


def _on_two_ranks(rank) -> None:
    """Run ``rank(0)`` and ``rank(1)`` at once, as threads on one shared buffer."""
    threads = [threading.Thread(target=rank, args=(r,)) for r in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)


def _copies(policy: GaussianPolicy, value: ValueNet) -> tuple[GaussianPolicy, ValueNet]:
    import copy

    return copy.deepcopy(policy), copy.deepcopy(value)


def _exit_at_once() -> None:
    pass


def test_a_worker_that_ends_stops_the_others_with_an_error_not_a_hang():
    group, _ = make_group(2, channel_sizes(4, 1, 64))
    peer = mp.get_context("spawn").Process(target=_exit_at_once)
    peer.start()
    peer.join()
    group.peers.append(peer)
    start = time.perf_counter()
    with pytest.raises(WorkerError, match="a training worker ended while rank 0 waited"):
        group.barrier()
    assert time.perf_counter() - start < 10


@pytest.mark.parametrize(
    ("sets", "message"),
    [
        (["workers=3"], "ppo.num_envs must be a multiple of workers = 3, found 16"),
        (["workers=2", "ppo.minibatch_size=255"], "ppo.minibatch_size must be a multiple of workers = 2, found 255"),
        (["workers=2", "ppo.overlap=true"], "workers > 1 and ppo.overlap = true do not go together"),
        (
            ["workers=4", "worker_split='networks'"],
            "worker_split = 'networks' splits the update between the policy and the value network: expected workers = 2, found 4",
        ),
    ],
)
def test_a_config_with_workers_that_cannot_split_is_refused(sets, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        small_config(*sets)


@pytest.mark.slow
def test_the_baseline_refuses_workers():
    with pytest.raises(ConfigError, match="trains in one process: expected workers = 1, found 2"):
        train_flat(small_config("workers=2", "total_steps=512"), progress=False)


def test_the_pipeline_returns_every_ranks_previous_post_in_rank_order():
    group0, handles = make_group(2, channel_sizes(4, 1, 64))
    groups = [group0, join_group(1, 2, handles)]
    seen: list[list] = [[], []]

    def rank(r: int) -> None:
        for k in range(50):
            if r == 1 and k % 7 == 0:
                time.sleep(0.002)  # one rank lags now and then: the other runs at most one post ahead
            out = groups[r].pipeline("norm", np.array([10.0 * k + r]))
            seen[r].append(None if out is None else out[:, 0].tolist())

    _on_two_ranks(rank)
    expected = [None] + [[10.0 * (k - 1), 10.0 * (k - 1) + 1] for k in range(1, 50)]
    assert seen[0] == expected and seen[1] == expected


def test_the_full_demo_trains_in_two_workers_and_the_quick_one_in_one():
    from calnet_core.apps.demo import BUDGETS, _config

    for kind in ("base", "attribute"):
        full = _config(kind, BUDGETS["full"][kind if kind == "base" else "obstacle"], 0, quick=False)
        quick = _config(kind, 16_384, 0, quick=True)
        assert (full.workers, full.nthread) == (2, 1) and (quick.workers, quick.nthread) == (1, 2)
        assert full.eval_threads == quick.eval_threads == 2  # its evaluations use both cores too
        envs = (full.ppo.num_envs, full.ppo.rollout_steps)
        assert envs == ((128, 32) if kind == "base" else (256, 16))  # 4,096 steps a rollout either way


@pytest.mark.slow
def test_the_cli_takes_workers_and_refuses_a_count_that_does_not_divide_the_envs(tmp_path):
    from typer.testing import CliRunner

    from calnet_cli.main import app

    r = CliRunner().invoke(app, ["train", "base", "--steps", "1024", "--workers", "3", "-q", "--out", str(tmp_path / "r")])
    assert r.exit_code != 0 and "Traceback" not in r.output
    assert "ppo.num_envs must be a multiple of workers = 3, found 64" in r.output
    assert not (tmp_path / "r" / "module.safetensors").exists()


@pytest.mark.slow
def test_ctrl_c_stops_both_workers_at_the_same_iteration_with_an_interrupted_module(tmp_path):
    import json
    import os
    import signal
    import subprocess
    import sys

    from calnet_core.policy.module import read_file

    run = tmp_path / "run"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "calnet_cli.main",
            "train",
            "base",
            "--steps",
            "2000000",
            "--workers",
            "2",
            "-q",
            "-s",
            "ppo.num_envs=16",
            "-s",
            "ppo.rollout_steps=32",
            "-s",
            "ppo.minibatch_size=256",
            "-s",
            "checkpoint_every=2",
            "--out",
            str(run),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    start = time.monotonic()
    while not (run / "checkpoints" / "iter_00004.safetensors").exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - start < 120
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: to the whole process group, the worker too
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "cannot be resumed" in err and "worker" not in err.replace("workers = 2", "")
    _, meta = read_file(run / "module.safetensors")
    assert meta["status"] == "interrupted" and 4 <= meta["iterations"] < 1000
    assert len((run / "metrics.jsonl").read_text().splitlines()) == meta["iterations"]
    assert json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])["iteration"] == meta["iterations"]
