"""Turning a variant's steps into DSPy signatures: one fused signature, or one per step."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import dspy

from evu_programs.program.steps import Step
from evu_programs.prompting.labels import field_label
from evu_programs.prompting.templates import render
from evu_programs.signatures import TurnContext

__all__ = ["context_fields", "fuse", "chain", "step_guide"]


def context_fields(
    keeps_belief: bool,
    plans: bool,
    first: bool,
    lists_actions: bool,
    *,
    keeps_history: bool = True,
    keeps_state: bool = False,
) -> list[str]:
    """The context inputs a variant's prompt holds at a first or later env step (`keeps_state`:
    the previous internal state, MEM1's; `keeps_history=False`: no earlier turns)."""
    names = ["goal", "history", "previous_action"] if keeps_history else ["goal", "previous_action"]
    if keeps_belief:
        names.append("previous_belief")
    if keeps_state:
        names.append("previous_internal_state")
    if plans and not first:
        names.append("plan")
    if lists_actions:
        names.append("valid_actions")
    names.append("observation")
    return names


def _doc(step: Step) -> str:
    return " ".join(step.signature.instructions.split())


def step_guide(steps: Sequence[Step]) -> str:
    """The step-by-step guide (templates/common/steps.jinja) for a list of steps."""
    titled = [(" / ".join(field_label(o) for o in s.outputs), _doc(s)) for s in steps]
    return render("common/steps.jinja", steps=titled)


def _input(name: str, desc: str | None = None) -> tuple[type, dspy.InputField]:
    info = TurnContext.input_fields.get(name)
    desc = desc or (info.json_schema_extra["desc"] if info else name)
    return str, dspy.InputField(desc=desc)


def _output(info) -> tuple[type, dspy.OutputField]:
    return info.annotation, dspy.OutputField(desc=info.json_schema_extra["desc"])


def fuse(
    steps: Sequence[Step], inputs: Sequence[str], env_instructions: str, name: str
) -> type[dspy.Signature]:
    """One signature holding every step's outputs in step order (the paper's prompting setting)."""
    fields: dict[str, tuple] = {n: _input(n) for n in inputs}
    for step in steps:
        for out, info in step.signature.output_fields.items():
            fields[out] = _output(info)
    instructions = "\n\n".join(p for p in (env_instructions, step_guide(steps)) if p)
    return dspy.make_signature(fields, instructions, signature_name=name)


def chain(
    steps: Sequence[Step], inputs: Sequence[str], env_instructions: str, strict: bool = True
) -> list[type[dspy.Signature]]:
    """One signature per step; each sees the context and the outputs of the steps before it."""
    signatures: list[type[dspy.Signature]] = []
    earlier: dict[str, Any] = {}  # output name -> its field info, from the steps before
    for step in steps:
        hidden = step.hidden_inputs if strict else frozenset()
        fields: dict[str, tuple] = {n: _input(n) for n in inputs if n not in hidden}
        for out, info in earlier.items():
            fields[out] = _input(out, info.json_schema_extra["desc"])
        for out, info in step.signature.output_fields.items():
            fields[out] = _output(info)
        instructions = "\n\n".join(p for p in (env_instructions, _doc(step)) if p)
        signatures.append(dspy.make_signature(fields, instructions, signature_name=step.signature.__name__))
        earlier.update(step.signature.output_fields)
    return signatures
