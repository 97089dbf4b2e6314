"""The loss log: a `transformers.TrainerCallback` writing one JSON line per optimisation step."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import BaseModel
from transformers import TrainerCallback

__all__ = ["LossPoint", "LossLog", "read_loss_log", "step_seconds"]


class LossPoint(BaseModel):
    """The training loss after one optimisation step (averaged over that step's batch)."""

    step: int
    loss: float
    learning_rate: float | None = None
    grad_norm: float | None = None
    seconds: float = 0.0  # since training started


class LossLog(TrainerCallback):
    """Appends a `LossPoint` to `path` (JSONL) at every logged step and passes it to `on_step`.
    In a run of several processes only the first writes and calls `on_step`."""

    def __init__(self, path: Path, on_step: Callable[[LossPoint], None] | None = None):
        self.path, self.on_step = path, on_step
        self.points: list[LossPoint] = []
        self._started = time.perf_counter()

    def on_train_begin(self, args: Any, state: Any, control: Any, **kwargs: Any) -> None:
        """A new run starts an empty log; a resumed one (the Trainer restored `global_step`)
        keeps the points up to its checkpoint's step and drops the later ones."""
        self._started = time.perf_counter()
        kept = [p for p in self._read() if p.step <= state.global_step] if state.global_step else []
        self.points = kept
        if state.is_world_process_zero:
            self.path.write_text("".join(p.model_dump_json() + "\n" for p in kept))

    def _read(self) -> list[LossPoint]:
        if not self.path.is_file():
            return []
        return [LossPoint.model_validate_json(line) for line in self.path.read_text().splitlines() if line]

    def on_log(
        self, args: Any, state: Any, control: Any, logs: dict[str, Any] | None = None, **kw: Any
    ) -> None:
        if not logs or "loss" not in logs:
            return
        point = LossPoint(
            step=state.global_step,
            loss=float(logs["loss"]),
            learning_rate=logs.get("learning_rate"),
            grad_norm=logs.get("grad_norm"),
            seconds=round(time.perf_counter() - self._started, 3),
        )
        self.points.append(point)
        if not state.is_world_process_zero:
            return
        with self.path.open("a", encoding="utf-8") as handle:
            handle.write(point.model_dump_json() + "\n")
        if self.on_step:
            self.on_step(point)


def read_loss_log(path: str | Path) -> list[LossPoint]:
    """The points of a loss log written by `LossLog`."""
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    return [LossPoint(**json.loads(line)) for line in lines if line.strip()]


def step_seconds(points: list[LossPoint]) -> list[float]:
    """The wall time of each timed step: the gap to the step before it in the same invocation
    (`seconds` restarts at a resume, so the first step of each invocation, which also holds the
    start, is left out)."""
    return [
        round(p.seconds - q.seconds, 3)
        for q, p in zip(points, points[1:], strict=False)
        if p.step == q.step + 1 and p.seconds > q.seconds
    ]
