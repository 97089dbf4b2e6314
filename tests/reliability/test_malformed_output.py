"""Malformed completions, written after what real models emit, through the parser, the
TextAdapter and a whole episode: none crashes; an action present is recovered; a reply without
one is an invalid step the env is told about."""

from __future__ import annotations

import dspy
import pytest

import evu_programs as evu
from evu_programs.prompting.adapter import TextAdapter
from evu_programs.prompting.parsing import parse_labelled
from evu_programs.testing.lightenv import LIGHT_SPEC, make_tasks
from evu_programs.testing.scripted import ScriptedLM

FIELDS = ["thought", "action"]
ACT = "open the drawer"

# (completion, the action to recover or "" when there is none)
CORPUS = [
    ("Thought: check the drawer\nAction: open the drawer", ACT),
    ("thought: check\naction: open the drawer", ACT),
    ("THOUGHT: check\nACTION: open the drawer", ACT),
    ("**Thought:** check\n**Action:** open the drawer", ACT),
    ("**Thought**: check\n**Action**: open the drawer", ACT),
    ("## Thought\ncheck the drawer\n## Action\nopen the drawer", ACT),
    ("### Thought:\ncheck\n### Action:\nopen the drawer", ACT),
    ("- Thought: check\n- Action: open the drawer", ACT),
    ("1. Thought: check\n2. Action: open the drawer", ACT),
    ("```\nThought: check\nAction: open the drawer\n```", ACT),
    ("Sure! Here is my answer.\n\nThought: check\nAction: open the drawer\n\nLet me know!", ACT),
    ("Action: open the drawer\nThought: fields out of order", ACT),
    ("Thought: check\nAction: `open the drawer`", ACT),
    ('Thought: check\nAction: "open the drawer"', ACT),
    ("Thought: check\nAction: open the drawer.", ACT),
    ("Thought: check\nAction: **open the drawer**", ACT),
    ("Thought: check\nAction:\nopen the drawer", ACT),
    ("Thought: check\nAction: open the drawer\nAction: look around", ACT),  # repeated: first wins
    ("Thought: a\nThought: b\nAction: open the drawer", ACT),
    ("Thought: check\nAction：open the drawer", ACT),  # full-width colon
    ('{"thought": "check", "action": "open the drawer"}', ACT),
    ('```json\n{"thought": "check", "action": "open the drawer"}\n```', ACT),
    ('{"Thought": "check", "Action": "open the drawer"}', ACT),
    ('Here you go: {"action": "open the drawer", "thought": "check"}', ACT),
    ("> Thought: check\n> Action: open the drawer", ACT),
    ("Thought: check\nAction:   open   the   drawer  ", ACT),
    ("Thought: I will open it\nNext Action: open the drawer", ""),  # another label, not ours
    ("Thought: check\nAct", ""),  # truncated mid-label
    ("Thought: check the dra", ""),  # truncated mid-field, no action yet
    ("Thought: check\nAction:", ""),  # truncated right after the label
    ("", ""),
    ("   \n\n  ", ""),
    ("I'm sorry, I can't help with that.", ""),
    ("<think>hmm</think>", ""),
    ('{"thought": "check"', ""),  # a JSON object cut short
    ("[]", ""),
    ("null", ""),
    ("Thought: " + "very long " * 500 + "\nAction: open the drawer", ACT),
    ("\x00\x01 Thought: check\nAction: open the drawer", ACT),
    ("Thought: check\nAction: open the drawer\n\n---\nObservation: the drawer is open", ACT),
]


@pytest.mark.parametrize("completion, action", CORPUS)
def test_parser_recovers_the_action_or_reports_it_missing(completion, action):
    values, missing = parse_labelled(completion, FIELDS)
    assert set(values) == set(FIELDS)
    assert values["action"] == action
    assert ("action" in missing) == (not action)


def test_corpus_is_long_and_covers_both_outcomes():
    assert len(CORPUS) >= 40
    assert sum(bool(a) for _, a in CORPUS) >= 25 and sum(not a for _, a in CORPUS) >= 10


@pytest.mark.parametrize("completion, action", CORPUS)
def test_text_adapter_never_raises(completion, action):
    signature = dspy.Signature("goal -> thought, action")
    assert TextAdapter().parse(signature, completion)["action"] == action


def test_whole_episodes_survive_malformed_replies(tmp_path):
    replies = iter([c for c, _ in CORPUS] * 10)
    lm = ScriptedLM(lambda messages: next(replies))
    result = evu.run("react", LIGHT_SPEC, out=tmp_path / "run", model=lm, tasks=make_tasks(4), max_steps=10)
    assert result.errors == 0
    steps = [s for r in result.records for s in r.trajectory]
    assert len(steps) == 40
    missing = [s for s in steps if not s.action]
    assert missing and all(not s.valid for s in missing)  # an invalid step, and the env was told
    assert all(s.observation for s in missing)
    assert any(s.action == ACT for s in steps)
