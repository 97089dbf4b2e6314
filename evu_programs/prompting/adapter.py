"""`TextAdapter`: fused and chained programs as plain labelled text (`Belief State: ...`).

The system message holds the fixed preamble (the env's rules and action grammar, which no
optimiser edits), the instructions (what an optimiser may rewrite), what each output field must
contain, and the reply format; the user message holds the inputs as labelled sections. Parsing
never raises for a missing field: the value is "" and the agent counts a missing action as invalid.
DSPy's chat and JSON adapters are offered with the same fixed preamble. `BriefTextAdapter` is
the text adapter with a short system message (the reply format alone), for models fine-tuned on
it: their samples and prompts are about a quarter of the length."""

from __future__ import annotations

from typing import Any

import dspy
from dspy.adapters.base import Adapter

from evu_programs.prompting.labels import field_label
from evu_programs.prompting.parsing import parse_labelled
from evu_programs.prompting.templates import render

__all__ = [
    "TextAdapter",
    "BriefTextAdapter",
    "PreambleChatAdapter",
    "PreambleJSONAdapter",
    "FORMAT_HEADER",
    "ADAPTERS",
    "make_adapter",
]

FORMAT_HEADER = "Reply in exactly this format, one field per line, in this order:"


def _desc(info) -> str:
    return (info.json_schema_extra or {}).get("desc", "")


class _Preamble:
    """Puts a fixed text (the env's rules) before whatever system message the adapter writes."""

    preamble: str = ""

    def format_system_message(self, signature: type[dspy.Signature]) -> str:
        body = super().format_system_message(signature)  # type: ignore[misc]
        return f"{self.preamble}\n\n{body}" if self.preamble else body


class PreambleChatAdapter(_Preamble, dspy.ChatAdapter):
    """DSPy's chat adapter with a fixed preamble."""

    def __init__(self, preamble: str = "", **kwargs: Any):
        super().__init__(**kwargs)
        self.preamble = preamble

    def _make_json_adapter_fallback(self) -> Adapter:  # its JSON retry keeps the preamble
        return PreambleJSONAdapter(
            self.preamble,
            use_native_function_calling=self.use_native_function_calling,
            parallel_tool_calls=self.parallel_tool_calls,
        )


class PreambleJSONAdapter(_Preamble, dspy.JSONAdapter):
    """DSPy's JSON adapter with a fixed preamble."""

    def __init__(self, preamble: str = "", **kwargs: Any):
        super().__init__(**kwargs)
        self.preamble = preamble


class TextAdapter(_Preamble, Adapter):
    """Plain labelled text in and out, as the paper's prompts are written.

    `preamble` is rendered first in every system message, whatever the signature's instructions
    say; `EvuProgram` puts the env's rules and action grammar there."""

    def __init__(self, preamble: str = "", **kwargs: Any):
        super().__init__(**kwargs)
        self.preamble = preamble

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
            part
            for part in (
                self.preamble,
                self.format_task_description(signature),
                self.format_field_description(signature),
                self.format_field_structure(signature),
            )
            if part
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

    def format_field_with_value(self, fields_with_values: dict[Any, Any], role: str = "user") -> str:
        """Labelled lines for `{FieldInfoWithName: value}` (what `DummyLM` and DSPy's tools use)."""
        lines = []
        for field, value in fields_with_values.items():
            text = str(value).strip()
            label = field_label(field.name)
            lines.append(f"{label}:\n{text}" if "\n" in text and role == "user" else f"{label}: {text}")
        return ("\n\n" if role == "user" else "\n").join(lines)

    def format_finetune_data(
        self,
        signature: type[dspy.Signature],
        demos: list[dict[str, Any]],
        inputs: dict[str, Any],
        outputs: dict[str, Any],
    ) -> dict[str, list[Any]]:
        """The call as an OpenAI-style chat record (what `BootstrapFinetune` writes)."""
        messages = self.format(signature=signature, demos=demos, inputs=inputs)
        reply = self.format_assistant_message_content(signature=signature, outputs=outputs)
        return {"messages": [*messages, {"role": "assistant", "content": reply}]}

    def parse(self, signature: type[dspy.Signature], completion: str) -> dict[str, Any]:
        values, _ = parse_labelled(completion, list(signature.output_fields))
        return values


class BriefTextAdapter(TextAdapter):
    """`TextAdapter` whose system message is only the reply format (`templates/common/brief.jinja`):
    no env rules, no step guide, no field descriptions. For a model trained on this adapter's
    samples (`evu export` of an annotation made with it), which learns the fields from the data,
    not from the prose. The preamble is kept (`preamble`) but not rendered, and neither are the
    signature's instructions, so a prompt optimiser has nothing to rewrite here."""

    def format_system_message(self, signature: type[dspy.Signature]) -> str:
        return render("common/brief.jinja", structure=self.format_field_structure(signature))


ADAPTERS = {
    "text": TextAdapter,
    "brief": BriefTextAdapter,
    "chat": PreambleChatAdapter,
    "json": PreambleJSONAdapter,
}


def make_adapter(name: str, preamble: str = "") -> Adapter:
    """An adapter by name: 'text' (ours, default), 'chat' or 'json' (DSPy's), each rendering
    `preamble` first in its system message."""
    from evu_programs.errors import UnknownNameError

    if name not in ADAPTERS:
        raise UnknownNameError("adapter", name, ADAPTERS)
    return ADAPTERS[name](preamble=preamble)
