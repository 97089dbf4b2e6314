"""The run's backend is an `Executor` looked up by name: a backend of one's own plays through the
same four steps, in the order that lets slow starts overlap (tasks, then the LM's background
start, then the backend's start, then the program), and the runner writes what it plays."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator

import pytest

import evu_programs as evu
from evu_programs.envs.registry import get_spec
from evu_programs.errors import EvuError, UnknownNameError
from evu_programs.lm import configure
from evu_programs.records import EpisodeRecord
from evu_programs.runs.config import RunConfig
from evu_programs.runs.dispatch import dispatch_order
from evu_programs.runs.executors import (
    Executor,
    Job,
    ThreadExecutor,
    executor_names,
    get_executor,
    register_executor,
)
from evu_programs.runs.store import open_run
from evu_programs.testing.lightenv import LIGHT_SPEC, LightSpec
from evu_programs.testing.mock_server import reply_for
from evu_programs.testing.scripted import ScriptedLM

EVENTS: list[str] = []


class InThisThread:
    """A backend of one's own: every episode in the calling thread, one after the other."""

    def check(self, cfg: RunConfig) -> None:
        EVENTS.append("check")
        if cfg.workers > 4:
            raise EvuError("in-this-thread takes at most 4 workers")

    def start_early(self, cfg: RunConfig) -> None:
        EVENTS.append("start_early")

    def start(self, spec, cfg, todo, phases) -> dict:
        EVENTS.append(f"start {len(todo)}")
        return {"nodes": 1, "cpus": 1}

    def play(self, job: Job, todo, on_step) -> Iterator[EpisodeRecord]:
        from evu_programs.runs.episode import play_episode

        EVENTS.append("play")
        for task in todo:
            yield play_episode(job.program, task, job.lm, job.cfg.model, on_step)


@pytest.fixture(autouse=True)
def _registered():
    register_executor("in-this-thread", InThisThread, replace=True)
    EVENTS.clear()
    yield


def test_the_registry_knows_the_backends_and_refuses_an_unknown_one():
    assert {"threads", "ray", "in-this-thread"} <= set(executor_names())
    assert isinstance(get_executor("threads"), ThreadExecutor)
    assert isinstance(get_executor("in-this-thread"), Executor)  # the protocol, checked at run time
    with pytest.raises(UnknownNameError, match="unknown backend 'carrier-pigeon'; valid: .*threads"):
        get_executor("carrier-pigeon")
    with pytest.raises(UnknownNameError, match="unknown backend 'carrier-pigeon'"):
        RunConfig(backend="carrier-pigeon")


def test_a_backend_of_ones_own_plays_the_run_the_runner_writes(tmp_path):
    lm = ScriptedLM(reply_for)
    mine = evu.run("react", env=LIGHT_SPEC, split="seen", limit=3, out=tmp_path / "mine", model=lm,
                   backend="in-this-thread")  # fmt: skip
    threads = evu.run("react", env=LIGHT_SPEC, split="seen", limit=3, out=tmp_path / "threads", model=lm)
    assert EVENTS == ["check", "start 3", "play"]
    assert mine.manifest.backend == "in-this-thread" and mine.manifest.cluster == {"nodes": 1, "cpus": 1}
    assert threads.manifest.cluster == {}
    played = [[(s.action, s.observation) for s in r.trajectory] for r in mine.records]
    assert played == [[(s.action, s.observation) for s in r.trajectory] for r in threads.records]
    assert [r.episode_id for r in mine.records] == [r.episode_id for r in threads.records]
    assert open_run(tmp_path / "mine").records() and len(open_run(tmp_path / "mine").records()) == 3
    with pytest.raises(EvuError, match="at most 4 workers"):
        evu.run("react", env=LIGHT_SPEC, split="seen", limit=3, out=tmp_path / "refused", model=lm,
                backend="in-this-thread", workers=5)  # fmt: skip
    assert not (tmp_path / "refused").exists()


class _SlowTasks(LightSpec):
    name = "light-slow-tasks"

    @property
    def instructions_template(self) -> str:
        return "light/instructions.jinja"

    def tasks(self, split, split_file=None):
        EVENTS.append("tasks loading")
        time.sleep(0.2)
        EVENTS.append("tasks loaded")
        return super().tasks(split, split_file)


def test_the_embedded_model_starts_after_the_tasks_and_overlaps_the_backend_start(tmp_path, monkeypatch):
    """The weights load in the background from the moment the tasks are in; the backend starts
    (JVMs, actors) while they load; the program is built once they are loaded."""
    loaded = threading.Event()

    def slow_make_lm(model: str, **_: object) -> ScriptedLM:
        EVENTS.append("weights loading")
        time.sleep(0.8)
        EVENTS.append("weights loaded")
        loaded.set()
        return ScriptedLM(reply_for)

    monkeypatch.setattr(configure, "make_lm", slow_make_lm)

    class Watching(InThisThread):
        def start(self, spec, cfg, todo, phases) -> dict:
            EVENTS.append("backend start while weights load" if not loaded.is_set() else "backend start late")
            return {}

    register_executor("watching", Watching, replace=True)
    phases: list[str] = []
    result = evu.run("react", env=_SlowTasks(), split="seen", limit=1, out=tmp_path / "run",
                     model="local:gemma3-270m", constrain="none", backend="watching",
                     on_phase=phases.append)  # fmt: skip
    assert result.errors == 0
    assert EVENTS.index("tasks loaded") < EVENTS.index("weights loading")
    assert "backend start while weights load" in EVENTS
    assert EVENTS.index("weights loaded") < EVENTS.index("play")
    assert any("starting the embedded model local:gemma3-270m" in p for p in phases), phases


def test_the_early_start_of_evu_run_is_the_backends_and_leaves_bad_input_to_the_runner(monkeypatch, tmp_path):
    from evu_programs.program import envpool
    from evu_programs.runs.phases import start_envs_early

    started: list[tuple[str, int, tuple]] = []
    monkeypatch.setattr(
        envpool, "prestart_envs", lambda spec, n, tasks=(), **o: started.append((spec.name, n, tuple(tasks)))
    )
    start_envs_early(RunConfig(backend="in-this-thread"))
    assert EVENTS == ["start_early"] and started == []
    first = tuple(dispatch_order(get_spec("scienceworld"), evu.tasks("scienceworld", "unseen")[:3], 4))
    start_envs_early(RunConfig(env="scienceworld", workers=4, limit=3, split="unseen"))
    # no more envs than episodes, each given the task it will play first (the runner's own order)
    assert started == [("scienceworld", 3, first)]
    split_file = tmp_path / "split.json"
    split_file.write_text(json.dumps([[t.name, t.variation] for t in (first[1], first[0])]))
    start_envs_early(RunConfig(env="scienceworld", workers=1, split_file=str(split_file)))
    assert started[-1] == ("scienceworld", 1, (first[1],))  # one worker: one env, the file's first task
    started.clear()
    start_envs_early(RunConfig(env="scienceworld", workers=2, split_file=str(tmp_path / "missing.json")))
    assert started == [("scienceworld", 2, ())]  # a split file the runner will refuse: envs without tasks
    start_envs_early(RunConfig(env="virtualhome", workers=4, env_options={"no_such_option": "1"}))
    start_envs_early(
        RunConfig(env="scienceworld", workers=4, backend="ray")
    )  # Ray's envs start in its actors
    assert started == [("scienceworld", 2, ())]


def test_scienceworld_lists_tasks_early_only_when_no_jvm_is_needed(monkeypatch, tmp_path):
    from evu_programs.envs.scienceworld import spec as sw

    monkeypatch.setenv("EVU_CATALOGUE_DIR", str(tmp_path / "cold"))
    cold = sw.ScienceWorldSpec()  # a catalogue of its own, empty in memory and on disk
    monkeypatch.setattr(sw._Catalogue, "_get", lambda self: pytest.fail("a JVM was started to list tasks"))
    assert cold.known_tasks("unseen") is None  # the run's own load lists them, with its phase line
    assert cold.known_tasks("no-such-split") is None
    assert cold.known_tasks("unseen", tmp_path / "missing.json") is None
    split_file = tmp_path / "split.json"
    split_file.write_text(json.dumps([[sw.KEPT_SUBTASKS[0], 3]]))
    assert [(t.name, t.variation) for t in cold.known_tasks("unseen", split_file) or []] == [
        (sw.KEPT_SUBTASKS[0], 3)
    ]
    monkeypatch.undo()
    warm = get_spec("scienceworld")
    assert warm.known_tasks("unseen") == evu.tasks("scienceworld", "unseen")  # a warm catalogue: as listed
