"""A composition step: one signature, when it runs, and what it may not see."""

from __future__ import annotations

from dataclasses import dataclass, field

import dspy

__all__ = ["Step", "rename_output"]


@dataclass(frozen=True)
class Step:
    """One step of a variant: a signature whose outputs the agent writes at each env step.

    `first_only` steps (Plan) run at the first env step only; `hidden_inputs` are context
    fields kept out of this step's prompt in chained mode (a strict Estimate does not see
    the new observation). `carries` maps an output to the context input that shows it at
    later env steps (Update: `belief_state` -> `previous_belief`); the input holds the latest
    non-empty value written, so an unreadable belief leaves the previous one in place."""

    name: str
    signature: type[dspy.Signature]
    first_only: bool = False
    hidden_inputs: frozenset[str] = field(default_factory=frozenset)
    carries: tuple[tuple[str, str], ...] = ()

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"step name {self.name!r} must be a Python identifier")
        if not self.signature.output_fields:
            raise ValueError(f"step {self.name!r}: signature {self.signature.__name__} has no output field")
        for output, _ in self.carries:
            if output not in self.signature.output_fields:
                raise ValueError(f"step {self.name!r} carries {output!r}, which it does not write")

    @property
    def outputs(self) -> tuple[str, ...]:
        return tuple(self.signature.output_fields)


def rename_output(signature: type[dspy.Signature], old: str, new: str, instructions: str | None = None):
    """A copy of a one-output signature whose output is called `new` (signatures are immutable)."""
    info = signature.output_fields[old]
    renamed = signature.delete(old).append(new, dspy.OutputField(desc=info.json_schema_extra["desc"]), str)
    return renamed.with_instructions(instructions) if instructions else renamed
