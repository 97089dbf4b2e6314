"""`TextAdapter`: fused and chained programs as plain labelled text (`Belief State: ...`).

The system message holds the instructions, what each output field must contain, and the
reply format; the user message holds the inputs as labelled sections. Parsing never raises
for a missing field: the value is "" and the agent counts a missing action as invalid."""

from __future__ import annotations

from typing import Any

import dspy
from dspy.adapters.base import Adapter

from evu_programs.prompting.labels import field_label
from evu_programs.prompting.parsing import parse_labelled

__all__ = ["TextAdapter", "FORMAT_HEADER", "ADAPTERS", "make_adapter"]

FORMAT_HEADER = "Reply in exactly this format, one field per line, in this order:"


def _desc(info) -> str:
    return (info.json_schema_extra or {}).get("desc", "")


class TextAdapter(Adapter):
    """Plain labelled text in and out, as the paper's prompts are written."""

    def format_field_description(self, signature: type[dspy.Signature]) -> str:
        lines = ["What to write:"]
        lines += [f"- {field_label(n)}: {_desc(f)}" for n, f in signature.output_fields.items()]
        return "\n".join(lines)

    def format_field_structure(self, signature: type[dspy.Signature]) -> str:
        lines = [FORMAT_HEADER]
        lines += [f"{field_label(n)}: <{n}>" for n in signature.output_fields]
        return "\n".join(lines)

    def format_task_description(self, signature: type[dspy.Signature]) -> str:
        return signature.instructions

    def format_system_message(self, signature: type[dspy.Signature]) -> str:
        return "\n\n".join(
            [
                self.format_task_description(signature),
                self.format_field_description(signature),
                self.format_field_structure(signature),
            ]
        )

    def format_user_message_content(
        self,
        signature: type[dspy.Signature],
        inputs: dict[str, Any],
        prefix: str = "",
        suffix: str = "",
        main_request: bool = False,
    ) -> str:
        parts = [prefix] if prefix else []
        for name in signature.input_fields:
            value = inputs.get(name)
            if value is None or value == "":
                continue
            text = str(value).strip()
            label = field_label(name)
            parts.append(f"{label}:\n{text}" if "\n" in text else f"{label}: {text}")
        if suffix:
            parts.append(suffix)
        return "\n\n".join(parts)

    def format_assistant_message_content(
        self,
        signature: type[dspy.Signature],
        outputs: dict[str, Any],
        missing_field_message: str | None = None,
    ) -> str:
        return "\n".join(
            f"{field_label(n)}: {outputs.get(n, missing_field_message) or ''}"
            for n in signature.output_fields
        )

    def parse(self, signature: type[dspy.Signature], completion: str) -> dict[str, Any]:
        values, _ = parse_labelled(completion, list(signature.output_fields))
        return values


ADAPTERS = {"text": TextAdapter, "chat": dspy.ChatAdapter, "json": dspy.JSONAdapter}


def make_adapter(name: str) -> Adapter:
    """An adapter by name: 'text' (ours, default), 'chat' or 'json' (DSPy's)."""
    from evu_programs.errors import UnknownNameError

    if name not in ADAPTERS:
        raise UnknownNameError("adapter", name, ADAPTERS)
    return ADAPTERS[name]()
