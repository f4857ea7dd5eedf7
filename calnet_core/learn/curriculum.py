"""Algorithm 1 of the paper: widen the random level of the initial state as the policy improves.

Each iteration the episodes' returns join a long-term queue (the latest ``queue_size`` episodes). When the queue's average exceeds the
threshold, the level is multiplied by lambda = 1 + rate (up to the terminal level) and the queue is
cleared. ``init_mode="reverse"`` gives the reverse curriculum baseline (RCL): the same rule, with
initial states sampled around the target instead of the home position.
"""

from __future__ import annotations

from collections import deque
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, Field, model_validator

from calnet_core.api.robot import InitMode
from calnet_core.util.checks import STRICT


class CurriculumConfig(BaseModel):
    model_config = STRICT
    enabled: bool = Field(True, description="False: train at the terminal level from the start")
    init_mode: InitMode = Field("curriculum", description="'curriculum' (around home) or 'reverse' (RCL, around the target)")
    initial_level: float = Field(0.05, gt=0, le=1)
    rate: float = Field(0.2, gt=0, description="random level increase rate; lambda = 1 + rate")
    terminal_level: float = Field(1.0, gt=0, le=1)
    metric: Literal["return", "success", "clean"] = Field(
        "return",
        description="what the queue averages: episode "
        "return (the paper), success, or clean success (reached "
        "with no violation of any attribute)",
    )
    threshold: float = Field(8.0, description="the queue's average must exceed this to raise the level")
    min_episodes: int = Field(64, gt=0, description="episodes the queue must hold before it is judged")
    queue_size: int = Field(
        256, gt=0, le=10**6, description="the long-term queue keeps this many latest episodes, so that early failures do not count forever"
    )
    hold_iterations: int = Field(100, ge=0, le=10**7, description="iterations to keep training once the terminal level is reached")

    @model_validator(mode="after")
    def _levels(self) -> CurriculumConfig:
        if self.min_episodes > self.queue_size:
            raise ValueError(f"min_episodes must be at most queue_size ({self.queue_size}), found {self.min_episodes}")
        if self.metric != "return" and not 0 <= self.threshold < 1:
            raise ValueError(
                f"threshold must be a rate in [0, 1) with metric = {self.metric!r} (the queue averages "
                f"0/1 outcomes), found {self.threshold}"
            )
        if self.initial_level > self.terminal_level:
            raise ValueError(f"initial_level must be at most terminal_level ({self.terminal_level}), found {self.initial_level}")
        return self


class Curriculum:
    """The state of Algorithm 1: the level, the queue, and whether training may stop."""

    def __init__(self, config: CurriculumConfig):
        self.config = config
        self.level = config.initial_level if config.enabled else config.terminal_level
        self.queue: deque[float] = deque(maxlen=config.queue_size)
        self.iterations_at_terminal = 0

    @property
    def at_terminal(self) -> bool:
        return self.level >= self.config.terminal_level - 1e-9

    @property
    def finished(self) -> bool:
        return self.at_terminal and self.iterations_at_terminal >= self.config.hold_iterations

    def get_state(self) -> dict[str, Any]:
        return {"level": self.level, "queue": list(self.queue), "iterations_at_terminal": self.iterations_at_terminal}

    def set_state(self, state: dict[str, Any]) -> None:
        self.level = float(state["level"])
        self.queue.clear()
        self.queue.extend(float(v) for v in state["queue"])
        self.iterations_at_terminal = int(state["iterations_at_terminal"])

    def queue_average(self) -> float:
        return float(np.mean(self.queue)) if self.queue else float("nan")

    def update(self, values: list[float]) -> bool:
        """Add one iteration's episode values (returns or 0/1 successes); True if the level rose."""
        if self.at_terminal:
            self.iterations_at_terminal += 1
            return False
        self.queue.extend(values)
        if len(self.queue) >= self.config.min_episodes and self.queue_average() > self.config.threshold:
            self.level = min(self.level * (1.0 + self.config.rate), self.config.terminal_level)
            self.queue.clear()
            return True
        return False
