"""Optimised programs keep working: copies own their envs, saved state carries its composition.

Real ScienceWorld and the gold-path scripted LM; programs built on `TrackedSpec` start real
engines of their own (so closing one really closes a JVM)."""

from __future__ import annotations

import gc
import logging

import dspy
import pytest

import evu_programs as evu
from evu_programs.envs.scienceworld.spec import ScienceWorldSpec
from evu_programs.program import envcache
from evu_programs.testing.optimizing import optimizer_lm


@pytest.fixture(autouse=True)
def live_envs():
    """These tests are about which program leases which engine: every step is played live (an
    earlier run in this process may have turned the env transition cache on)."""
    envcache.configure(None)


class TrackedEnv:
    """A real ScienceWorld env that remembers whether it was closed."""

    def __init__(self, env):
        self._env, self.closed = env, False

    def __getattr__(self, name):
        return getattr(self._env, name)

    def close(self) -> None:
        self.closed = True
        self._env.close()


class TrackedSpec(ScienceWorldSpec):
    """ScienceWorld, except that every env it starts is tracked (module level: programs pickle)."""

    made: list[TrackedEnv] = []

    def make_env(self, **options):
        env = TrackedEnv(super().make_env(**options))
        TrackedSpec.made.append(env)
        return env


@pytest.mark.parametrize("mode", ["fused", "chained"])
def test_bootstrapped_program_outlives_its_original(mode, gold_task, sw_spec, tmp_path, caplog):
    task, gold = gold_task
    original = evu.build("react+evu", env=TrackedSpec(), mode=mode)
    with dspy.context(lm=optimizer_lm(gold)):
        assert original(task=task).success  # the original now holds an engine of its own
        compiled = evu.optimize(original, [task], optimizer="bootstrap")
    names = [n for n, _ in original.named_predictors()]
    demos = {n: len(p.demos) for n, p in compiled.named_predictors()}
    assert set(demos) == set(names) and all(demos.values()), demos
    assert not any(p.demos for _, p in original.named_predictors())  # the input is left alone
    assert original._envs.size >= 1 and len(TrackedSpec.made) >= 1  # the original leased an engine
    assert compiled._envs is not original._envs and compiled._envs.size == 0  # the copy leased none

    del original
    gc.collect()
    with dspy.context(lm=optimizer_lm(gold)):
        pred = compiled(task=task)
    assert pred.success and pred.score == 100  # the compiled copy plays on after its original is gone
    assert compiled._envs.size == 1 and not any(e.closed for e in TrackedSpec.made[-1:])

    copy = compiled.deepcopy()
    with dspy.context(lm=optimizer_lm(gold)):
        assert copy(task=task).success
    copy.close()
    with dspy.context(lm=optimizer_lm(gold)):
        assert compiled(task=task).success  # closing a copy leaves the original's envs alone

    # the whole program, pickled, loads with its demos and plays; no copy or load warnings
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        compiled.save(tmp_path / "whole", save_program=True)
        loaded = dspy.load(str(tmp_path / "whole"), allow_pickle=True)
        compiled.deepcopy().load_state(compiled.dump_state())
    assert not [r for r in caplog.records if "deep copy" in r.getMessage()]
    assert {n: len(p.demos) for n, p in loaded.named_predictors()} == demos
    with dspy.context(lm=optimizer_lm(gold)):
        assert loaded(task=task).success
    for program in (compiled, loaded):
        program.close()

    # the JSON state, loaded into a fresh build, renders the demos into its prompts
    compiled.save(tmp_path / "program.json")
    fresh = evu.build("react+evu", env=sw_spec, mode=mode, max_steps=1)
    fresh.load(tmp_path / "program.json")
    lm = optimizer_lm(gold)
    with dspy.context(lm=lm):
        fresh(task=task)
    last_call = lm.requests[-1]
    demo_replies = [m["content"] for m in last_call[1:-1] if m["role"] == "assistant"]
    assert demo_replies and any("Action: " in r for r in demo_replies)
    assert last_call[0]["content"].startswith("You are an agent inside ScienceWorld")

    with pytest.raises(evu.EvuError, match="another composition: variant 'react\\+evu'"):
        evu.build("react+dbi", env=sw_spec, mode=mode).load(tmp_path / "program.json")
    other = "chained" if mode == "fused" else "fused"
    with pytest.raises(evu.EvuError, match=f"mode '{mode}' \\(this program: '{other}'\\)"):
        evu.build("react+evu", env=sw_spec, mode=other).load(tmp_path / "program.json")
