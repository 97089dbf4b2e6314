"""Reading ALFWorld games from disk into `Task`s (no engine needed).

A game is a trial folder `json_2.1.1/<split dir>/<task dir>/<trial dir>/` holding
`game.tw-pddl` and `traj_data.json`. The same filters as ALFWorld's own text-env loader apply:
the task type must be one of the six, the game file must exist and be marked solvable, and
folders for movable-receptacle or sliced tasks are skipped.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from evu_programs.envs.alfworld.difficulty import difficulty_label, subgoals_in_traj
from evu_programs.envs.alfworld.layout import (
    GAME_FILE,
    JSON_DIR,
    MARKER_FILE,
    SPLIT_DIRS,
    TASK_TYPES,
    TRAJ_FILE,
    data_root,
    split_dir_name,
)
from evu_programs.envs.base import Task
from evu_programs.errors import EvuError, MissingDataError

__all__ = ["DEFAULT_MAX_STEPS", "missing_data_message", "load_split", "load_split_file", "task_from_trial"]

DEFAULT_MAX_STEPS = 40

_SOLVABLE_RE = re.compile(r'"solvable"\s*:\s*(true|false|null)')
_GOAL_RE = re.compile(r"Your task is to: ([^\"\\]*)")
_SPLIT_OF_DIR = {v: k for k, v in SPLIT_DIRS.items()}


def missing_data_message(where: Path) -> str:
    """The one-line message shown when no games are found at `where`."""
    return (
        f"no ALFWorld games in {where}; run `alfworld-download` (needs internet) or point "
        "ALFWORLD_DATA at a folder holding json_2.1.1/ (e.g. one written by `evu alfworld generate`)"
    )


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise EvuError(f"cannot read {path}: {exc}") from None


def _playable(trial: Path) -> tuple[dict[str, Any], str] | None:
    """(traj_data, game file text) when the trial passes ALFWorld's filters, else None."""
    rel = f"{trial.parent.name}/{trial.name}"  # ALFWorld tests the path; we test only our part of it
    if "movable" in rel or "Sliced" in rel:
        return None
    traj_path, game_path = trial / TRAJ_FILE, trial / GAME_FILE
    if not traj_path.is_file() or not game_path.is_file():
        return None
    traj = _read_json(traj_path)
    if traj.get("task_type") not in TASK_TYPES:
        return None
    text = game_path.read_text()
    match = _SOLVABLE_RE.search(text)
    if match is None or match.group(1) != "true":
        return None
    return traj, text


def _is_generated(trial: Path, traj: dict[str, Any]) -> bool:
    return "evu_generated" in traj or (trial.parent.parent / MARKER_FILE).is_file()


def _trial_index(trial: Path) -> int:
    siblings = sorted(p.name for p in trial.parent.iterdir() if (p / TRAJ_FILE).is_file())
    return siblings.index(trial.name) if trial.name in siblings else 0


def task_from_trial(
    trial: Path, split: str, *, index: int | None = None, max_steps: int = DEFAULT_MAX_STEPS
) -> Task | None:
    """The `Task` of one trial folder, or None if ALFWorld would not play it."""
    found = _playable(trial)
    if found is None:
        return None
    traj, game_text = found
    goal = _GOAL_RE.search(game_text)
    subgoals = subgoals_in_traj(traj)
    return Task(
        id=f"alfworld/{split}/{trial.parent.name}/{trial.name}",
        env="alfworld",
        name=trial.parent.name,
        variation=_trial_index(trial) if index is None else index,
        split=split,
        task_type=traj["task_type"],
        max_steps=max_steps,
        goal=f"Your task is to: {goal.group(1).strip()}" if goal else None,
        generated=_is_generated(trial, traj),
        data={
            "game_file": str(trial / GAME_FILE),
            "difficulty": difficulty_label(subgoals),
            "subgoals": subgoals,
            "trial": trial.name,
        },
    )


def load_split(split: str, *, max_steps: int = DEFAULT_MAX_STEPS, root: Path | None = None) -> list[Task]:
    """All playable games of `split` ("train", "seen", "unseen"), sorted by task then trial folder."""
    folder = split_dir_name(split)
    name = _SPLIT_OF_DIR[folder]
    base = (root or data_root()) / JSON_DIR / folder
    if not base.is_dir():
        raise MissingDataError(missing_data_message(base))
    tasks: list[Task] = []
    for task_dir in sorted(p for p in base.iterdir() if p.is_dir()):
        trials = sorted(p for p in task_dir.iterdir() if (p / TRAJ_FILE).is_file())
        for index, trial in enumerate(trials):
            task = task_from_trial(trial, name, index=index, max_steps=max_steps)
            if task is not None:
                tasks.append(task)
    if not tasks:
        raise MissingDataError(missing_data_message(base))
    return tasks


def _resolve_entry(entry: str, json_root: Path) -> Path:
    """A split-file entry -> its trial folder (may not exist)."""
    if entry.startswith("alfworld/"):
        parts = entry.split("/")
        if len(parts) != 4:
            raise EvuError(f"bad ALFWorld task id {entry!r}; expected alfworld/<split>/<task>/<trial>")
        return json_root / split_dir_name(parts[1]) / parts[2] / parts[3]
    path = Path(entry).expanduser()
    if not path.is_absolute():
        path = json_root / path
    return path.parent if path.name in (GAME_FILE, TRAJ_FILE) else path


def load_split_file(
    split_file: Path, split: str = "", *, max_steps: int = DEFAULT_MAX_STEPS, root: Path | None = None
) -> list[Task]:
    """Tasks named by a JSON list, in the file's order.

    Each entry is either a task id (`alfworld/<split>/<task dir>/<trial dir>`) or a path to a
    trial folder or its `game.tw-pddl`/`traj_data.json`; relative paths are taken from
    `$ALFWORLD_DATA/json_2.1.1/` (e.g. `valid_seen/<task dir>/<trial dir>`). A task's split is
    the one its folder lies in, else `split`.
    """
    split_file = Path(split_file)
    if not split_file.is_file():
        raise MissingDataError(f"split file not found: {split_file}")
    entries = _read_json(split_file)
    if not isinstance(entries, list) or not all(isinstance(e, str) for e in entries):
        raise EvuError(f"{split_file}: expected a JSON list of ALFWorld task ids or game paths")
    json_root = (root or data_root()) / JSON_DIR
    tasks: list[Task] = []
    missing: list[str] = []
    for entry in entries:
        trial = _resolve_entry(entry, json_root)
        name = _SPLIT_OF_DIR.get(trial.parent.parent.name, split)
        task = task_from_trial(trial, name, max_steps=max_steps) if trial.is_dir() else None
        if task is None:
            missing.append(entry)
        else:
            tasks.append(task)
    if missing:
        raise MissingDataError(
            f"{len(missing)} of {len(entries)} games in {split_file} are missing or unplayable "
            f"(first: {missing[0]}); run `alfworld-download` or set ALFWORLD_DATA"
        )
    return tasks
