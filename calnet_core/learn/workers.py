"""Starting and running the worker processes of a data-parallel training (the transport they
share is ``calnet_core.learn.group``)."""

from __future__ import annotations

import json
import os
import signal
import sys
import tempfile
import types
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch

from calnet_core.cascade.chain import load_cascade
from calnet_core.learn import group as transport
from calnet_core.learn.config import TrainConfig
from calnet_core.learn.group import Group, channel_sizes, join_group, make_group
from calnet_core.learn.loop import run_ppo
from calnet_core.policy.module import PolicyModule
from calnet_core.tasks.env import BatchEnv
from calnet_core.tasks.registry import get_registry
from calnet_core.tasks.task import TaskSpec


def worker_seed(seed: int, rank: int) -> int:
    """Rank ``rank``'s seed (rank 0 keeps the run's): its environments, action noise, minibatch order."""
    return seed if rank == 0 else (seed * 1_000_003 + rank * 7_919) % 2**63


# --- the worker process --------------------------------------------------------------------
def start_workers(group: Group, handles: dict[str, Any], payload: dict[str, Any], files: Path) -> None:
    """Start ranks 1..size-1, each running ``worker_main`` on ``payload`` (JSON) and ``files``."""
    ctx = transport.context()  # looked up at call time: tests swap the start method
    text = json.dumps(payload)
    for rank in range(1, group.size):
        p = ctx.Process(target=worker_main, args=(rank, group.size, handles, text, str(files)), name=f"calnet-worker-{rank}", daemon=True)
        with _main_hidden():
            p.start()
        group.peers.append(p)


@contextmanager
def _main_hidden() -> Iterator[None]:
    """Start a worker process without it importing the caller's ``__main__`` first: the worker
    needs only calnet, and a user's script without an ``if __name__ == "__main__"`` guard would
    otherwise run again in it (and start its own workers)."""
    main = sys.modules["__main__"]
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        sys.modules["__main__"] = main


def worker_main(rank: int, size: int, handles: dict[str, Any], text: str, files: str) -> None:
    """One worker: rebuild the source, the module and the frozen cascade from the files, then run the same loop.
    Ctrl-C and SIGTERM are rank 0's to handle (it stops every rank at the same iteration); an
    error is one line on stderr and exit code 1, which rank 0 sees at its next exchange."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        _worker(rank, size, handles, text, files)
    except Exception as exc:  # any error: one line, then rank 0 reports the end of the run
        first = str(exc).splitlines()[0] if str(exc) else ""
        sys.stderr.write(f"calnet: training worker {rank} stopped: {type(exc).__name__}: {first}\n")
        sys.exit(1)


def _worker(rank: int, size: int, handles: dict[str, Any], text: str, files: str) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # spawned: before torch loads; forked: set_num_threads below

    payload = json.loads(text)
    config = TrainConfig.model_validate(payload["config"])
    config = config.model_copy(update={"seed": worker_seed(config.seed, rank)})
    torch.set_num_threads(config.torch_threads)
    registry = get_registry()
    task = TaskSpec.from_dict(payload["task"])
    group = join_group(rank, size, handles)
    env = BatchEnv(task, config.ppo.num_envs // size, seed=config.seed, nthread=config.nthread, registry=registry)
    try:
        module = PolicyModule.load(Path(files) / "module.safetensors")
        frozen_file = Path(files) / "frozen.safetensors"
        frozen = load_cascade(frozen_file, registry) if frozen_file.exists() else None
        run_ppo(env, module, config, frozen=frozen, weight_fixed=payload["weight_fixed"], group=group)
    finally:
        env.close()


class Workers:
    """Rank 0's side of a data-parallel run: ``with Workers(...) as group:`` starts the other
    processes and, at the end, waits for them (they end with the same last iteration)."""

    def __init__(
        self,
        config: Any,
        task: Any,
        module: Any,
        frozen: Any,
        weight_fixed: float | None,
        grad_size: int,
        norm_size: int,
        rollout_width: int = 0,
    ):
        self.size = config.workers
        local_batch = config.ppo.num_envs // self.size * config.ppo.rollout_steps
        rollout_size = local_batch * rollout_width if config.worker_split == "networks" else 0
        self.group, self.handles = make_group(
            self.size, channel_sizes(grad_size, norm_size, min(4096 + 512 * local_batch, 8 << 20), rollout_size)
        )
        self.payload = {"config": config.model_dump(mode="json"), "task": task.to_dict(), "weight_fixed": weight_fixed}
        self.module, self.frozen = module, frozen
        self.directory: tempfile.TemporaryDirectory | None = None

    def __enter__(self) -> Group:
        self.directory = tempfile.TemporaryDirectory(prefix="calnet-workers-")
        files = Path(self.directory.name)
        self.module.save(files / "module.safetensors")
        if self.frozen is not None:
            self.frozen.save(files / "frozen.safetensors")
        start_workers(self.group, self.handles, self.payload, files)
        return self.group

    def __exit__(self, *exc: Any) -> None:
        if exc[0] is not None:
            for p in self.group.peers:
                p.kill()
        self.group.close()
        if self.directory is not None:
            self.directory.cleanup()
