"""The PPO loop: collect a rollout, update, and apply Algorithm 1, once per iteration.

The rollout is ``calnet_core.learn.collector``'s; the update ``calnet_core.learn.lean``'s. This
file holds ``Training``, one training between its iterations (the schedules of an iteration:
learning rate, compensate weight, action penalty; the curriculum step; the metrics row; the
stopping rule), and ``run_ppo``, the loop around it: evaluations, logging, checkpoints, Ctrl-C.

The three ways of running sit behind two interfaces: ``Peers`` (``calnet_core.learn.peers``:
one process, or a group of worker processes) and ``Rollouts`` (``calnet_core.learn.rollouts``:
collected when asked, or overlapped with the update in a thread).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import torch

from calnet_core.cascade.chain import Cascade
from calnet_core.cascade.evaluate import TrainingEval
from calnet_core.learn.collector import Collector, Source
from calnet_core.learn.config import TrainConfig
from calnet_core.learn.curriculum import Curriculum
from calnet_core.learn.group import Group
from calnet_core.learn.lean import LeanUpdater
from calnet_core.learn.peers import peers_of
from calnet_core.learn.ppo import learning_rate_at, ramp
from calnet_core.learn.rollouts import Overlapped, Rollouts, Synchronous
from calnet_core.learn.runlog import ProgressHook, RunLog
from calnet_core.learn.state import TrainState, load_optimizer_state, optimizer_state
from calnet_core.policy.module import ModuleMeta, PolicyModule
from calnet_core.tasks.episodes import summarize
from calnet_core.util.errors import ConfigError

__all__ = ["Training", "run_ppo", "seed_everything"]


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


Checkpoint = Callable[[int, Callable[[], TrainState] | None], None]


class Training:
    """One PPO training between its iterations: the schedules, the curriculum, the collector and
    the updater, and the counts (steps, iterations, the compensate weight) that a checkpoint and
    the module file record.

    Its lifecycle: built on a source and a module (or a checkpoint's state, ``resume``), then
    ``iterate()`` until ``over()``, each call one rollout, one curriculum step and one update,
    returning the iteration's metrics row; then ``close()`` (always, it stops the collector's
    thread) and ``finish()``, which leaves the module as its file will hold it. After each
    iteration the module holds the weights of the update and the normalizers of the rollout it
    learned from, so that an evaluation or a checkpoint then sees one defined state."""

    def __init__(
        self,
        source: Source,
        module: PolicyModule,
        config: TrainConfig,
        frozen: Cascade | None = None,
        weight_fixed: float | None = None,
        group: Group | None = None,
        resume: TrainState | None = None,
    ):
        ppo = config.ppo
        self.peers = peers_of(group)
        by_networks = group is not None and config.worker_split == "networks"
        self.local = self.peers.share(ppo, by_networks)  # this process's environments and minibatch rows
        if source.num_envs != self.local.num_envs:
            share = f"ppo.num_envs / workers = {ppo.num_envs} / {group.size}" if group is not None else "ppo.num_envs"
            raise ConfigError(f"expected {self.local.num_envs} environments ({share}), found {source.num_envs}")
        if resume is not None and ppo.overlap:
            raise ConfigError(
                "resuming a run with ppo.overlap = true is not supported (the rollout under way is not saved); expected a synchronous run"
            )
        self.source, self.module, self.config = source, module, config
        self.weight_fixed = weight_fixed
        self.compensate = module.meta.kind == "compensate"
        self.curriculum = Curriculum(config.curriculum)
        source.set_random_level(self.curriculum.level, config.curriculum.init_mode)
        module.train()
        module.requires_grad_(True)
        self.updater = LeanUpdater(module.policy, module.value, ppo.learning_rate, group, config.worker_split)
        comp = config.compensate
        self.regularizers = {
            "gate_sparsity": comp.gate_sparsity if self.compensate else 0.0,
            "output_l2": comp.output_l2 if self.compensate else 0.0,
        }
        self.generator = torch.Generator().manual_seed(config.seed)  # minibatch order (and, synchronous, action noise)
        # split by networks both processes shuffle the whole batch alike: rank 0's seed draws the order
        self.order = torch.Generator().manual_seed(self.peers.common_seed(config.seed)) if by_networks else self.generator
        if ppo.overlap:
            behaviour = Overlapped.behaviour_of(module)
            collector = Collector(
                source, behaviour, self.local, comp, config.seed, frozen, torch.Generator().manual_seed(config.seed + 1), self.peers
            )
            self.rollouts: Rollouts = Overlapped(collector, module)
        else:
            self.rollouts = Synchronous(Collector(source, module, self.local, comp, config.seed, frozen, self.generator, self.peers))
        self.collector = self.rollouts.collector
        self.steps, self.iteration, self.start = 0, 0, time.perf_counter()
        self.weight = weight_fixed if weight_fixed is not None else 1.0
        if resume is not None:
            self.collector.load_state(resume)
            self.curriculum.set_state(resume.facts["curriculum"])
            load_optimizer_state(self.updater.optimizer, resume.take("optimizer."), resume.facts["optimizer"])
            self.steps, self.iteration = int(resume.facts["steps"]), int(resume.facts["iteration"])
            self.weight = float(resume.facts["weight"])
            self.start -= float(resume.facts["elapsed"])
        self.resumable = self.rollouts.resumable and group is None and hasattr(source, "get_state")
        self.rollouts.start(*self.schedules(0))

    def schedules(self, at: int) -> tuple[float, float]:
        """The compensate weight and the action penalty of the rollout that starts at step ``at``."""
        comp = self.config.compensate
        if self.compensate and self.weight_fixed is None:
            return ramp(comp.weight_init, at, comp.weight_ramp_steps), penalty_at(self.config, at)
        return self.weight, penalty_at(self.config, at)

    def over(self) -> bool:
        """The budget is spent or, with a curriculum, its terminal level held (and the compensate
        weight's ramp done, and ``min_steps`` reached)."""
        if self.steps >= self.config.total_steps:
            return True
        weight_done = not self.compensate or self.weight_fixed is not None or self.weight >= 1.0
        return (
            self.iteration > 0
            and self.config.curriculum.enabled
            and self.curriculum.finished
            and weight_done
            and self.steps >= self.config.min_steps
        )

    def record(self) -> None:
        """Write the counts so far into the module's metadata (the weight the cascade uses)."""
        record_progress(self.module.meta, self.steps, self.iteration, self.curriculum, self.weight)

    def snapshot(self) -> TrainState:
        """The training state a checkpoint saves to resume from (only where ``resumable``: not with
        overlap, not with workers, not on a source without ``get_state``)."""
        state = TrainState(
            facts={
                "steps": self.steps,
                "iteration": self.iteration,
                "weight": self.weight,
                "seed": self.config.seed,
                "elapsed": time.perf_counter() - self.start,
                "curriculum": self.curriculum.get_state(),
            }
        )
        self.collector.save_state(state)
        arrays, facts = optimizer_state(self.updater.optimizer)
        state.put("optimizer.", arrays)
        state.facts["optimizer"] = facts
        return state

    def _finished_episodes(self) -> list[dict[str, Any]]:
        """The episodes that ended in the rollout (with workers, every process's, so that all take
        the same curriculum step and log the same row)."""
        return self.peers.episodes(self.collector.episodes.take())

    def _curriculum_step(self, finished: list[dict[str, Any]]) -> bool:
        """Algorithm 1 on the finished episodes; true if it raised the random level."""
        raised = self.curriculum.update([float(e[self.config.curriculum.metric]) for e in finished])
        if raised:
            self.source.set_random_level(self.curriculum.level)
        return raised

    def iterate(self) -> dict[str, Any]:
        """One iteration: rollout, curriculum step, update. Returns its metrics row."""
        ppo = self.config.ppo
        lr = learning_rate_at(ppo, self.steps, self.config.total_steps)
        self.updater.set_learning_rate(lr)
        self.weight, penalty = self.schedules(self.steps)
        rollout_start = time.perf_counter()
        rollout, advantages, returns = self.rollouts.take(self.weight, penalty)
        finished = self._finished_episodes()
        level_before = self.curriculum.level
        raised = self._curriculum_step(finished)
        following = self.steps + ppo.batch_size  # where the next rollout starts, if there is one
        self.rollouts.prefetch(self.schedules(following) if following < self.config.total_steps else None)
        update_start = time.perf_counter()
        stats = self.updater.update(rollout, advantages, returns, self.local, self.order, **self.regularizers)
        self.steps += ppo.batch_size
        self.iteration += 1
        now = time.perf_counter()
        row: dict[str, Any] = {
            "iteration": self.iteration,
            "steps": self.steps,
            "time": round(now - self.start, 3),
            "random_level": level_before,
            "level_raised": raised,
            "action_penalty": penalty,
            "queue_average": self.curriculum.queue_average(),
            "weight": self.weight,
            "learning_rate": lr,
            "std": float(self.module.policy.log_std.detach().exp().mean()),
            "fps": round(ppo.batch_size / (now - rollout_start)),
            "rollout_seconds": round(update_start - rollout_start, 4),
            "update_seconds": round(now - update_start, 4),
        }
        row.update(summarize(finished))
        row.update(stats)
        return row

    def close(self) -> None:
        """Stop collecting; a rollout under way ends first (before the source closes)."""
        self.rollouts.close()

    def finish(self) -> None:
        """The module as its file will hold it, to the last bit, in eval mode; with workers, the
        same in every process."""
        self.peers.check_identical(self.module)
        self.updater.release()
        self.module.eval()
        self.module.requires_grad_(False)
        self.record()
        meta = self.module.meta
        meta.init_mode, meta.seed = self.config.curriculum.init_mode, self.config.seed


def run_ppo(
    source: Source,
    module: PolicyModule,
    config: TrainConfig,
    *,
    frozen: Cascade | None = None,
    weight_fixed: float | None = None,
    log: RunLog | None = None,
    progress: ProgressHook | None = None,
    checkpoint: Checkpoint | None = None,
    resume: TrainState | None = None,
    stop: Callable[[], bool] | None = None,
    group: Group | None = None,
    evaluator: TrainingEval | None = None,
) -> bool:
    """Train ``module`` (bound to ``module.meta.instance``) on ``source`` until the curriculum is
    done or the step budget is spent. ``frozen`` (the earlier modules, as a cascade) gives a_{i-1}; the module's weight
    ramps unless ``weight_fixed`` is given.

    ``checkpoint(iteration, snapshot)`` is called every ``config.checkpoint_every`` iterations,
    where ``snapshot()`` gives the training state (``None`` when it cannot be saved); ``resume``
    continues from such a state, which ``module`` must match. ``stop()`` is asked after each
    iteration: if true, training ends there with a checkpoint. Returns False if it was stopped.
    ``evaluator`` evaluates the policy when due (``config.eval``); training ends, complete, at
    the first evaluation that passes.

    With ``group`` (``calnet_core.learn.group``) this process is one of ``group.size`` that train
    together: ``source`` holds its ``num_envs / size`` environments, each minibatch is
    ``minibatch_size / size`` of its samples, and steps count every process's."""
    run = Training(source, module, config, frozen, weight_fixed, group, resume)
    completed = True
    try:
        while not run.over():
            row = run.iterate()
            if evaluator is not None and evaluator.due(run.steps):
                run.record()
                row.update(evaluator(run.steps))
                module.train()  # evaluating froze it
                module.requires_grad_(True)
            solved = evaluator is not None and evaluator.passed
            if log is not None:
                log.write(row)
            if progress is not None:
                progress(row)
            due = bool(config.checkpoint_every) and run.iteration % config.checkpoint_every == 0
            stopping = stop is not None and stop()
            stopping, solved = run.peers.decide(stopping, solved)  # with workers, the same in every process
            if checkpoint is not None and (due or stopping):  # a stop always leaves a checkpoint to resume from
                run.record()
                checkpoint(run.iteration, run.snapshot if run.resumable else None)
            if stopping:
                completed = False
                break
            if solved:
                break
    finally:
        run.close()
    run.finish()
    return completed
