"""The PPO loop: collect a rollout, update, and apply Algorithm 1, once per iteration.

The rollout is ``calnet_core.collector``'s; the update ``calnet_core.ppo``'s. This file holds the
schedules of one iteration (learning rate, compensate weight, action penalty), the curriculum
step, the per-iteration metrics row, and the stopping rule.

With ``ppo.overlap`` the next rollout is collected in a thread while the learner updates on the
last one (the physics and torch's kernels release the GIL, so on two cores both run at once).
The collector acts with its own copy of the module (the *behaviour* module), refreshed with the
learner's weights once per iteration, so it is one update behind; the PPO ratio is taken against
the behaviour policy's log-probabilities, which the rollout holds. Everything the two threads
share is handed over at the join, in program order, and each has its own random generator, so
a seed still fixes the result.
"""

from __future__ import annotations

import copy
import hashlib
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np
import torch

from calnet_core.cascade import Cascade
from calnet_core.collector import Collector, Source
from calnet_core.config import TrainConfig
from calnet_core.curriculum import Curriculum
from calnet_core.episodes import summarize
from calnet_core.errors import ConfigError
from calnet_core.evaluate import TrainingEval
from calnet_core.lean import LeanUpdater
from calnet_core.module import ModuleMeta, PolicyModule
from calnet_core.parallel import Group, WorkerError
from calnet_core.ppo import ReferenceUpdater, learning_rate_at, ramp
from calnet_core.runlog import ProgressHook, RunLog
from calnet_core.state import TrainState, load_optimizer_state, optimizer_state

__all__ = ["run_ppo", "seed_everything"]


def seed_everything(seed: int, torch_threads: int) -> None:
    """Seed torch's global generator (network initialization) and set its thread count."""
    torch.manual_seed(seed)
    torch.set_num_threads(torch_threads)


def penalty_at(config: TrainConfig, steps: int) -> float:
    """The action penalty c, constant or moving linearly to ``action_penalty_end`` over the budget."""
    comp = config.compensate
    if comp.action_penalty_end is None:
        return comp.action_penalty
    return comp.action_penalty + (comp.action_penalty_end - comp.action_penalty) * min(1.0, steps / config.total_steps)


def record_progress(meta: ModuleMeta, steps: int, iterations: int, curriculum: Curriculum, weight: float) -> None:
    """What a module file says of its training so far (checkpoints and the final module alike)."""
    meta.steps, meta.iterations, meta.random_level, meta.weight = steps, iterations, curriculum.level, weight


def sync_weights(target: PolicyModule, source: PolicyModule) -> None:
    """Copy the policy and value weights (not the normalizers) of ``source`` into ``target``."""
    with torch.no_grad():
        for net in ("policy", "value"):
            for t, s in zip(getattr(target, net).parameters(), getattr(source, net).parameters(), strict=True):
                t.copy_(s)


def sync_normalizers(target: PolicyModule, source: PolicyModule) -> None:
    target.obs_norm.load_state_dict(source.obs_norm.state_dict())
    target.value_norm.load_state_dict(source.value_norm.state_dict())


def check_identical(group: Group, module: PolicyModule) -> None:
    """The processes of a data-parallel run end with the same weights and normalizers, bit for bit."""
    digest = hashlib.sha256()
    for tensor in module.state_dict().values():
        digest.update(tensor.detach().contiguous().numpy().tobytes())
    mine = np.frombuffer(digest.digest()[:8], dtype=np.int64)
    if not (group.allgather("check", mine) == mine).all():
        raise WorkerError(f"the {group.size} processes of a data-parallel run ended with different weights; "
                          "expected the same in each (report this as a bug)")


Checkpoint = Callable[[int, Callable[[], TrainState] | None], None]


def run_ppo(source: Source, module: PolicyModule, config: TrainConfig, *,
            prefix: Cascade | None = None, weight_fixed: float | None = None,
            log: RunLog | None = None, progress: ProgressHook | None = None,
            checkpoint: Checkpoint | None = None, resume: TrainState | None = None,
            stop: Callable[[], bool] | None = None, group: Group | None = None,
            evaluator: TrainingEval | None = None) -> bool:
    """Train ``module`` (bound to ``module.meta.instance``) on ``source`` until the curriculum is
    done or the step budget is spent. ``prefix`` (frozen) gives a_{i-1}; the module's weight
    ramps unless ``weight_fixed`` is given.

    ``checkpoint(iteration, snapshot)`` is called every ``config.checkpoint_every`` iterations,
    where ``snapshot()`` gives the training state (``None`` when it cannot be saved); ``resume``
    continues from such a state, which ``module`` must match. ``stop()`` is asked after each
    iteration: if true, training ends there with a checkpoint. Returns False if it was stopped.
    ``evaluator`` evaluates the policy when due (``config.eval``); training ends, complete, at
    the first evaluation that passes.

    With ``group`` (``calnet_core.parallel``) this process is one of ``group.size`` that train
    together: ``source`` holds its ``num_envs / size`` environments, each minibatch is
    ``minibatch_size / size`` of its samples, and steps count every process's."""
    ppo, comp, meta = config.ppo, config.compensate, module.meta
    local = ppo  # this process's share of the minibatch
    if group is not None:
        local = ppo.model_copy(update={"num_envs": ppo.num_envs // group.size,
                                       "minibatch_size": ppo.minibatch_size // group.size})
        if source.num_envs != local.num_envs:
            raise ConfigError(f"rank {group.rank} of {group.size} expected {local.num_envs} environments, "
                              f"found {source.num_envs}")
    compensate = meta.kind == "compensate"
    curriculum = Curriculum(config.curriculum)
    source.set_random_level(curriculum.level, config.curriculum.init_mode)
    module.train()
    module.requires_grad_(True)
    if ppo.update == "lean":
        updater: LeanUpdater | ReferenceUpdater = LeanUpdater(module.policy, module.value, ppo.learning_rate, group)
    else:
        updater = ReferenceUpdater(module.policy, module.value, ppo.learning_rate)
    regularizers = {"gate_sparsity": comp.gate_sparsity if compensate else 0.0,
                    "output_l2": comp.output_l2 if compensate else 0.0}
    generator = torch.Generator().manual_seed(config.seed)  # minibatch order (and, synchronous, action noise)
    behaviour = module
    if ppo.overlap:
        behaviour = copy.deepcopy(module)
        behaviour.requires_grad_(False)
    collector = Collector(source, behaviour, config, prefix,
                          torch.Generator().manual_seed(config.seed + 1) if ppo.overlap else generator, group)
    executor = ThreadPoolExecutor(1, thread_name_prefix="calnet-collector") if ppo.overlap else None
    steps, iteration, start = 0, 0, time.perf_counter()
    weight = weight_fixed if weight_fixed is not None else 1.0
    if resume is not None:
        if ppo.overlap:
            raise ConfigError("resuming a run with ppo.overlap = true is not supported (the rollout under way "
                              "is not saved); expected a synchronous run")
        collector.load_state(resume)
        curriculum.set_state(resume.facts["curriculum"])
        load_optimizer_state(updater.optimizer, resume.take("optimizer."), resume.facts["optimizer"])
        steps, iteration, weight = int(resume.facts["steps"]), int(resume.facts["iteration"]), float(resume.facts["weight"])
        start -= float(resume.facts["elapsed"])

    resumable = not ppo.overlap and group is None and hasattr(source, "get_state")

    def snapshot() -> TrainState:
        state = TrainState(facts={"steps": steps, "iteration": iteration, "weight": weight, "seed": config.seed,
                                  "elapsed": time.perf_counter() - start, "curriculum": curriculum.get_state()})
        collector.save_state(state)
        arrays, facts = optimizer_state(updater.optimizer)
        state.put("optimizer.", arrays)
        state.facts["optimizer"] = facts
        return state

    def take_checkpoint() -> None:
        assert checkpoint is not None
        if behaviour is not module:
            sync_normalizers(module, behaviour)
        record_progress(meta, steps, iteration, curriculum, weight)
        checkpoint(iteration, snapshot if resumable else None)

    def schedules(at: int) -> tuple[float, float]:
        w = ramp(comp.weight_init, at, comp.weight_ramp_steps) if compensate and weight_fixed is None else weight
        return w, penalty_at(config, at)

    def done() -> bool:
        """Without a curriculum the budget is the only end; with one, its terminal level and hold
        (and the compensate weight's ramp, and ``min_steps``)."""
        weight_done = not compensate or weight_fixed is not None or weight >= 1.0
        return config.curriculum.enabled and curriculum.finished and weight_done and steps >= config.min_steps

    completed = True
    pending: Future | None = None
    if executor is not None:
        pending = executor.submit(collector.collect, *schedules(0))
    try:
        while steps < config.total_steps and not (iteration > 0 and done()):
            lr = learning_rate_at(ppo, steps, config.total_steps)
            updater.set_learning_rate(lr)
            weight, penalty = schedules(steps)
            rollout_start = time.perf_counter()
            if pending is None:
                rollout, advantages, returns = collector.collect(weight, penalty)
            else:  # the rollout collected during the last update; start the next with the weights so far
                rollout, advantages, returns = pending.result()
            finished = collector.episodes.take()
            if group is not None:  # every process's episodes, so that all take the same curriculum step
                finished = [e for part in group.allgather_json("episodes", finished) for e in part]
            level_before = curriculum.level
            raised = curriculum.update([float(e[config.curriculum.metric]) for e in finished])  # "return", "success" or "clean"
            if raised:
                source.set_random_level(curriculum.level)
            pending = None
            if executor is not None and steps + ppo.batch_size < config.total_steps:
                sync_weights(behaviour, module)
                pending = executor.submit(collector.collect, *schedules(steps + ppo.batch_size))
            update_start = time.perf_counter()
            stats = updater.update(rollout, advantages, returns, local, generator, **regularizers)
            steps += ppo.batch_size
            iteration += 1
            now = time.perf_counter()
            row: dict[str, Any] = {"iteration": iteration, "steps": steps, "time": round(now - start, 3),
                                   "random_level": level_before, "level_raised": raised, "action_penalty": penalty,
                                   "queue_average": curriculum.queue_average(), "weight": weight,
                                   "learning_rate": lr, "std": float(module.policy.log_std.detach().exp().mean()),
                                   "fps": round(ppo.batch_size / (now - rollout_start)),
                                   "rollout_seconds": round(update_start - rollout_start, 4),
                                   "update_seconds": round(now - update_start, 4)}
            row.update(summarize(finished))
            row.update(stats)
            if evaluator is not None and evaluator.due(steps):
                if behaviour is not module:
                    sync_normalizers(module, behaviour)
                record_progress(meta, steps, iteration, curriculum, weight)  # the weight the cascade uses
                row.update(evaluator(steps))
                module.train()  # evaluating froze it
                module.requires_grad_(True)
            solved = evaluator is not None and evaluator.passed
            if log is not None:
                log.write(row)
            if progress is not None:
                progress(row)
            due = bool(config.checkpoint_every) and iteration % config.checkpoint_every == 0
            stopping = stop is not None and stop()
            if group is not None:  # rank 0's Ctrl-C (bit 0) and pass (bit 1) stop every process at the same iteration
                flags = group.allgather("flag", np.array([int(stopping) | 2 * int(solved)], dtype=np.int64))
                stopping, solved = bool((flags & 1).any()), bool((flags & 2).any())
            if checkpoint is not None and (due or stopping):  # a stop always leaves a checkpoint to resume from
                take_checkpoint()
            if stopping:
                completed = False
                break
            if solved:
                break
    finally:
        if executor is not None:
            if pending is not None:
                pending.cancel()
                try:
                    pending.result()  # a rollout already under way: let it end before the source closes
                except Exception:
                    pass
            executor.shutdown(wait=True)
    if behaviour is not module:
        sync_normalizers(module, behaviour)
    if group is not None:
        check_identical(group, module)
    updater.release()  # the module as its file will hold it, to the last bit
    module.eval()
    module.requires_grad_(False)
    record_progress(meta, steps, iteration, curriculum, weight)
    meta.init_mode, meta.seed = config.curriculum.init_mode, config.seed
    return completed
