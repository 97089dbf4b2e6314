"""A scripted LM for optimiser runs: it replays a gold path in every episode, and answers the
optimisers' own prompts (MIPROv2's proposer in DSPy's chat format, GEPA's reflection) with a
recognisable new instruction, so a whole optimisation runs offline and deterministically."""

from __future__ import annotations

import json
import re
import threading
from collections.abc import Sequence
from typing import Any

from evu_programs.prompting.adapter import FORMAT_HEADER
from evu_programs.prompting.labels import field_label
from evu_programs.testing.scripted import ScriptedLM, requested_fields

__all__ = ["optimizer_lm", "PROPOSED_INSTRUCTION"]

#: The instruction every scripted proposal or reflection writes.
PROPOSED_INSTRUCTION = "Check the belief against each new observation, then pick the next command."
_CHAT_OUTPUT = re.compile(r"^\d+\. `(\w+)`", re.MULTILINE)
_FIRST_TURN = f"{field_label('previous_action')}: none"


class _Replayer:
    """Answers our labelled prompts with the gold path, restarting it whenever a prompt shows
    the first turn of an episode (no previous action)."""

    def __init__(self, actions: Sequence[str], needs: str | None = None):
        self.actions, self.next, self.lock = list(actions), 0, threading.Lock()
        self.needs = needs

    def agent_reply(self, messages: list[dict[str, Any]]) -> str:
        last = str(messages[-1].get("content", ""))
        lines = []
        for name in requested_fields(messages):
            if name != "action":
                lines.append(f"{field_label(name)}: my {name.replace('_', ' ')} for this turn")
                continue
            with self.lock:
                if _FIRST_TURN in last.splitlines():
                    self.next = 0
                value = self.actions[self.next] if self.next < len(self.actions) else "look around"
                self.next += 1
            if self.needs is not None and self.needs not in str(messages[0].get("content", "")):
                value = "look around"  # the gold path is only played when instructed to
            lines.append(f"{field_label(name)}: {value}")
        return "\n".join(lines)

    def __call__(self, messages: list[dict[str, Any]]) -> str:
        system = next((str(m["content"]) for m in messages if m.get("role") == "system"), "")
        if FORMAT_HEADER in system:
            return self.agent_reply(messages)
        if "[[ ## " in system:  # DSPy's chat format: answer each output field it asks for
            outputs = system.split("Your output fields are:", 1)[-1].split("All interactions", 1)[0]
            names = _CHAT_OUTPUT.findall(outputs)
            if "JSON object" in system:  # DSPy's JSON adapter (also its fallback for chat)
                return json.dumps({n: PROPOSED_INSTRUCTION for n in names})
            parts = [f"[[ ## {n} ## ]]\n{PROPOSED_INSTRUCTION}" for n in names]
            return "\n\n".join([*parts, "[[ ## completed ## ]]"])
        return f"```\n{PROPOSED_INSTRUCTION}\n```"  # GEPA's reflection prompt


def optimizer_lm(
    actions: Sequence[str], needs: str | None = None, model: str = "scripted/gold"
) -> ScriptedLM:
    """A `ScriptedLM` that plays `actions` in every episode and answers optimiser prompts.

    With `needs`, an agent prompt whose system message lacks that text gets 'look around'
    instead of the gold action, so an optimiser that installs the instruction `needs` (say,
    `PROPOSED_INSTRUCTION`) measurably improves the program."""
    return ScriptedLM(_Replayer(actions, needs), model=model)
