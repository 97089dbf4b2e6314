"""The adapters keep the env rules outside the optimisable instructions, and TextAdapter works
where DSPy expects a complete adapter (DummyLM, finetune data)."""

from __future__ import annotations

import dspy
import pytest
from dspy.utils.dummies import DummyLM

import evu_programs as evu
from evu_programs.prompting.adapter import TextAdapter


def test_dummy_lm_plays_through_text_adapter(sw_spec, gold_task):
    task, gold = gold_task
    program = evu.build("react", env=sw_spec, max_steps=2)
    lm = DummyLM([{"thought": "first things first", "action": gold[0]}] * 2, adapter=TextAdapter())
    with dspy.context(lm=lm):
        pred = program(task=task)
    assert [r.action for r in pred.trajectory] == [gold[0]] * 2
    assert pred.trajectory[0].valid and pred.trajectory[0].fields == {"thought": "first things first"}
    data = program.adapter.format_finetune_data(
        program.decide.signature,
        [],
        {"goal": "g", "observation": "o"},
        {"thought": "t", "action": "look around"},
    )
    assert data["messages"][-1] == {"role": "assistant", "content": "Thought: t\nAction: look around"}


@pytest.mark.parametrize("adapter", ["text", "chat", "json"])
def test_rules_survive_any_instructions(adapter, sw_spec):
    program = evu.build("react+evu", env=sw_spec, adapter=adapter)
    assert "teleport OBJ" not in program.decide.signature.instructions  # not optimisable text
    program.decide.signature = program.decide.signature.with_instructions("Be brief.")
    system = program.adapter.format(program.decide.signature, [], {"goal": "g", "observation": "o"})[0]
    assert system["role"] == "system" and system["content"].startswith(program.instructions)
    assert "teleport OBJ" in system["content"] and "Be brief." in system["content"]
