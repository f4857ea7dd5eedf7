"""Data-parallel training on several cores: ``workers`` processes, each stepping
``num_envs / workers`` environments, train one module together.

Every process runs the same PPO loop (``run_ppo``) on its own share of the environments, in
lockstep, and they exchange three things through shared memory:

- each step, the moments of the observations they saw, so that every process updates its
  observation normalizers with the whole batch (merged in rank order, one step late, through a
  pipeline: a process waits only for the others' previous step, not at every step);
- each minibatch, their gradients (each over its ``minibatch_size / workers`` samples), which
  every process averages in rank order before the same clip and Adam step, so the weights stay
  identical in every process, bit for bit (checked when training ends);
- each iteration, the episodes that finished, so that every process takes the same curriculum
  decision, and rank 0's stop flag (Ctrl-C).

That is the split by data (``worker_split = "data"``, the default). Split by networks
(``"networks"``, two processes) they swap their rollouts each iteration instead, and each updates
one network on whole minibatches: rank 0 the policy, rank 1 the value network; each minibatch they
exchange only their gradient's norm and the policy's KL, and each iteration the weights
(``calnet_core.learn.lean.LeanUpdater``).

Rank 0 is the calling process: it logs, shows progress and saves checkpoints. The others come
from a ``forkserver`` that has imported calnet (``spawn`` where the platform has none; each
worker then imports torch and calnet itself, about 3 s) and are given the run's config, task and
modules as JSON and safetensors files in a temporary directory (nothing pickled of ours beyond
the primitives of ``multiprocessing``). A seed fixes the result for a given number of workers; a
different number of workers is a different (equally valid) run, as a different seed is.

The barrier is one semaphore per ordered pair of processes (about 15 us a round on Linux,
a tenth of ``multiprocessing.Barrier``'s), spinning up to 5 ms before it sleeps, and every wait
checks that the other processes are alive, so a worker that dies ends the run with an error
instead of a hang. Workers ignore Ctrl-C and SIGTERM: rank 0 handles them and stops every
process at the same iteration.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from calnet_core.util.errors import CalnetError

_WAIT = 1.0  # seconds between liveness checks while waiting at a barrier
_SPIN = 0.005  # seconds of spinning at a barrier before sleeping on it
DEPTH = 4  # slots per rank of a pipeline's channel (three in use); allgather's channels need two (the parity)
PIPELINES = ("norm",)  # the channels used through ``pipeline``


class WorkerError(CalnetError):
    """Another training process ended (crashed or was killed) while this one waited for it."""


@dataclass
class Channel:
    """A region of the shared buffer: ``depth`` slots per rank."""

    offset: int
    slot: int  # bytes per rank and slot
    depth: int = 2


@dataclass
class Group:
    """This process's view of the training processes: its rank, the barrier, the shared buffer."""

    rank: int
    size: int
    semaphores: list[list[Any]]  # semaphores[a][b]: a has reached the barrier, as seen by b
    pipes: list[list[Any]]  # the same for ``pipeline``: a has posted its next item, as seen by b
    buffer: Any  # a multiprocessing RawArray of bytes
    channels: dict[str, Channel]
    peers: list[Any] = field(default_factory=list)  # rank 0: the worker processes
    rounds: int = 0
    posted: int = 0  # items this rank has posted to the pipeline

    # --- the barrier -------------------------------------------------------------------
    def _alive(self) -> bool:
        if self.rank == 0:
            return all(p.is_alive() for p in self.peers)
        parent = mp.parent_process()
        return parent is None or parent.is_alive()

    def barrier(self) -> None:
        """Tell every other rank that this one got here, then wait until each has told this one."""
        self._tell(self.semaphores)
        self._hear(self.semaphores)

    def _tell(self, semaphores: list[list[Any]]) -> None:
        for other in range(self.size):
            if other != self.rank:
                semaphores[self.rank][other].release()

    def _hear(self, semaphores: list[list[Any]]) -> None:
        for other in range(self.size):
            if other != self.rank:
                self._take(semaphores[other][self.rank])

    def _take(self, semaphore: Any) -> None:
        # spin first: a process that sleeps on the semaphore can take hundreds of us to wake
        # (a virtual machine's idle core), far longer than the other's lag at a step
        deadline = time.perf_counter() + _SPIN
        while not semaphore.acquire(False):
            if time.perf_counter() > deadline:
                break
        else:
            return
        while not semaphore.acquire(timeout=_WAIT):
            if not self._alive():
                who = "a training worker" if self.rank == 0 else "the main training process"
                raise WorkerError(
                    f"{who} ended while rank {self.rank} waited for it; expected every process "
                    "of the run to reach the same step (its own error, if any, is printed above)"
                )

    # --- exchanges ---------------------------------------------------------------------
    def _view(self, name: str, index: int, rank: int) -> memoryview:
        ch = self.channels[name]
        start = ch.offset + (index * self.size + rank) * ch.slot
        return memoryview(self.buffer).cast("B")[start : start + ch.slot]

    def _post(self, name: str, index: int, data: np.ndarray) -> None:
        mine = np.frombuffer(self._view(name, index, self.rank), dtype=data.dtype, count=data.size)
        mine[...] = data.reshape(-1)

    def _gather(self, name: str, index: int, like: np.ndarray) -> np.ndarray:
        """Every rank's item in slot ``index``, stacked in rank order (a copy)."""
        return np.stack(
            [np.frombuffer(self._view(name, index, r), dtype=like.dtype, count=like.size).reshape(like.shape) for r in range(self.size)]
        )

    def pipeline(self, name: str, data: np.ndarray) -> np.ndarray | None:
        """Post ``data`` and return every rank's *previous* post, in rank order (None the first
        time). A rank waits only for the others to have posted that previous item, so a rank
        may run one call ahead of the others instead of meeting them at each call."""
        data = np.ascontiguousarray(data)
        assert self.channels[name].depth == DEPTH, f"channel {name!r} has no pipeline's slots"
        k = self.posted
        self.posted += 1
        # a ring of DEPTH slots: when this rank posts item k, each other has posted k - 1 and
        # so reads item k - 2 at the earliest; k, k - 1 and k - 2 are distinct slots
        self._post(name, k % DEPTH, data)
        self._tell(self.pipes)
        if k == 0:
            return None
        self._hear(self.pipes)
        return self._gather(name, (k - 1) % DEPTH, data)

    def allgather(self, name: str, data: np.ndarray) -> np.ndarray:
        """Every rank's ``data`` (the same dtype and shape in every rank), stacked in rank order."""
        data = np.ascontiguousarray(data)
        parity = self.rounds % 2  # a rank writes parity p again only after all passed the next barrier
        self.rounds += 1
        self._post(name, parity, data)
        self.barrier()
        return self._gather(name, parity, data)

    def allgather_json(self, name: str, value: Any) -> list[Any]:
        """Every rank's JSON-able ``value``, in rank order."""
        raw = json.dumps(value, separators=(",", ":")).encode()
        ch = self.channels[name]
        if len(raw) + 8 > ch.slot:
            raise WorkerError(
                f"the {name} of one iteration take {len(raw):,} bytes; expected at most {ch.slot - 8:,} (the shared buffer's slot)"
            )
        parity = self.rounds % 2
        self.rounds += 1
        view = self._view(name, parity, self.rank)
        view[:8] = len(raw).to_bytes(8, "little")
        view[8 : 8 + len(raw)] = raw
        self.barrier()
        out = []
        for r in range(self.size):
            v = self._view(name, parity, r)
            n = int.from_bytes(v[:8], "little")
            out.append(json.loads(bytes(v[8 : 8 + n])))
        return out

    def mean_(self, name: str, tensor: torch.Tensor) -> None:
        """Replace a float32 ``tensor`` (contiguous) by its mean over the ranks, summed in rank order."""
        rows = self.allgather(name, tensor.numpy())  # a copy: summed in place
        total = rows[0]
        for row in rows[1:]:
            total += row
        total *= np.float32(1.0 / self.size)
        tensor.copy_(torch.from_numpy(total))

    def close(self) -> None:
        for p in self.peers:
            p.join(timeout=30)
            if p.is_alive():
                p.kill()


# what a worker imports: the forkserver imports it once, and every worker it forks has it already
WORKER_IMPORTS = ["calnet_core.learn.workers"]


def context() -> Any:
    """The start method of the worker processes: a ``forkserver`` that has imported calnet, so that
    only the first run of a process pays for the imports (about 3 s, torch's mostly); ``spawn``
    where there is no forkserver. Both start a worker from a clean process, never from a fork of
    the caller and its threads."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(WORKER_IMPORTS)  # no effect once this process's forkserver runs
    return ctx


def channel_sizes(grad_size: int, norm_size: int, episodes_bytes: int, rollout_size: int = 0) -> dict[str, int]:
    """Bytes per rank and slot of each exchange (``rollout_size``: the float32 values of a process's
    rollout that an update split by networks swaps; 0 for one split by data)."""
    sizes = {"grad": 4 * (grad_size + 1), "norm": 8 * norm_size, "episodes": episodes_bytes, "flag": 8, "check": 8}
    if rollout_size:
        sizes["rollout"] = 4 * rollout_size
    return sizes


def make_group(size: int, sizes: dict[str, int]) -> tuple[Group, dict[str, Any]]:
    """Rank 0's group, and the handles a worker process needs to join it."""
    ctx = context()
    channels, offset = {}, 0
    for name, slot in sizes.items():
        slot = (slot + 63) // 64 * 64
        # a pipeline's channel needs DEPTH slots a rank, allgather's two (the rollout's are large)
        channels[name] = Channel(offset, slot, DEPTH if name in PIPELINES else 2)
        offset += channels[name].depth * size * slot
    buffer = ctx.RawArray("b", offset)
    semaphores, pipes = ([[ctx.Semaphore(0) if a != b else None for b in range(size)] for a in range(size)] for _ in range(2))
    group = Group(0, size, semaphores, pipes, buffer, channels)
    handles = {
        "semaphores": semaphores,
        "pipes": pipes,
        "buffer": buffer,
        "channels": {k: (c.offset, c.slot, c.depth) for k, c in channels.items()},
    }
    return group, handles


def join_group(rank: int, size: int, handles: dict[str, Any]) -> Group:
    channels = {k: Channel(*v) for k, v in handles["channels"].items()}
    return Group(rank, size, handles["semaphores"], handles["pipes"], handles["buffer"], channels)
