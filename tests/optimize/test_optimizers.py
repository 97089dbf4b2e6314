"""MIPROv2 and GEPA, tiny budgets, end to end on real ScienceWorld with the scripted optimiser LM:
each returns a program that runs and differs from its input, and the env's rules and action
grammar are in every agent prompt sent, whatever the optimiser did to the instructions."""

from __future__ import annotations

import dspy
import pytest

import evu_programs as evu
from evu_programs.prompting.adapter import FORMAT_HEADER
from evu_programs.testing.optimizing import PROPOSED_INSTRUCTION, optimizer_lm


def _state(program):
    return {n: (p.signature.instructions, len(p.demos)) for n, p in program.named_predictors()}


def _agent_prompts(lm):
    return [r[0]["content"] for r in lm.requests if FORMAT_HEADER in r[0]["content"]]


SETTINGS = {
    "mipro": (
        {"num_candidates": 2, "max_bootstrapped_demos": 1, "num_threads": 1},
        {"num_trials": 6, "minibatch": False},
    ),
    "gepa": (
        {
            "max_metric_calls": 6,
            "reflection_minibatch_size": 1,
            "use_merge": False,
            "component_selector": "all",
        },
        {},
    ),
}


@pytest.mark.parametrize("mode", ["fused", "chained"])
@pytest.mark.parametrize("optimizer", ["mipro", "gepa"])
def test_tiny_budget_run_keeps_the_env_grammar(optimizer, mode, sw_spec, gold_task):
    task, gold = gold_task
    # The LM plays the gold path only under the optimisers' proposed instruction, so the input
    # program fails and an optimised one can succeed.
    program = evu.build("react+evu", env=sw_spec, mode=mode)
    before = _state(program)
    grammar = [t.template for t in sw_spec.action_templates()]
    settings, compile_settings = SETTINGS[optimizer]
    lm = optimizer_lm(gold, needs=PROPOSED_INSTRUCTION)
    with dspy.context(lm=lm):
        compiled = evu.optimize(
            program,
            [task],
            optimizer=optimizer,
            budget=None,
            valset=[task],
            settings=settings,
            compile_settings=compile_settings,
        )
        pred = compiled(task=task)
    assert pred.success  # the returned program runs, with the instruction that makes it play
    assert _state(compiled) != before  # instructions or demos changed
    assert _state(program) == before  # and the input program did not
    prompts = _agent_prompts(lm)
    assert any(PROPOSED_INSTRUCTION in p for p in prompts)  # an optimiser's instruction was tried
    for prompt in prompts:
        assert prompt.startswith("You are an agent inside ScienceWorld")
        assert all(t in prompt for t in grammar if t != "reset task")


def test_simba_tiny_run_returns_a_playing_program(sw_spec, gold_task):
    task, gold = gold_task
    program = evu.build("react", env=sw_spec, max_steps=4)
    lm = optimizer_lm(gold)
    with dspy.context(lm=lm):
        compiled = evu.optimize(
            program,
            [task, task],
            optimizer="simba",
            settings={"bsize": 2, "num_candidates": 2, "max_steps": 1},
        )
        pred = compiled(task=task)
    assert pred.steps == 4 and all(r.valid for r in pred.trajectory)
    assert all(p.startswith("You are an agent inside ScienceWorld") for p in _agent_prompts(lm))
