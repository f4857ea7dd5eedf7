"""The processes that train one module together, behind one small interface (``Peers``), so
that the training loop and the collector have no branch for the number of processes:
``Alone`` (one process) or ``Together`` (a ``calnet_core.learn.group.Group`` of worker
processes, ``workers > 1``). What the loop and the collector share with the others goes through
it: the observation moments of each step, the finished episodes and the stop flags of each
iteration, the check of the last weights. How the update itself is shared (by data or by
networks) is ``calnet_core.learn.lean``'s.
"""

from __future__ import annotations

import hashlib
from typing import Any, Protocol

import numpy as np

from calnet_core.learn.group import Group, WorkerError
from calnet_core.learn.ppo import PPOConfig
from calnet_core.policy.module import PolicyModule

Moments = tuple[np.ndarray, np.ndarray, float]  # a batch's mean, variance and count


class Peers(Protocol):
    """The processes that train one module together (one, or a group)."""

    group: Group | None  # the transport, for the update split across processes; None alone

    def share(self, ppo: PPOConfig, by_networks: bool) -> PPOConfig:
        """This process's share of the PPO settings: its environments and minibatch rows."""
        ...

    def moments(self, mine: list[Moments]) -> list[list[Moments]]:
        """For each normalizer, the batch moments to merge this step, in order."""
        ...

    def episodes(self, finished: list[dict[str, Any]]) -> list[dict[str, Any]]:
        """Every process's finished episodes, so that all take the same curriculum step."""
        ...

    def decide(self, stopping: bool, solved: bool) -> tuple[bool, bool]:
        """Whether to stop (any process's Ctrl-C) and whether the policy passed, the same in every process."""
        ...

    def common_seed(self, seed: int) -> int:
        """One seed for every process (rank 0's), for what all must draw alike."""
        ...

    def check_identical(self, module: PolicyModule) -> None:
        """At the end: every process holds the same module, bit for bit."""
        ...


class Alone:
    """One process: nothing to share."""

    group: Group | None = None

    def share(self, ppo: PPOConfig, by_networks: bool) -> PPOConfig:
        return ppo

    def moments(self, mine: list[Moments]) -> list[list[Moments]]:
        return [[m] for m in mine]

    def episodes(self, finished: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return finished

    def decide(self, stopping: bool, solved: bool) -> tuple[bool, bool]:
        return stopping, solved

    def common_seed(self, seed: int) -> int:
        return seed

    def check_identical(self, module: PolicyModule) -> None:
        pass


class Together:
    """This process as one rank of a group that trains in lockstep."""

    def __init__(self, group: Group):
        self.group = group

    def share(self, ppo: PPOConfig, by_networks: bool) -> PPOConfig:
        size = self.group.size
        return ppo.model_copy(
            update={"num_envs": ppo.num_envs // size, "minibatch_size": ppo.minibatch_size if by_networks else ppo.minibatch_size // size}
        )

    def moments(self, mine: list[Moments]) -> list[list[Moments]]:
        """Every process's moments of the *last* step, in rank order: this step's are posted and
        the last step's returned, so that no process waits at each step for the others."""
        packed = np.concatenate([np.concatenate([m, v, [c]]) for m, v, c in mine])
        previous = self.group.pipeline("norm", packed)
        out: list[list[Moments]] = [[] for _ in mine]
        for row in previous if previous is not None else []:
            at = 0
            for k, (m, _, _) in enumerate(mine):
                size = len(m)
                out[k].append((row[at : at + size], row[at + size : at + 2 * size], float(row[at + 2 * size])))
                at += 2 * size + 1
        return out

    def episodes(self, finished: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return [e for part in self.group.allgather_json("episodes", finished) for e in part]

    def decide(self, stopping: bool, solved: bool) -> tuple[bool, bool]:
        # rank 0's Ctrl-C (bit 0) and pass (bit 1) stop every process at the same iteration
        flags = self.group.allgather("flag", np.array([int(stopping) | 2 * int(solved)], dtype=np.int64))
        return bool((flags & 1).any()), bool((flags & 2).any())

    def common_seed(self, seed: int) -> int:
        return int(self.group.allgather("check", np.array([seed], dtype=np.int64))[0, 0])

    def check_identical(self, module: PolicyModule) -> None:
        digest = hashlib.sha256()
        for tensor in module.state_dict().values():
            digest.update(tensor.detach().contiguous().numpy().tobytes())
        mine = np.frombuffer(digest.digest()[:8], dtype=np.int64)
        if not (self.group.allgather("check", mine) == mine).all():
            raise WorkerError(
                f"the {self.group.size} processes of a data-parallel run ended with different weights; "
                "expected the same in each (report this as a bug)"
            )


def peers_of(group: Group | None) -> Peers:
    return Alone() if group is None else Together(group)
