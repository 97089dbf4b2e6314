"""An env that dies mid-episode: a ScienceWorld JVM killed, a light env that raises. The death is
detected (no hang), the episode is replayed once on a fresh env, else recorded as an error, and
the other episodes go on."""

from __future__ import annotations

import os
import signal
import time

import evu_programs as evu
from evu_programs.envs.scienceworld.spec import ScienceWorldSpec
from evu_programs.runs.episode import env_fault
from evu_programs.testing.lightenv import LightEnv, LightSpec, make_tasks
from evu_programs.testing.scripted import ScriptedLM
from tests.reliability.helpers import duplicates, episode_lines


def _lm() -> ScriptedLM:
    return ScriptedLM(lambda messages: "Thought: look first\nAction: look around")


class _Dying(LightEnv):
    def __init__(self, dies_at: int | None):
        super().__init__()
        self.dies_at, self.steps = dies_at, 0

    def step(self, action):
        self.steps += 1
        if self.dies_at is not None and self.steps == self.dies_at:
            raise ConnectionResetError("simulator went away")
        return super().step(action)


class _DyingSpec(LightSpec):
    """The first `deaths` envs made die at their second step; later ones live."""

    def __init__(self, deaths: int):
        self.deaths, self.made = deaths, 0
        # its own name: the process-wide keeper hands idle envs to any spec of the same class and
        # name, and this spec's envs must be its own
        self.name = f"dying-{deaths}"

    @property
    def instructions_template(self) -> str:
        return "light/instructions.jinja"

    def make_env(self, **options):
        self.made += 1
        return _Dying(2 if self.made <= self.deaths else None)


def test_env_that_raises_is_replaced_and_the_episode_replayed(tmp_path):
    spec = _DyingSpec(deaths=1)
    result = evu.run("react", spec, out=tmp_path / "run", model=_lm(), tasks=make_tasks(4), max_steps=4)
    assert result.errors == 0 and spec.made == 2
    lines = episode_lines(tmp_path / "run")
    assert len(lines) == 4 and duplicates(lines) == 0 and all(r.steps == 4 for r in lines)


def test_env_that_keeps_dying_is_an_error_and_others_go_on(tmp_path):
    spec = _DyingSpec(deaths=2)  # the first episode's env and its replacement both die
    result = evu.run("react", spec, out=tmp_path / "run", model=_lm(), tasks=make_tasks(3), max_steps=4)
    errors = [r for r in result.records if r.error]
    assert len(errors) == 1 and "ConnectionResetError" in errors[0].error
    assert "after 1 env restart" in errors[0].error
    assert sum(not r.error for r in result.records) == 2


def test_lm_errors_are_not_replayed():
    import litellm

    assert not env_fault(litellm.exceptions.RateLimitError("slow down", "openai", "m"))
    assert env_fault(ConnectionResetError("gone"))


class _KillingSpec(ScienceWorldSpec):
    """Real ScienceWorld; the first env's JVM is SIGKILLed at its third step."""

    def __init__(self):
        super().__init__()
        self.made = 0

    def make_env(self, **options):
        env = super().make_env(**options)
        self.made += 1
        if self.made == 1:
            real_step, count = env.step, [0]

            def step(action):
                count[0] += 1
                if count[0] == 3:
                    os.kill(env.engine._gateway.java_process.pid, signal.SIGKILL)
                    time.sleep(0.2)
                return real_step(action)

            env.step = step
        return env


def test_scienceworld_jvm_killed_mid_episode(tmp_path):
    spec = _KillingSpec()
    tasks = [t for t in spec.tasks("unseen") if t.name == "find-plant"][:2]
    started = time.perf_counter()
    result = evu.run("react", spec, out=tmp_path / "run", model=_lm(), tasks=tasks, max_steps=5)
    assert time.perf_counter() - started < 120  # detected, not a hang
    assert result.errors == 0 and spec.made == 2  # the dead JVM replaced, the episode replayed
    lines = episode_lines(tmp_path / "run")
    assert len(lines) == 2 and duplicates(lines) == 0 and all(r.steps == 5 for r in lines)
