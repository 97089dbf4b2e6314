"""The length-matched control's field: neutral text that says nothing about the state.

`react+filler` (`evu_programs.program.variants.CONTROLS`) writes a `filler` field before ReAct's
thought and action. `with_filler(writer)` wraps a `FieldWriter` (the env annotator) so that every
step it writes also holds `filler`: sentences from a fixed list that name no object, place, action
or goal, cut at a word to a length set once per episode. That length is the episode's mean of
what EVU's own fields add to a target (`react+evu`'s fields that ReAct lacks, each with its
`Label: ` and line break), less the filler's own label, so the two arms' targets have the same
mean length in characters over a data set, while the filler's text depends only on the task id
(which sentence comes first), never on what the agent sees or does.

`filler_text(task_id, length)` is the text; `evu_length(fields)` the characters EVU's fields add
to one step's target."""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from typing import Any

from evu_programs.envs.base import EnvSpec, Task, TextEnv
from evu_programs.prompting.labels import field_label

__all__ = ["FILLER_FIELD", "SENTENCES", "FillerWriter", "with_filler", "filler_text", "evu_length"]

FILLER_FIELD = "filler"
#: Neutral sentences: about nothing in any env, so the field carries no information on the state.
SENTENCES = (
    "This note is padding and carries no information.",
    "Nothing in this line refers to the world.",
    "The words here are placed only to take up room.",
    "This sentence is the same whatever happens.",
    "No fact is stated in this part of the reply.",
    "These words fill space and can be ignored.",
)
_EVU, _REACT = "react+evu", "react"


def _evu_fields() -> tuple[str, ...]:
    from evu_programs.program.variants import get_variant

    react = set(get_variant(_REACT).fields)
    return tuple(f for f in get_variant(_EVU).fields if f not in react)


def _line(name: str, value: str) -> int:
    """Characters field `name` with `value` takes in a target (`Label: value` and its newline)."""
    return len(field_label(name)) + 2 + len(value) + 1


def evu_length(fields: Mapping[str, str]) -> int:
    """Characters EVU's own fields (those ReAct lacks) add to one step's target, given the
    step's written `fields`."""
    return sum(_line(name, str(fields.get(name) or "")) for name in _evu_fields())


def filler_text(task_id: str, length: int) -> str:
    """About `length` characters of neutral sentences on one line, cut at a word (at least one
    word); which sentence comes first depends on `task_id` only."""
    start = int(hashlib.sha256(task_id.encode()).hexdigest(), 16) % len(SENTENCES)
    words: list[str] = []
    size, i = -1, start
    while size < length or not words:
        for word in SENTENCES[i % len(SENTENCES)].split():
            if words and size + 1 + len(word) > length:
                return " ".join(words)
            words.append(word)
            size += 1 + len(word)
        i += 1
    return " ".join(words)


class FillerWriter:
    """A `FieldWriter` that writes what `inner` writes, plus `filler` at every step."""

    def __init__(self, inner: Any):
        self.inner = inner
        self.name: str = inner.name

    def __deepcopy__(self, memo: dict[int, Any]) -> FillerWriter:
        return self  # stateless, like the writer it wraps

    def write(
        self, spec: EnvSpec, env: TextEnv, task: Task, actions: Sequence[str]
    ) -> list[Mapping[str, str]]:
        """`inner`'s fields of each step played, each with the episode's filler added."""
        steps = list(self.inner.write(spec, env, task, actions))
        if not steps:
            return steps
        mean = sum(evu_length(s) for s in steps) / len(steps)
        text = filler_text(task.id, max(1, round(mean - _line(FILLER_FIELD, ""))))
        return [{**s, FILLER_FIELD: text} for s in steps]


def with_filler(writer: Any) -> FillerWriter:
    """`writer` with the length-matched control's `filler` field added to every step."""
    return writer if isinstance(writer, FillerWriter) else FillerWriter(writer)
