"""The paper's short-context control: do the neglect cases still show belief inertia when the
prompt keeps only the last k turns?

A crowded context could explain inertia on its own (the model misses o_t among many turns). So
each case is probed again with the history of every stage's prompt cut to the last k turns
(`cut_history`: the recorded prompt, with earlier turns of its `History:` field removed), and
the share of cases that show inertia is compared with the full context's.

Inertia (`INERTIA_DEFINITION`): at the variant's last stage, where o_t has been read and, for a
belief variant, the belief rewritten, the case's mean debiased belief value A over its questions
is at most 0, that is the model's belief does not side with what the env just showed. The share
comes with a Wilson 95% interval over cases."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from evu_programs.probing.rows import ProbeRow
from evu_programs.probing.stages import STAGE_ORDER
from evu_programs.prompting.labels import field_label
from evu_programs.results.metrics import proportion_text, wilson_interval

__all__ = ["INERTIA_DEFINITION", "cut_history", "inertia_share", "short_context_rows"]

INERTIA_DEFINITION = (
    "a case shows inertia when, at the variant's last stage (o_t read; for a belief variant the "
    "belief rewritten), its mean debiased belief value A over the case's questions is <= 0"
)
_HISTORY = f"{field_label('history')}:"
_NEXT = f"\n\n{field_label('previous_action')}:"


def _cut(value: str, k: int, keeps_belief: bool) -> str:
    """The last `k` turns of a rendered history (`program.context.ContextPolicy.render_history`):
    one numbered action line each where the variant keeps a belief, else one `Step N` block."""
    if k == 0:
        return ""
    if keeps_belief:
        return "\n".join(value.strip("\n").split("\n")[-k:])
    return "\n\n".join(value.strip("\n").split("\n\n")[-k:])


def cut_history(messages: Sequence[dict[str, Any]], k: int, keeps_belief: bool) -> list[dict[str, Any]]:
    """`messages` with the `History:` field of each user message cut to its last `k` turns; the
    turns are read as the variant's context rendered them, so `keeps_belief` is the variant's own
    `Variant.keeps_belief` (an action line per turn when true, a `Step N` block per turn when
    false). A message without that field is kept as it is."""
    out = []
    for message in messages:
        text = message.get("content")
        if message.get("role") != "user" or not isinstance(text, str) or _HISTORY not in text:
            out.append(dict(message))
            continue
        start = text.index(_HISTORY) + len(_HISTORY)
        end = text.find(_NEXT, start)
        end = len(text) if end < 0 else end
        kept = _cut(text[start:end], k, keeps_belief)
        out.append({**message, "content": text[:start] + ("\n" + kept if kept else "") + text[end:]})
    return out


def _last_stage(rows: Sequence[ProbeRow]) -> dict[str, str]:
    """Each variant's last stage among its rows."""
    order = {s: i for i, s in enumerate(STAGE_ORDER)}
    last: dict[str, str] = {}
    for row in rows:
        seen = last.get(row.variant)
        if seen is None or order.get(row.stage, -1) > order.get(seen, -1):
            last[row.variant] = row.stage
    return last


def inertia_share(rows: Sequence[ProbeRow]) -> dict[str, dict[str, Any]]:
    """Per run (and its variant): the stage read, the cases, how many show inertia, the share
    and its Wilson 95% interval."""
    last = _last_stage(rows)
    cases: dict[tuple[str, str], dict[tuple[str, int], list[float]]] = {}
    for row in rows:
        if row.stage == last[row.variant] and row.A is not None:
            cases.setdefault((row.run, row.variant), {}).setdefault((row.episode_id, row.t), []).append(row.A)
    out = {}
    for (run, variant), found in cases.items():
        inert = sum(sum(values) / len(values) <= 0 for values in found.values())
        n = len(found)
        out[run] = {
            "variant": variant,
            "stage": last[variant],
            "cases": n,
            "inertia": inert,
            "share": inert / n if n else None,
            "ci": wilson_interval(inert, n) if n else None,
        }
    return out


def short_context_rows(full: Sequence[ProbeRow], cut: Sequence[ProbeRow], k: int) -> list[dict[str, Any]]:
    """One row per run: the inertia share with the full context and with the last `k` turns."""
    a, b = inertia_share(full), inertia_share(cut)
    return [{"run": run, "history": k, "full": a[run], "cut": b.get(run)} for run in a]


def to_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """The comparison as a markdown table, with the definition under it."""

    def cell(entry: dict[str, Any] | None) -> str:
        if not entry or entry["share"] is None:
            return "n/a"
        return proportion_text(entry["inertia"], entry["cases"])

    lines = [
        "| run | variant | stage | inertia, full context | inertia, last k turns |",
        "|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['run']} | {row['full']['variant']} | {row['full']['stage']} | {cell(row['full'])} | "
            f"{cell(row['cut'])} (k={row['history']}) |"
        )
    return "\n".join(lines) + f"\n\nInertia: {INERTIA_DEFINITION}; 95% Wilson intervals over cases.\n"
