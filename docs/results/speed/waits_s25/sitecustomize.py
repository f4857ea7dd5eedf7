"""One-off (session 25): timers for a two-worker training, in every process it starts. Put this
folder first on PYTHONPATH (Python imports ``sitecustomize`` at start-up, the forkserver and its
workers too) and each rank prints, when its training finishes, the seconds it spent in the physics
(``mujoco.batch.Batch.step``, with the number of calls) and waiting at each of ``Group``'s
exchanges:

    PYTHONPATH=docs/results/speed/waits_s25 python docs/results/speed/phases_s25.py workers=2 worker_split=networks

The timers wrap calnet's functions without changing what they compute. They are put in when
``calnet_core.learn.loop`` is first imported (an import hook), not at start-up: a start-up import of
calnet would run again in every helper process a library starts, and those start more.
"""

import functools
import importlib.abc
import importlib.util
import sys
import time

PHYSICS = [0.0, 0]  # seconds, calls
WAITS: dict[str, float] = {}
CHANNEL = ["?"]  # the exchange a wait belongs to


def _timed_step(step):
    @functools.wraps(step)
    def timed(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return step(self, *args, **kwargs)
        finally:
            PHYSICS[0] += time.perf_counter() - start
            PHYSICS[1] += 1

    return timed


def _named(kind, exchange):
    @functools.wraps(exchange)
    def named(self, name, *args, **kwargs):
        CHANNEL[0] = f"{kind} {name}"
        return exchange(self, name, *args, **kwargs)

    return named


def _timed_take(take):
    @functools.wraps(take)
    def timed(self, semaphore):
        start = time.perf_counter()
        try:
            return take(self, semaphore)
        finally:
            WAITS[CHANNEL[0]] = WAITS.get(CHANNEL[0], 0.0) + time.perf_counter() - start

    return timed


def _reporting(finish):
    @functools.wraps(finish)
    def reporting(self):
        if self.group is not None:
            calls = max(PHYSICS[1], 1)
            waits = ", ".join(f"{k} {v:.3f} s" for k, v in sorted(WAITS.items()))
            print(
                f"rank {self.group.rank}: physics {PHYSICS[0]:.2f} s in {PHYSICS[1]} calls "
                f"({PHYSICS[0] / calls * 1e6:.0f} us a call); waits: {waits}",
                flush=True,
            )
        return finish(self)

    return reporting


def _patch(loop) -> None:
    import mujoco.batch

    from calnet_core import parallel

    mujoco.batch.Batch.step = _timed_step(mujoco.batch.Batch.step)
    parallel.Group.pipeline = _named("pipeline", parallel.Group.pipeline)
    parallel.Group.allgather = _named("allgather", parallel.Group.allgather)
    parallel.Group.allgather_json = _named("allgather_json", parallel.Group.allgather_json)
    parallel.Group._take = _timed_take(parallel.Group._take)
    loop.Training.finish = _reporting(loop.Training.finish)


class _Hook(importlib.abc.MetaPathFinder):
    """Finds ``calnet_core.learn.loop`` as usual and patches it right after it has run."""

    def find_spec(self, name, path, target=None):
        if name != "calnet_core.learn.loop":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        run = spec.loader.exec_module

        def exec_and_patch(module):
            run(module)
            _patch(module)

        spec.loader.exec_module = exec_and_patch
        return spec


sys.meta_path.insert(0, _Hook())
