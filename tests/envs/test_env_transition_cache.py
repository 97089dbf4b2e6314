"""Env transitions replayed from the cache dir (`evu_programs.program.envcache`): the same
records as a live env, on real ScienceWorld, with no engine start when every step is stored, and
a live env brought up to the stored prefix at the first step that is not."""

from __future__ import annotations

import logging

import evu_programs as evu
from evu_programs.envs.base import EpisodeStart, StepResult
from evu_programs.envs.scienceworld import engines
from evu_programs.program import envcache
from evu_programs.testing.lightenv import LightEnv, make_tasks
from evu_programs.testing.scripted import ScriptedLM, gold_responder


def _view(records):
    return [
        (r.episode_id, r.success, r.score, r.steps,
         [(s.action, s.valid, s.observation, s.reward, s.score, s.done) for s in r.trajectory])
        for r in records
    ]  # fmt: skip


def _gold(tasks):
    from evu_programs.envs.scienceworld.env import ScienceWorldTextEnv

    env = ScienceWorldTextEnv()
    try:
        return [env.expert_actions(t) for t in tasks]
    finally:
        env.close()


def test_replayed_scienceworld_episodes_equal_live_ones(tmp_path):
    tasks = [t for t in evu.tasks("scienceworld", split="unseen") if t.name == "find-plant"][:2]
    paths = _gold(tasks)
    actions = [a for path in paths for a in path]

    def play(out, env_cache, script=actions, chosen=tasks, **kw):
        return evu.run("react", env="scienceworld", tasks=chosen, workers=1, out=tmp_path / out,
                       model=ScriptedLM(gold_responder(script)), cache_dir=tmp_path / "cache",
                       env_cache=env_cache, **kw)  # fmt: skip

    live = play("live", False)
    assert [r.success for r in live.records] == [True, True]
    first = play("first", True)  # stores every transition
    before, starts = envcache.stats(), engines.stats()["engines"]
    again = play("again", True)  # answered by the cache
    after = envcache.stats()
    assert _view(live.records) == _view(first.records) == _view(again.records)
    assert after["misses"] == before["misses"]
    assert after["hits"] - before["hits"] == sum(r.steps for r in again.records) + len(tasks)
    assert engines.stats()["engines"] == starts  # no engine was started for the replayed run

    # the first gold steps, then a step no run has taken: the env replays the prefix, then plays live
    k = 3
    script = paths[0][:k] + ["look around", "look at plant"]
    diverged_live = play("diverged-live", False, script, tasks[:1], max_steps=k + 2)
    before = envcache.stats()
    diverged = play("diverged", True, script, tasks[:1], max_steps=k + 2)
    after = envcache.stats()
    assert _view(diverged.records) == _view(diverged_live.records)
    assert after["replayed"] - before["replayed"] == k
    assert after["hits"] - before["hits"] == 1 + k  # the reset and the stored prefix


class _Drifting(LightEnv):
    """A light env whose every instance says something else: not deterministic."""

    made = 0

    def __init__(self):
        super().__init__()
        type(self).made += 1
        self.tag = type(self).made

    def step(self, action):
        result = super().step(action)
        return result.model_copy(update={"observation": f"{result.observation} #{self.tag}"})


def test_an_env_that_contradicts_the_cache_turns_its_reads_off(tmp_path, caplog):
    envcache.configure(tmp_path / "envs")
    cache = envcache.active()
    task = make_tasks(1)[0]
    try:
        one = envcache.CachedEnv("drifting", _Drifting, cache)
        assert isinstance(one.reset(task), EpisodeStart)
        assert isinstance(one.step("look around"), StepResult)  # stored
        two = envcache.CachedEnv("drifting", _Drifting, cache)
        two.reset(task)  # from the cache
        two.valid_actions()  # needs the real env: live from here on
        before = envcache.stats()["mismatches"]
        with caplog.at_level(logging.WARNING, logger=envcache.__name__):
            seen = two.step("look around")
        assert seen.observation.endswith("#2")  # what the live env said, not the stored "#1"
        assert envcache.stats()["mismatches"] == before + 1
        assert "cache reads are off" in caplog.text
        three = envcache.CachedEnv("drifting", _Drifting, cache)
        made = _Drifting.made
        three.reset(task)
        assert _Drifting.made == made + 1  # reads are off: the reset went to a real env
    finally:
        envcache._state["reads"] = True
        envcache.configure(None)
