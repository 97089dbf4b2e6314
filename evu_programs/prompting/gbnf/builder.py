"""GBNF grammars for constrained decoding, generated from a composition's output fields.

A completion in the project's plain labelled format is one field per line, in field order,
each written as `Label: content`, with the `action` field last. `build_gbnf` turns a list of
`FieldFormat` into a GBNF grammar that admits exactly such completions:

- `format` mode: every field is a bounded line (or a bounded block, for multiline fields),
  the action a bounded free line;
- `actions` mode: the action must also be one of the env's valid actions (a literal
  alternation, factored as a prefix tree so a llama.cpp server keeps one grammar stack per
  prefix even for thousands of actions) or, when no list is given, one of the env's action
  templates with each placeholder (OBJ, RECEP, OBJ_1, LOC, ...) as a short lowercase phrase.

Bounds matter: small models otherwise ramble until the token limit. A line's content is
printable ASCII, starts with a non-space character and has at most `max_chars` characters;
a block's continuation lines start with a list marker (digit, `-`, `*`); nothing may follow
the action (the server then has to stop). Since every token writes at least one byte, the
grammar's longest completion also bounds its tokens: the request mapping
(`evu_programs.lm.backends.grammar_request`) sets `max_tokens` to it, so the limit never cuts
the action off. This module builds grammars; `matcher` checks text against them.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, get_args, get_origin

from evu_programs.prompting.labels import field_label

__all__ = [
    "FieldFormat",
    "DEFAULT_MAX_CHARS",
    "build_gbnf",
    "fields_from_signature",
    "max_completion_chars",
    "gbnf_literal",
]

ACTION_FIELD = "action"

# Per-field bounds (characters per line); a field not listed gets `_FALLBACK_MAX_CHARS`.
DEFAULT_MAX_CHARS: dict[str, int] = {
    "expectation": 160,
    "verification": 160,
    "belief_state": 240,
    "restated_observation": 240,
    "reflection": 200,
    "current_state": 200,
    "hypothetical_action": 80,
    "predicted_state": 200,
    "thought": 200,
    "plan": 300,
    "action": 80,
}
_FALLBACK_MAX_CHARS = 200

# A placeholder in an action template: an upper-case word such as OBJ, RECEP, OBJ_1, LOC.
_PLACEHOLDER = re.compile(r"\b[A-Z][A-Z0-9]*(?:_[A-Z0-9]+)*\b")
_PHRASE_WORDS = 6  # a placeholder is 1..6 lowercase words ...
_WORD_CHARS = 24  # ... of at most 24 characters each


@dataclass(frozen=True)
class FieldFormat:
    """How one output field may be written: `label: content`, bounded.

    `max_chars` bounds each line's content. A `multiline` field is a block: its first line
    follows the label, and up to `max_lines - 1` further lines follow, each starting with a
    list marker (a digit, `-` or `*`) so a continuation line cannot pass for another label."""

    name: str
    label: str
    max_chars: int = _FALLBACK_MAX_CHARS
    multiline: bool = False
    max_lines: int = 8

    def __post_init__(self) -> None:
        if self.max_chars < 1 or self.max_lines < 1:
            raise ValueError(f"field {self.name!r}: max_chars and max_lines must be >= 1")
        if "\n" in self.label or not self.label.strip():
            raise ValueError(f"field {self.name!r}: label must be a non-empty single line")


def gbnf_literal(text: str) -> str:
    """`text` as a GBNF string literal, with quotes, backslashes and control characters escaped."""
    out = []
    for ch in text:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\r":
            out.append("\\r")
        elif ch == "\t":
            out.append("\\t")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\x{ord(ch):02X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


# Field text is printable ASCII: every token then writes at least one character, so a
# grammar's length bound is also a token bound (and no emoji or stray control characters).
_FIRST = "[!-~]"
_CHAR = "[ -~]"


def _line_rule(n: int) -> tuple[str, str]:
    return f"line-{n}", _FIRST if n == 1 else f"{_FIRST} {_CHAR}{{0,{n - 1}}}"


def _block_rule(n: int, lines: int) -> tuple[str, str]:
    if lines == 1:
        return f"block-{n}-1", f"line-{n}"
    rest = "" if n == 1 else f" {_CHAR}{{0,{n - 1}}}"
    return f"block-{n}-{lines}", f'line-{n} ("\\n" [0-9*-]{rest}){{0,{lines - 1}}}'


def _trie_expr(actions: Sequence[str]) -> str:
    """A GBNF expression matching exactly the given strings, factored by shared prefixes."""
    root: dict[str, Any] = {}
    for action in actions:
        node = root
        for ch in action:
            node = node.setdefault(ch, {})
        node[""] = {}  # end marker

    def emit(node: dict[str, Any]) -> str:
        terminal = "" in node
        alts = []
        for ch in sorted(k for k in node if k):
            # follow a chain of single-child, non-terminal nodes into one literal
            label, child = ch, node[ch]
            while len(child) == 1 and "" not in child:
                ((nxt, child),) = child.items()
                label += nxt
            rest = emit(child)
            alts.append(gbnf_literal(label) + (" " + rest if rest else ""))
        if not alts:
            return ""
        body = alts[0] if len(alts) == 1 else "(" + " | ".join(alts) + ")"
        if terminal:
            return f"({body})?" if len(alts) == 1 else body + "?"
        return body

    return emit(root)


def _template_expr(template: str) -> str:
    parts, pos = [], 0
    for m in _PLACEHOLDER.finditer(template):
        if m.start() > pos:
            parts.append(gbnf_literal(template[pos : m.start()]))
        parts.append("phrase")
        pos = m.end()
    if pos < len(template):
        parts.append(gbnf_literal(template[pos:]))
    return " ".join(parts)


def build_gbnf(
    fields: Sequence[FieldFormat],
    *,
    mode: Literal["format", "actions"],
    actions: Sequence[str] | None = None,
    action_templates: Sequence[str] | None = None,
) -> str:
    """A GBNF grammar admitting the labelled completion for `fields`, in order.

    The field named `action`, when present, must be last: in `format` mode it is a bounded
    free line; in `actions` mode it is one of `actions` (exact strings) or, when `actions` is
    None or empty, one of `action_templates` with placeholders as short lowercase phrases.
    A field list without an action (a chained step such as Estimate) is format-only."""
    if mode not in ("format", "actions"):
        raise ValueError(f"unknown constraint mode {mode!r}; valid: format, actions")
    if not fields:
        raise ValueError("build_gbnf needs at least one field")
    names = [f.name for f in fields]
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate field names in {names}")
    if ACTION_FIELD in names[:-1]:
        raise ValueError("the 'action' field must come last")

    rules: dict[str, str] = {}
    parts: list[str] = []
    for i, f in enumerate(fields):
        prefix = gbnf_literal(("\n" if i else "") + f.label + ": ")
        if f.name == ACTION_FIELD:
            parts.append(f"{prefix} action")
            continue
        if f.multiline:
            name, body = _block_rule(f.max_chars, f.max_lines)
        else:
            name, body = _line_rule(f.max_chars)
        rules[name] = body
        if f.multiline and f.max_lines > 1:
            rules.setdefault(*_line_rule(f.max_chars))
        parts.append(f"{prefix} {name}")

    if names[-1] == ACTION_FIELD:
        action_field = fields[-1]
        choices = [a for a in dict.fromkeys(actions or ()) if a]
        templates = [t for t in dict.fromkeys(action_templates or ()) if t.strip()]
        if mode == "format":
            name, body = _line_rule(action_field.max_chars)
            rules[name] = body
            rules["action"] = name
        elif choices:
            rules["action"] = _trie_expr(choices)
        elif templates:
            rules["action"] = " | ".join(_template_expr(t) for t in templates)
            if "phrase" in rules["action"]:
                rules["phrase"] = f'word (" " word){{0,{_PHRASE_WORDS - 1}}}'
                rules["word"] = f"[a-z0-9] [a-z0-9'-]{{0,{_WORD_CHARS - 1}}}"
        else:
            raise ValueError("mode 'actions' needs a non-empty `actions` list or `action_templates`")

    header = f"# EVU completion grammar ({mode}): {', '.join(names)}"
    lines = [header, "root ::= " + " ".join(parts)]
    lines += [f"{name} ::= {body}" for name, body in rules.items()]
    return "\n".join(lines) + "\n"


def max_completion_chars(fields: Sequence[FieldFormat], actions: Sequence[str] | None = None) -> int:
    """The longest completion the grammar for `fields` admits, in characters (labels included).

    Useful to pick `max_tokens`: a completion cut by the token limit loses its last fields,
    the action first. With `actions`, the action's bound is the longest listed action."""
    total = 0
    for i, f in enumerate(fields):
        width = f.max_chars
        if f.name == ACTION_FIELD and actions:
            width = max(map(len, actions))
        lines = f.max_lines if f.multiline else 1
        total += (1 if i else 0) + len(f.label) + 2 + lines * width + (lines - 1)
    return total


def _is_multiline(name: str, annotation: Any) -> bool:
    origin = get_origin(annotation)
    if origin is None:
        return annotation in (list, tuple)
    if origin in (list, tuple):
        return True
    # Optional[list[str]] and the like
    return any(_is_multiline("", arg) for arg in get_args(annotation) if arg is not type(None))


def fields_from_signature(signature: Any, *, max_chars: Mapping[str, int] | None = None) -> list[FieldFormat]:
    """The `FieldFormat`s of a `dspy.Signature` class's output fields, in order.

    Labels come from `field_label`; bounds from `max_chars` (per field name), else
    `DEFAULT_MAX_CHARS`; list-typed fields are blocks (the plan is "a numbered sequence ... on one
    line", so no text field is)."""
    limits = {**DEFAULT_MAX_CHARS, **(max_chars or {})}
    out = []
    for name, field in signature.output_fields.items():
        base = re.sub(r"_\d+$", "", name)  # reflection_2 -> reflection
        limit = limits.get(name, limits.get(base, _FALLBACK_MAX_CHARS))
        annotation = getattr(field, "annotation", str)
        out.append(
            FieldFormat(name, field_label(name), max_chars=limit, multiline=_is_multiline(name, annotation))
        )
    return out
