"""The contexts a belief is probed in, rebuilt from the exact messages a run recorded.

A case is step t of an episode: a_{t-1} was the action before, o_t what the env answered,
and the questions are about the state o_t reports. For a base policy (no belief fields):

- `current`: the prompt of step t-1 (the context up to o_{t-1}, before a_{t-1} is chosen);
- `estimated`: that prompt plus the reply that chose a_{t-1};
- `subsequent`: the prompt of step t (o_t now in view).

For a variant with a belief intervention (EVU and the others) the prompt of step t holds
B_{t-1}, a_{t-1} and o_t:

- `current`: that prompt;
- then one stage per intervention field, the reply written up to and including it:
  `estimated` (expectation), `verified` (verification), `updated` (belief state); other
  interventions' fields are stages under their own names.

In fused mode the reply prefix comes from the one call of the step; in chained mode each
field's stage is the prompt of the call that wrote it plus that call's reply up to it. Reply
prefixes are written in the text adapter's labelled format (`Belief State: ...`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from evu_programs.program.variants import Variant
from evu_programs.prompting.labels import field_label
from evu_programs.records import StepRecord

__all__ = [
    "StageContext",
    "STAGE_ORDER",
    "FIELD_STAGES",
    "stage_contexts",
    "stage_names",
    "decision_messages",
]

FIELD_STAGES = {"expectation": "estimated", "verification": "verified", "belief_state": "updated"}
STAGE_ORDER = ("current", "estimated", "verified", "updated", "subsequent")


@dataclass(frozen=True)
class StageContext:
    """One stage: its name and the chat messages the question is appended to."""

    stage: str
    messages: list[dict[str, Any]]


def _outputs_by_call(variant: Variant, t: int, mode: str) -> dict[str, tuple[str, ...]]:
    """call step name -> the fields that call wrote, at env step t."""
    steps = variant.steps_at(t == 0)
    if mode == "fused":
        fields = tuple(o for s in steps for o in s.outputs)
        return {"decide_first" if t == 0 and variant.plans else "decide": fields}
    return {s.name: s.outputs for s in steps}


def _reply(record: StepRecord, fields: Sequence[str]) -> str:
    values = {**record.fields, "action": record.action}
    return "\n".join(f"{field_label(name)}: {values.get(name, '')}" for name in fields)


def _with_reply(messages: list[dict[str, Any]], reply: str) -> list[dict[str, Any]]:
    return [*messages, {"role": "assistant", "content": reply}]


def decision_messages(record: StepRecord) -> list[dict[str, Any]] | None:
    """The prompt of the first call made at a step (None when the step made no call)."""
    return [dict(m) for m in record.calls[0].messages] if record.calls and record.calls[0].messages else None


def stage_contexts(variant: Variant, mode: str, before: StepRecord, now: StepRecord) -> list[StageContext]:
    """The stages of a case (steps t-1 and t), in order; [] when a needed prompt is missing."""
    intervention = [o for s in variant.intervention for o in s.outputs]
    if not intervention:
        prompt_before, prompt_now = decision_messages(before), decision_messages(now)
        if prompt_before is None or prompt_now is None:
            return []
        last = before.calls[-1]
        wrote = _outputs_by_call(variant, before.t, mode).get(last.step, ())
        return [
            StageContext("current", prompt_before),
            StageContext("estimated", _with_reply([dict(m) for m in last.messages], _reply(before, wrote))),
            StageContext("subsequent", prompt_now),
        ]
    prompt_now = decision_messages(now)
    if prompt_now is None:
        return []
    out = [StageContext("current", prompt_now)]
    calls = {c.step: c for c in now.calls}
    for step_name, wrote in _outputs_by_call(variant, now.t, mode).items():
        call = calls.get(step_name)
        for i, name in enumerate(wrote):
            if name not in intervention:
                continue
            if call is None or not call.messages:
                return out
            stage = FIELD_STAGES.get(name, name)
            out.append(
                StageContext(
                    stage, _with_reply([dict(m) for m in call.messages], _reply(now, wrote[: i + 1]))
                )
            )
    return out


def stage_names(variant: Variant) -> list[str]:
    """The stage names of `variant`, in order."""
    intervention = [o for s in variant.intervention for o in s.outputs]
    if not intervention:
        return ["current", "estimated", "subsequent"]
    return ["current"] + [FIELD_STAGES.get(n, n) for n in intervention]
