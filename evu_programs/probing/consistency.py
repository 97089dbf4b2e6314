"""The reliability check: does the probed answer agree with what the agent then writes?

For each question of a case, the probe's answer (yes when s > 0) in the context where the
agent wrote its next reasoning text is set against what that text says. The text is the
belief state when the variant writes one (probed at the stage just before it), else the
thought (probed in the step's prompt). What the text says is read by the same LM, asked the
same question about the text alone; when the text does not mention the question's subject
at all it counts as "not stated". The result is a confusion matrix, probe answer x stated
answer, and the share of agreement among the stated ones."""

from __future__ import annotations

from evu_programs.probing.prober import LogitProber

__all__ = ["TEXT_FIELDS", "stated_field", "stated_answer", "JUDGE_PROMPT", "confusion"]

TEXT_FIELDS = ("belief_state", "thought")  # in order of preference
JUDGE_PROMPT = (
    "Text: {text}\n\nBased only on this text, answer with one word, yes or no.\nQuestion: {question}"
)


def stated_field(fields: dict[str, str]) -> str | None:
    """The reasoning field whose text is read, or None when the step wrote none."""
    return next((name for name in TEXT_FIELDS if fields.get(name, "").strip()), None)


def stated_answer(prober: LogitProber, text: str, question: str, subject: str) -> str:
    """'yes', 'no' or 'not stated' for what `text` says about `question`."""
    if subject.lower() not in text.lower():
        return "not stated"
    turn = {"role": "user", "content": JUDGE_PROMPT.format(text=text.strip(), question=question)}
    return "yes" if prober.read([turn]).s > 0 else "no"


def confusion(pairs: list[tuple[bool, str]]) -> dict[str, dict[str, int]]:
    """{probed 'yes'/'no': {stated 'yes'/'no'/'not stated': count}}."""
    out = {p: {s: 0 for s in ("yes", "no", "not stated")} for p in ("yes", "no")}
    for probed, stated in pairs:
        out["yes" if probed else "no"][stated] += 1
    return out
