"""The length-matched control's field: neutral text that says nothing about the state.

`react+filler` (`evu_programs.program.variants.CONTROLS`) writes a `filler` field before ReAct's
thought and action. `with_filler(writer)` wraps a `FieldWriter` (the env annotator) so that every
step it writes also holds `filler`: sentences from a fixed list that name no object, place, action
or goal, cut at a word to a length set once per episode. That length is the episode's mean of
what EVU's own fields add to a target (`react+evu`'s fields that ReAct lacks, each with its
`Label: ` and line break), less the filler's own label, so the two arms' targets have the same
mean length in characters over a data set, while the filler's text depends only on the task id
(which sentence comes first), never on what the agent sees or does.

Lengths are counted by a `measure` (a text's length in some unit): characters by default, or the
tokens of the model that is trained (`TokenCount(base_model)`, `evu annotate --filler-tokenizer`),
since the loss is counted per token and the filler's common words run about 4 characters a token
against about 3 for EVU's object names and numbers (measured: 77 tokens against 103 at the same
312 characters).

`filler_text(task_id, length, measure)` is the text; `evu_length(fields, measure)` what EVU's
fields add to one step's target."""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from evu_programs.envs.base import EnvSpec, Task, TextEnv
from evu_programs.prompting.labels import field_label

__all__ = [
    "FILLER_FIELD", "SENTENCES", "FillerWriter", "TokenCount", "with_filler", "filler_text", "evu_length",
]  # fmt: skip

#: A text's length in some unit (characters: `len`; tokens: `TokenCount`).
Measure = Callable[[str], int]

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


class TokenCount:
    """A text's length in the tokens of base model `model` (a `train.base` name or checkpoint
    folder), its tokenizer loaded at the first call; picklable, so a writer holding it can go
    to Ray actors."""

    def __init__(self, model: str):
        self.model = model
        self._tokenizer: Any = None

    def __call__(self, text: str) -> int:
        if self._tokenizer is None:
            from transformers import AutoTokenizer

            from evu_programs.train.base import prepare_base_model

            self._tokenizer = AutoTokenizer.from_pretrained(str(prepare_base_model(self.model)))
        return len(self._tokenizer(text, add_special_tokens=False)["input_ids"])

    def __getstate__(self) -> dict[str, Any]:
        return {"model": self.model, "_tokenizer": None}


def _line(name: str, value: str, measure: Measure = len) -> int:
    """The length field `name` with `value` takes in a target (`Label: value` and its newline)."""
    return measure(f"{field_label(name)}: {value}\n")


def evu_length(fields: Mapping[str, str], measure: Measure = len) -> int:
    """What EVU's own fields (those ReAct lacks) add to one step's target, given the step's
    written `fields`, in `measure`'s unit."""
    return sum(_line(name, str(fields.get(name) or ""), measure) for name in _evu_fields())


def filler_text(task_id: str, length: int, measure: Measure = len) -> str:
    """About `length` (in `measure`'s unit) of neutral sentences on one line, cut at a word (at
    least one word); which sentence comes first depends on `task_id` only."""
    start = int(hashlib.sha256(task_id.encode()).hexdigest(), 16) % len(SENTENCES)
    words: list[str] = []
    i = start
    while True:
        for word in SENTENCES[i % len(SENTENCES)].split():
            if words and measure(" ".join([*words, word])) > length:
                return " ".join(words)
            words.append(word)
        i += 1


class FillerWriter:
    """A `FieldWriter` that writes what `inner` writes, plus `filler` at every step, its length
    matched in `measure`'s unit (characters by default)."""

    def __init__(self, inner: Any, measure: Measure = len):
        self.inner, self.measure = inner, measure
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
        mean = sum(evu_length(s, self.measure) for s in steps) / len(steps)
        target = max(1, round(mean - _line(FILLER_FIELD, "", self.measure)))
        text = filler_text(task.id, target, self.measure)
        return [{**s, FILLER_FIELD: text} for s in steps]


def with_filler(writer: Any, measure: Measure = len) -> FillerWriter:
    """`writer` with the length-matched control's `filler` field added to every step, its
    length matched in `measure`'s unit."""
    inner = writer.inner if isinstance(writer, FillerWriter) else writer
    return FillerWriter(inner, measure)
