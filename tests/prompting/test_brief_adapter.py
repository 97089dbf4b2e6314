"""The brief adapter: the reply format alone in the system message, the same user message, and
labelled completions that parse and take a grammar like the text adapter's."""

from __future__ import annotations

import dspy
import pytest
from dspy.utils.dummies import DummyLM

import evu_programs as evu
from evu_programs.errors import EvuError
from evu_programs.prompting.adapter import FORMAT_HEADER, BriefTextAdapter


@pytest.mark.parametrize("variant", ["react", "react+evu"])
def test_brief_system_message_is_the_format_alone(variant, sw_spec):
    full = evu.build(variant, env=sw_spec, adapter="text")
    brief = evu.build(variant, env=sw_spec, adapter="brief")
    assert isinstance(brief.adapter, BriefTextAdapter)
    inputs = {"goal": "g", "observation": "o"}
    long = full.adapter.format(full.decide.signature, [], inputs)
    short = brief.adapter.format(brief.decide.signature, [], inputs)
    system = short[0]["content"]
    assert short[1:] == long[1:]  # the user message is the text adapter's
    assert brief.instructions not in system and "teleport OBJ" not in system  # no env rules
    assert "What to write:" not in system and len(system) < len(long[0]["content"]) / 4
    labels = system.split(FORMAT_HEADER + "\n")[1].splitlines()
    assert labels == long[0]["content"].split(FORMAT_HEADER + "\n")[1].splitlines()
    assert labels[-1] == "Action: <action>"


def test_brief_plays_and_accepts_the_action_grammar(sw_spec, gold_task):
    task, gold = gold_task
    program = evu.build("react", env=sw_spec, adapter="brief", max_steps=1)
    lm = DummyLM([{"thought": "go", "action": gold[0]}], adapter=BriefTextAdapter())
    with dspy.context(lm=lm):
        pred = program(task=task)
    assert [r.action for r in pred.trajectory] == [gold[0]]
    with pytest.raises(EvuError, match="text or brief adapter"):
        evu.build("react", env=sw_spec, adapter="chat", constrain="actions")
