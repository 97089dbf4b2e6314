"""What a person watching a run sees: phase lines for slow starts, a bar for episodes and a live
line per active episode (task, step t of its limit, last action, accepted or not). When stderr is
not a terminal (a pipe, a log file) each step is one printed line instead of a live line.

`ProgressDisplay` is a context manager whose methods are `run()`'s callbacks; the CLI uses it and
`evu.run(..., progress=True)` makes one. It writes to stderr, so stdout keeps only the summary."""

from __future__ import annotations

import sys
import threading
from typing import TextIO

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn

from evu_programs.program.progress import StepEvent
from evu_programs.records import EpisodeRecord

__all__ = ["ProgressDisplay", "phase_line"]


def phase_line(message: str) -> str:
    """How a phase reads on the terminal."""
    return f"evu: {message}"


class ProgressDisplay:
    """Rich progress for one run: `phase`, `start`, `step` and `episode` are the run callbacks."""

    def __init__(self, title: str, stream: TextIO | None = None):
        self.title = title
        self.console = Console(file=stream or sys.stderr, highlight=False)
        self._progress = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=self.console,
            transient=False,
        )
        self._bar: TaskID | None = None
        self._lines: dict[str, TaskID] = {}
        self._lock = threading.Lock()

    def __enter__(self) -> ProgressDisplay:
        return self  # the bar starts with the run (`start`): a bad-input line gets no bar before it

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._progress.stop()

    def phase(self, message: str) -> None:
        self.console.print(escape(phase_line(message)), soft_wrap=True)

    def start(self, total: int, already: int) -> None:
        self._progress.start()
        title = f"{escape(self.title)} (episodes)"
        self._bar = self._progress.add_task(title, total=total, completed=already)

    def step(self, event: StepEvent) -> None:
        mark = "ok" if event.valid else "rejected"
        action = event.action or "(no action read)"
        text = escape(f"  {event.task}: step {event.t + 1}/{event.limit} {action[:50]} [{mark}]")
        if not self.console.is_terminal:  # no live display in a pipe or a log: one line per step
            self.console.print(text, soft_wrap=True)
            return
        with self._lock:
            line = self._lines.get(event.episode_id)
            if line is None:
                line = self._lines[event.episode_id] = self._progress.add_task(text, total=event.limit)
        self._progress.update(line, description=text, completed=event.t + 1)

    def episode(self, record: EpisodeRecord) -> None:
        with self._lock:
            line = self._lines.pop(record.episode_id, None)
        if line is not None:
            self._progress.remove_task(line)
        mark = "error" if record.error else ("success" if record.success else "failure")
        self.console.print(
            escape(
                f"  {record.episode_id}: {mark}, score {record.score:g}, {record.steps} steps"
                + (f" ({record.error})" if record.error else "")
            ),
            soft_wrap=True,
        )
        if self._bar is not None:
            self._progress.advance(self._bar)
