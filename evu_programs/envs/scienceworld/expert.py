"""ScienceWorld's failing expert: the gold path with seeded mistakes the engine refuses, each one
followed by the gold path again (a failure, then the recovery).

ScienceWorld's gold paths never fail, so an agent trained on them never sees an observation that
contradicts what it expected. With `failure_rate` r, before each gold action after the first the
expert makes, with probability r, a mistake of a partly informed agent:

- `go to R` for a room R it cannot reach from here (no open door to it in view), or
- `pick up X` for an object X the path needs later but that is not in this room.

Each candidate is played on the live engine: one it refuses ("No known action matches that
input.") changes nothing and stays in the path; one it accepts is undone by replaying the path so
far from a fresh load (rare: the candidates are chosen from the true state to be out of reach) and
the next candidate is tried. `focus on` is never a mistake (a wrong focus ends the episode). The
choices come from a SHA-256 seed of `seed` and the task id, so a path is the same in every process."""

from __future__ import annotations

import hashlib
import random
import re
from collections.abc import Iterator, Sequence
from typing import Protocol

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from evu_programs.envs.base import EpisodeStart, StepResult, Task
from evu_programs.envs.state import WorldState
from evu_programs.errors import EvuError


class _Engine(Protocol):
    """What the expert plays on (`ScienceWorldTextEnv`)."""

    def reset(self, task: Task) -> EpisodeStart: ...
    def step(self, action: str) -> StepResult: ...
    def world_state(self) -> WorldState: ...


__all__ = ["ExpertSettings", "DEFAULT_FAILURE_RATE", "EXPERT_OPTIONS", "failing_path", "expert_settings"]

#: The env annotator's default (`export.annotate.ENV_ANNOTATOR_OPTIONS`); a plain env plays gold.
DEFAULT_FAILURE_RATE = 0.15
#: The env options that set the expert (`--env-option KEY=VALUE`).
EXPERT_OPTIONS = ("expert_failure_rate", "expert_seed")
_TAKES = re.compile(r"(?:pick up|move|pour) (.+?)(?: (?:to|in|into|on) .+)?$")
_INVENTORY = re.compile(r"\s+in (?:the )?inventory$")
_TRIES = 4  # candidates tried per chosen step before the step goes without a mistake


class ExpertSettings(BaseModel):
    """How the expert fails: the share of gold steps preceded by a refused mistake, and the seed."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    failure_rate: float = Field(
        default=0.0, ge=0.0, le=0.5, description="share of steps with a mistake first"
    )
    seed: int = Field(default=0, description="seeds the mistakes (with the task id)")

    def env_options(self) -> dict[str, float | int]:
        """The settings as env options (recorded in a run's manifest)."""
        return {"expert_failure_rate": self.failure_rate, "expert_seed": self.seed}


def expert_settings(options: dict[str, object]) -> ExpertSettings:
    """The settings named by env options; a bad value is one `EvuError` line."""
    try:
        return ExpertSettings(
            failure_rate=options.get("expert_failure_rate", 0.0),  # type: ignore[arg-type]
            seed=options.get("expert_seed", 0),  # type: ignore[arg-type]
        )
    except ValidationError as exc:
        error = exc.errors()[0]
        raise EvuError(f"scienceworld env option expert_{error['loc'][0]}: {error['msg']}") from None


def _rng(settings: ExpertSettings, task: Task) -> random.Random:
    digest = hashlib.sha256(f"{settings.seed}/{task.id}".encode()).digest()
    return random.Random(int.from_bytes(digest[:8], "big"))


def _candidates(env: _Engine, later: Sequence[str], seen: str, rng: random.Random) -> Iterator[str]:
    """Mistakes to try now, most likely refused first, in a seeded order."""
    state = env.world_state()
    here = state.location
    said = seen.lower()
    rooms = [
        r for r in state.places if r != here and f"door to the {r}" not in said and f"door to {r}" not in said
    ]
    wanted = []
    for action in later:
        match = _TAKES.match(action.lower())
        if match:
            wanted.append(_INVENTORY.sub("", match[1]))
    away = {o.name for o in state.objects if o.room != here}
    objects = [name for name in dict.fromkeys(wanted) if name in away and name not in said]
    moves = [f"go to {r}" for r in rooms]
    takes = [f"pick up {o}" for o in objects]
    rng.shuffle(moves)
    rng.shuffle(takes)
    pairs = [takes, moves] if rng.random() < 0.5 else [moves, takes]
    for group in pairs:
        yield from group


def failing_path(env: _Engine, task: Task, gold: Sequence[str], settings: ExpertSettings) -> list[str]:
    """The gold path of `task` with refused mistakes inserted at `settings.failure_rate`, played
    on `env` (left mid-episode: reset it before playing). Gold alone when the rate is 0."""
    if settings.failure_rate <= 0 or not gold:
        return list(gold)
    rng = _rng(settings, task)
    path: list[str] = []
    seen = env.reset(task).observation
    for i, action in enumerate(gold):
        if i and rng.random() < settings.failure_rate:
            for tries, candidate in enumerate(_candidates(env, gold[i:], seen, rng)):
                if tries >= _TRIES:
                    break
                if not env.step(candidate).valid:
                    path.append(candidate)
                    break
                env.reset(task)  # accepted: the state moved; replay the path so far
                for done in path:
                    env.step(done)
        result = env.step(action)
        path.append(action)
        # what is in view: the text since the agent last changed rooms
        moved = result.observation.startswith("You move to")
        seen = result.observation if moved else f"{seen}\n{result.observation}"
        if result.done:
            break
    return path
