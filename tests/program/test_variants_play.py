"""Every registered variant and those outside the grid (MEM1, the filler control), fused and
chained, plays a real ScienceWorld episode to success."""

from __future__ import annotations

import dspy
import pytest

import evu_programs as evu
from evu_programs.program.variants import controls
from evu_programs.testing.scripted import ScriptedLM, gold_responder

ALL = evu.variants()


def test_twenty_one_names():
    assert len(ALL) == 21
    for base in ("nothinking", "react", "plan-and-act"):
        assert base in ALL
        for intervention in ("evu", "dbi", "obi", "reflact", "vagen", "multi-reflection"):
            assert f"{base}+{intervention}" in ALL


@pytest.mark.parametrize("mode", ["fused", "chained"])
@pytest.mark.parametrize("name", [*ALL, *controls()])
def test_variant_reaches_score_100(name, mode, sw_spec, gold_task):
    task, gold = gold_task
    variant = evu.get_variant(name)
    program = evu.build(name, env=sw_spec, mode=mode)
    lm = ScriptedLM(gold_responder(gold))
    with dspy.context(lm=lm):
        pred = program(task=task)
    assert pred.success is True
    assert pred.score == 100
    assert pred.steps == len(gold)
    for record in pred.trajectory:
        expected = {f for s in variant.steps_at(record.t == 0) for f in s.outputs} - {"action"}
        assert set(record.fields) == expected
        assert all(record.fields.values()), record.fields
        assert record.action == gold[record.t]
        assert record.valid
    # LM calls per env step: 1 when fused; one per active composition step when chained
    for record in pred.trajectory:
        expected_calls = 1 if mode == "fused" else len(variant.steps_at(record.t == 0))
        assert len(record.calls) == expected_calls
        assert all(c.prompt_tokens > 0 and c.completion_tokens > 0 for c in record.calls)
    assert len(lm.requests) == sum(len(r.calls) for r in pred.trajectory)
