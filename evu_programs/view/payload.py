"""An episode's body as the JSON the viewer parses when the episode is opened.

Prompts repeat: every call of an episode sends the same system message, and the history of a
prompt is the previous prompt's history plus one turn. So each message is stored either whole or
as `[p, rest]`: the first `p` UTF-16 code units (JavaScript's string unit) of the same message in
the previous call of the same predictor, then `rest`. `decode_body` undoes it; the page's script
does the same. The JSON is embedded in a `<script type="application/json">` block with `<`, `>` and
`&` written as `\\u003c` escapes, so no text inside it can close the block."""

from __future__ import annotations

import json
from typing import Any

from evu_programs.prompting.labels import field_label
from evu_programs.records import EpisodeRecord, LMCall
from evu_programs.view.marks import mark_steps

__all__ = ["MIN_SHARED", "episode_body", "decode_body", "embed_json", "common_prefix"]

#: Shorter shared prefixes are not worth a reference.
MIN_SHARED = 32


def common_prefix(a: str, b: str) -> int:
    """Length (in code points) of the longest common prefix of `a` and `b`, by bisection in C."""
    lo, hi = 0, min(len(a), len(b))
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if a[:mid] == b[:mid]:
            lo = mid
        else:
            hi = mid - 1
    return lo


def _utf16_len(text: str) -> int:
    return len(text.encode("utf-16-le")) // 2


def _content_text(content: Any) -> str:
    return content if isinstance(content, str) else json.dumps(content, ensure_ascii=False, indent=1)


def _encode_messages(call: LMCall, previous: dict[str, list[str]]) -> list[dict[str, Any]]:
    before = previous.get(call.step, [])
    texts = [_content_text(m.get("content", "")) for m in call.messages]
    out = []
    for j, (message, text) in enumerate(zip(call.messages, texts, strict=True)):
        content: str | list[Any] = text
        if j < len(before):
            p = common_prefix(before[j], text)
            if p >= MIN_SHARED:
                content = [_utf16_len(text[:p]), text[p:]]
        out.append({"role": str(message.get("role", "")), "content": content})
    previous[call.step] = texts
    return out


def episode_body(record: EpisodeRecord) -> dict[str, Any]:
    """Everything the step timeline shows for one episode, ready for `json.dumps`."""
    previous: dict[str, list[str]] = {}
    steps = []
    for step, marks in zip(record.trajectory, mark_steps(record.trajectory), strict=True):
        calls = [
            {
                "step": c.step,
                "messages": _encode_messages(c, previous),
                "completion": c.completion,
                "prompt_tokens": c.prompt_tokens,
                "completion_tokens": c.completion_tokens,
                "cached": c.cached,
                "latency_s": round(c.latency_s, 4),
                "constraint": c.constraint,
            }
            for c in step.calls
        ]
        steps.append(
            {
                "t": step.t,
                "fields": [[name, field_label(name), text] for name, text in step.fields.items()],
                "action": step.action,
                "valid": step.valid,
                "observation": step.observation,
                "reward": step.reward,
                "score": step.score,
                "score_delta": marks.score_delta,
                "done": step.done,
                "parse_error": step.parse_error,
                "contradiction": marks.contradiction,
                "belief_changed": marks.belief_changed,
                "calls": calls,
            }
        )
    return {"episode_id": record.episode_id, "goal": record.goal, "error": record.error, "steps": steps}


def decode_body(body: dict[str, Any]) -> dict[str, Any]:
    """The body with every message content spelled out in full (what the page shows)."""
    previous: dict[str, list[str]] = {}
    for step in body["steps"]:
        for call in step["calls"]:
            before = previous.get(call["step"], [])
            texts = []
            for j, message in enumerate(call["messages"]):
                content = message["content"]
                if isinstance(content, list):
                    units = before[j].encode("utf-16-le")[: 2 * content[0]]
                    content = units.decode("utf-16-le") + content[1]
                message["content"] = content
                texts.append(content)
            previous[call["step"]] = texts
    return body


def embed_json(value: Any) -> str:
    """`value` as compact JSON that is safe as the text of a `<script type="application/json">`."""
    text = json.dumps(value, ensure_ascii=False, separators=(",", ":"))
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
