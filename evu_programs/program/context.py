"""The context policy: what of the episode so far goes into a step's prompt.

Belief variants see the goal, the last k actions, the previous belief and the new
observation (the belief replaces the raw history); plain variants see the last k turns
interleaved (their reasoning, action and what followed). `history=None` keeps every turn. A
variant that carries an internal state (MEM1) sees the goal, that state, the last action and
the observation, and no history at all."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from evu_programs.prompting.labels import field_label

__all__ = ["Turn", "ContextPolicy", "NO_ACTION_YET", "NO_BELIEF_YET"]

NO_ACTION_YET = "none"
NO_BELIEF_YET = "none yet"
_CARRIED_DEFAULTS = {"previous_belief": NO_BELIEF_YET, "previous_internal_state": NO_BELIEF_YET}


@dataclass(frozen=True)
class Turn:
    """One finished env step as the context sees it."""

    t: int
    action: str
    observation: str
    fields: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class ContextPolicy:
    """Renders the context inputs for the next step from the turns so far."""

    keeps_belief: bool
    history: int | None = None
    reasoning_fields: tuple[str, ...] = ()  # shown in interleaved history, e.g. ('thought',)
    carried: dict[str, str] = field(default_factory=dict)  # context input -> the output it shows

    def __post_init__(self) -> None:
        if self.history is not None and self.history < 0:
            raise ValueError("history must be >= 0 or None")

    def window(self, turns: Sequence[Turn]) -> Sequence[Turn]:
        """The last k turns (all when history is None)."""
        if self.history is None:
            return turns
        return turns[-self.history :] if self.history else []

    def render_history(self, turns: Sequence[Turn]) -> str:
        window = self.window(turns)
        if self.keeps_belief:
            return "\n".join(f"{turn.t + 1}. {turn.action or '(no action)'}" for turn in window)
        blocks = []
        for i, turn in enumerate(window):
            lines = [f"Step {turn.t + 1}"]
            lines += [
                f"{field_label(name)}: {turn.fields[name]}"
                for name in self.reasoning_fields
                if turn.fields.get(name)
            ]
            lines.append(f"Action: {turn.action or '(no action)'}")
            if i < len(window) - 1:  # the last turn's result is the current observation
                lines.append(f"Result: {turn.observation}")
            blocks.append("\n".join(lines))
        return "\n\n".join(blocks)

    def carried_value(self, turns: Sequence[Turn], target: str) -> str:
        """The latest non-empty value of the output carried into input `target` (a belief that
        failed to parse leaves the previous one in place)."""
        output = self.carried.get(target)
        for turn in reversed(turns):
            if output and turn.fields.get(output):
                return turn.fields[output]
        return _CARRIED_DEFAULTS.get(target, "")

    def inputs(
        self,
        goal: str,
        turns: Sequence[Turn],
        observation: str,
        valid_actions: Sequence[str] | None = None,
    ) -> dict[str, str]:
        """Every context field's value (a composition passes on the ones its prompt holds)."""
        last = turns[-1] if turns else None
        return {
            "goal": goal,
            "history": self.render_history(turns),
            "previous_action": last.action if last and last.action else NO_ACTION_YET,
            "previous_belief": self.carried_value(turns, "previous_belief"),
            "previous_internal_state": self.carried_value(turns, "previous_internal_state"),
            "plan": self.carried_value(turns, "plan"),
            "valid_actions": "\n".join(f"- {a}" for a in valid_actions) if valid_actions else "",
            "observation": observation,
        }
