"""Evaluation during training (``eval`` in the config): rows in the metrics, the best module kept,
a stop at the first evaluation that passes, and the training's own randomness untouched."""

from __future__ import annotations

import pytest
import torch

from calnet_core.cascade.chain import load_cascade
from calnet_core.learn.config import TrainConfig, default_base_task, defaults_for
from calnet_core.learn.train import train_attribute, train_base, train_gym
from calnet_core.policy.module import PolicyModule
from calnet_core.tasks.task import TaskSpec
from calnet_core.util.errors import CalnetError, ConfigError

FAST = [
    "curriculum.enabled=false",
    "checkpoint_every=0",
    "ppo.num_envs=16",
    "ppo.rollout_steps=32",
    "ppo.minibatch_size=256",
    "ppo.lr_schedule='constant'",
]


def base_config(*sets: str) -> TrainConfig:
    cfg = TrainConfig.load(None, [*FAST, *sets], defaults_for("base"))
    return cfg.model_copy(update={"task": default_base_task("ball2d")})


def weights(result) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in result.module.state_dict().items()}


@pytest.mark.slow
def test_evaluations_are_rows_of_the_metrics_and_leave_the_training_as_it_was(tmp_path):
    plain = train_base(base_config("total_steps=20480"), progress=False)
    watched = train_base(base_config("total_steps=20480", "eval.every=8192", "eval.episodes=20"), tmp_path / "run", progress=False)
    a, b = weights(plain), weights(watched)
    assert all(torch.equal(a[k], b[k]) for k in a)  # evaluating does not draw on training's generators
    rows = [r for r in watched.metrics if "eval_clean_success" in r]
    assert [r["steps"] for r in rows] == [8192, 16384]  # the first iteration at or past each multiple
    assert all(0 <= r["eval_success"] <= 1 and "eval_return" in r for r in rows)
    best = PolicyModule.load(tmp_path / "run" / "best.safetensors").meta
    top = max(rows, key=lambda r: r["eval_clean_success"])
    assert best.evaluation is not None and best.evaluation["clean_success"] == top["eval_clean_success"]
    assert best.steps == best.evaluation["steps"] and best.status == "checkpoint"
    final = watched.module.meta.evaluation
    assert final is not None and final["steps"] == 16384
    assert not any("eval_success" in r for r in plain.metrics)


@pytest.mark.slow
def test_training_stops_at_the_first_evaluation_that_passes(tmp_path):
    cfg = base_config("total_steps=300000", "eval.every=8192", "eval.episodes=40", "eval.metric='success'", "eval.stop_at=0.9")
    result = train_base(cfg, tmp_path / "run", progress=False)
    rows = [r for r in result.metrics if "eval_success" in r]
    assert rows[-1]["eval_success"] >= 0.9 and all(r["eval_success"] < 0.9 for r in rows[:-1])
    assert result.metrics[-1] is rows[-1]  # no iteration after the one that passed
    meta = result.module.meta
    assert meta.steps == rows[-1]["steps"] < 300000 and meta.status == "complete"
    assert meta.evaluation is not None and meta.evaluation["success"] == rows[-1]["eval_success"]


@pytest.mark.slow
def test_two_workers_stop_together_at_the_evaluation_that_passes(tmp_path):
    cfg = base_config("total_steps=300000", "workers=2", "eval.every=8192", "eval.episodes=40", "eval.metric='success'", "eval.stop_at=0.9")
    result = train_base(cfg, progress=False)  # a worker that did not stop would hang or fail the weights check
    assert result.module.meta.steps < 300000
    assert result.metrics[-1]["eval_success"] >= 0.9


@pytest.mark.slow
def test_a_compensate_module_is_evaluated_in_its_cascade_and_the_best_cascade_kept(tmp_path):
    cfg = TrainConfig.load(
        None, [*FAST, "total_steps=8192", "eval.every=4096", "eval.episodes=10", "attribute.name='obstacle'"], defaults_for("attribute")
    )
    from calnet_core.learn.train import train_base as tb

    base = tb(base_config("total_steps=4096"), tmp_path / "base", progress=False)
    assert base.module is not None
    result = train_attribute(cfg, tmp_path / "base" / "module.safetensors", tmp_path / "run", progress=False)
    rows = [r for r in result.metrics if "eval_clean_success" in r]
    assert [r["steps"] for r in rows] == [4096, 8192]
    best = load_cascade(tmp_path / "run" / "best_cascade.safetensors")
    assert [m.meta.attribute for m in best.modules] == ["reaching", "obstacle"]
    assert best.modules[1].meta.evaluation is not None


@pytest.mark.parametrize(
    "sets, message",
    [
        (["eval.stop_at=0.9"], "needs evaluations: expected every > 0, found 0"),
        (["eval.every=4096", "eval.stop_at=1.5"], "stop_at must be a rate in (0, 1]"),
        (["eval.every=4096", "eval.metric='speed'"], "eval.metric"),
        (["eval.every=4096", "eval.stop_after=2"], "stop_after = 2 needs a threshold: expected stop_at, found none"),
    ],
)
def test_bad_evaluation_settings_are_refused_in_one_line(sets, message):
    with pytest.raises(ConfigError) as info:
        base_config(*sets)
    assert message in str(info.value) and "\n" not in str(info.value)


@pytest.mark.slow
def test_an_evaluation_task_that_does_not_fit_is_refused_before_training(tmp_path):
    other = TaskSpec.from_dict({"robot": "arm2d", "attributes": [{"name": "reaching"}]}, where="test")
    cfg = base_config("total_steps=4096", "eval.every=2048").model_copy(deep=True)
    cfg.eval.task = other
    with pytest.raises(CalnetError) as info:
        train_base(cfg, tmp_path / "run", progress=False)
    assert "\n" not in str(info.value)
    assert not (tmp_path / "run" / "metrics.jsonl").exists() or not (tmp_path / "run" / "metrics.jsonl").read_text()


@pytest.mark.slow
def test_the_monolithic_baseline_is_evaluated_as_a_flat_policy(tmp_path):
    from calnet_core.learn.train import train_flat

    task = TaskSpec.from_dict({"robot": "ball2d", "attributes": [{"name": "reaching"}, {"name": "obstacle"}]}, where="test")
    cfg = base_config("total_steps=4096", "eval.every=2048", "eval.episodes=10").model_copy(update={"task": task})
    result = train_flat(cfg, tmp_path / "run", progress=False)
    rows = [r for r in result.metrics if "eval_clean_success" in r]
    assert [r["steps"] for r in rows] == [2048, 4096]
    assert PolicyModule.load(tmp_path / "run" / "best.safetensors").meta.scope == "task"


@pytest.mark.slow
def test_a_gymnasium_id_is_evaluated_on_its_return_only():
    cfg = TrainConfig.load(
        None,
        ["env_id='InvertedPendulum-v5'", "total_steps=4096", "checkpoint_every=0", "eval.every=2048", "eval.episodes=2"],
        defaults_for("ppo"),
    )
    with pytest.raises(ConfigError, match="expected eval.metric = 'return'"):
        train_gym(cfg, progress=False)
    cfg = cfg.model_copy(update={"eval": cfg.eval.model_copy(update={"metric": "return"})})
    result = train_gym(cfg, progress=False)
    assert [r["steps"] for r in result.metrics if "eval_return" in r] == [2048, 4096]  # 16 envs x 128 steps an iteration


def test_a_resumed_run_evaluates_where_the_first_would_have_and_keeps_a_better_best():
    from calnet_core.cascade.evaluate import TrainingEval
    from calnet_core.learn.config import EvalConfig

    found = iter([0.7, 0.9])
    kept: list[dict[str, float]] = []
    spec = EvalConfig(every=4096, stop_at=0.85)
    evaluator = TrainingEval(
        spec, lambda: {"clean_success": next(found), "success": 1.0, "return": 0.0}, kept.append, after=10_000, best=0.8
    )  # resumed at 10,000 steps, its best 0.8
    assert not evaluator.due(10_240) and evaluator.due(12_288)
    assert evaluator(12_288)["eval_clean_success"] == 0.7 and not kept and not evaluator.passed
    assert not evaluator.due(14_336) and evaluator.due(16_384)
    evaluator(16_384)
    assert [k["clean_success"] for k in kept] == [0.9] and evaluator.passed


def test_stop_after_waits_for_that_many_passing_evaluations_in_a_row():
    from calnet_core.cascade.evaluate import TrainingEval
    from calnet_core.learn.config import EvalConfig

    found = iter([0.97, 0.94, 0.96, 0.97])
    spec = EvalConfig(every=4096, stop_at=0.96, stop_after=2)
    evaluator = TrainingEval(spec, lambda: {"clean_success": next(found), "success": 1.0, "return": 0.0})
    passed = []
    for k in range(1, 5):
        evaluator(4096 * k)
        passed.append(evaluator.passed)
    assert passed == [False, False, False, True]  # one pass, broken, then two in a row
    single = TrainingEval(EvalConfig(every=4096, stop_at=0.96), lambda: {"clean_success": 0.97})
    single(4096)
    assert single.passed  # stop_after = 1, the default: the first pass stops
