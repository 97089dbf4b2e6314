"""MEM1, the paper's history-summarisation baseline: one internal state rewritten every turn,
no history in the prompt, composed, played, annotated and listed like any variant."""

from __future__ import annotations

import pytest

import evu_programs as evu
from evu_programs.program.variants import get_variant, variant_info
from evu_programs.testing.lightenv import LIGHT_SPEC
from evu_programs.testing.mock_server import reply_for
from evu_programs.testing.scripted import ScriptedLM
from tests.helpers import evu_in_process


def _user(call: dict) -> str:
    return call["messages"][-1]["content"]


@pytest.mark.parametrize("mode", ["fused", "chained"])
def test_no_history_and_the_state_carries_over(mode, tmp_path):
    states = iter(f"state number {i}" for i in range(100))

    def respond(messages):
        reply = reply_for(messages)
        return reply.replace("mock internal state: nothing unexpected so far.", next(states))

    lm = ScriptedLM(respond)
    result = evu.run("mem1", env=LIGHT_SPEC, split="seen", limit=1, out=tmp_path / "r", model=lm, mode=mode)
    (record,) = result.records
    assert record.success and record.steps >= 8
    decisions = [c for c in lm.history if "Internal State:" not in _user(c).split("Observation:")[-1]]
    prompts = [_user(c) for c in decisions]
    assert all("History:" not in p and "Step 1" not in p for p in prompts)
    written = [s.fields["internal_state"] for s in record.trajectory]
    for earlier, prompt in zip(written, prompts[1:], strict=False):  # each prompt shows the last state
        assert f"Previous Internal State: {earlier}" in prompt
    assert "Previous Internal State: none yet" in prompts[0]
    # flat: without the observation and the valid-action list, the prompt does not grow
    core = [
        len("\n".join(line for line in p.splitlines() if not line.startswith("- "))) - len(s.observation)
        for p, s in zip(prompts[1:], record.trajectory, strict=False)
    ]
    assert max(core) - min(core) <= 20, core  # the last action and state vary; ReAct grows ~60 a step


def test_listed_labelled_and_annotated_from_the_env(tmp_path):
    listed = evu_in_process("variants").stdout.split()
    assert "mem1" in listed and "react+filler" in listed
    assert get_variant("mem1").fields == ("internal_state", "action")
    assert variant_info("mem1").label == "MEM1"
    annotated = evu.annotate("mem1", env=LIGHT_SPEC, tasks=LIGHT_SPEC.tasks("seen")[:1], annotator="env",
                             out=tmp_path / "a")  # fmt: skip
    (record,) = annotated.kept
    states = [s.fields["internal_state"] for s in record.trajectory]
    assert all(states) and "at: cellar" in states[2] and "holding: key" in states[2]
