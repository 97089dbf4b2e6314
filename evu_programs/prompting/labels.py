"""How a field is named in plain labelled text: `belief_state` <-> `Belief State:`.

The text adapter, the parser, the grammar builder and the scripted LMs all use these two
functions, so a label is spelled one way everywhere."""

from __future__ import annotations

import re

__all__ = ["field_label", "label_key"]


def field_label(name: str) -> str:
    """The label a field is written under: 'belief_state' -> 'Belief State'."""
    return " ".join(part.capitalize() for part in name.split("_") if part)


def label_key(label: str) -> str:
    """Normalise a label as written by a model back to a field name: '**Belief  state**' -> 'belief_state'."""
    words = re.findall(r"[a-z0-9]+", label.lower())
    return "_".join(words)
