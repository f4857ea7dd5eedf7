"""Where each iteration's rollout comes from, behind one small interface (``Rollouts``), so
that the training loop has no branch for it: ``Synchronous`` (collected when asked) or
``Overlapped`` (``ppo.overlap``: collected in a thread during the last update, by a copy of the
module that is one update behind).
"""

from __future__ import annotations

import copy
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Protocol

import torch

from calnet_core.learn.collector import Collected, Collector
from calnet_core.policy.module import PolicyModule


def sync_weights(target: PolicyModule, source: PolicyModule) -> None:
    """Copy the policy and value weights (not the normalizers) of ``source`` into ``target``."""
    with torch.no_grad():
        for net in ("policy", "value"):
            for t, s in zip(getattr(target, net).parameters(), getattr(source, net).parameters(), strict=True):
                t.copy_(s)


def sync_normalizers(target: PolicyModule, source: PolicyModule) -> None:
    target.obs_norm.load_state_dict(source.obs_norm.state_dict())
    target.value_norm.load_state_dict(source.value_norm.state_dict())


class Rollouts(Protocol):
    """Where each iteration's rollout comes from. Its lifecycle: ``start(weight, penalty)`` once,
    then each iteration ``take(weight, penalty)`` and, once the curriculum step is taken,
    ``prefetch(weight, penalty)`` with the next rollout's schedules (or ``None`` after the last);
    ``close()`` at the end, always."""

    collector: Collector
    resumable: bool  # a checkpoint can hold everything in flight

    def start(self, weight: float, penalty: float) -> None: ...

    def take(self, weight: float, penalty: float) -> Collected: ...

    def prefetch(self, schedules: tuple[float, float] | None) -> None: ...

    def close(self) -> None: ...


class Synchronous:
    """Each rollout collected when the loop asks, by the module being trained."""

    resumable = True

    def __init__(self, collector: Collector):
        self.collector = collector

    def start(self, weight: float, penalty: float) -> None:
        pass

    def take(self, weight: float, penalty: float) -> Collected:
        return self.collector.collect(weight, penalty)

    def prefetch(self, schedules: tuple[float, float] | None) -> None:
        pass

    def close(self) -> None:
        pass


class Overlapped:
    """The next rollout collected in a thread while the learner updates on the last one (the
    physics and torch's kernels release the GIL, so on two cores both run at once). The thread
    acts with its own copy of the module (the *behaviour* module), given the learner's weights
    once per iteration, so it is one update behind; the PPO ratio is taken against the behaviour
    policy's log-probabilities, which the rollout holds. Everything the two threads share is
    handed over at the join, in program order, so a seed still fixes the result."""

    resumable = False  # the rollout under way is not saved

    def __init__(self, collector: Collector, learner: PolicyModule):
        self.collector, self.learner, self.behaviour = collector, learner, collector.module
        self.executor = ThreadPoolExecutor(1, thread_name_prefix="calnet-collector")
        self.pending: Future | None = None

    @staticmethod
    def behaviour_of(module: PolicyModule) -> PolicyModule:
        """The collector's own copy of the learner's module."""
        behaviour = copy.deepcopy(module)
        behaviour.requires_grad_(False)
        return behaviour

    def start(self, weight: float, penalty: float) -> None:
        self.pending = self.executor.submit(self.collector.collect, weight, penalty)

    def take(self, weight: float, penalty: float) -> Collected:
        assert self.pending is not None, "start first"
        collected = self.pending.result()
        self.pending = None
        sync_normalizers(self.learner, self.behaviour)  # the moments the rollout was normalized with
        return collected

    def prefetch(self, schedules: tuple[float, float] | None) -> None:
        if schedules is not None:
            sync_weights(self.behaviour, self.learner)
            self.pending = self.executor.submit(self.collector.collect, *schedules)

    def close(self) -> None:
        """A rollout under way ends first (before the source closes)."""
        if self.pending is not None:
            self.pending.cancel()
            try:
                self.pending.result()
            except Exception:
                pass
        self.executor.shutdown(wait=True)
