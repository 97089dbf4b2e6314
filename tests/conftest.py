"""Shared fixtures: the paper's data files shipped in the package, one reusable ScienceWorld
engine, gold paths. Nothing here reads outside the repository."""

from __future__ import annotations

import json
import os
import tempfile

os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")
# a cache of this session's own (DSPy's calls, env transitions), shared with its subprocesses:
# no test passes on what an earlier session left in ~/.cache
os.environ.setdefault("EVU_CACHE_DIR", tempfile.mkdtemp(prefix="evu-test-cache-"))

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def paper_data():
    """Reads one of the paper's ScienceWorld data files shipped inside the package."""
    from evu_programs.envs.scienceworld.spec import paper_list

    return lambda name: json.loads(paper_list(name).read_text())


class _KeepOpen:
    """A TextEnv proxy whose close() is a no-op, so many programs reuse one JVM."""

    def __init__(self, env):
        self._env = env

    def __getattr__(self, name):
        return getattr(self._env, name)

    def close(self) -> None:
        pass


@pytest.fixture(scope="session")
def sw_engine():
    from evu_programs.envs.scienceworld.env import ScienceWorldTextEnv

    env = ScienceWorldTextEnv()
    yield env
    env.close()


@pytest.fixture(scope="session")
def sw_spec(sw_engine):
    """The real ScienceWorld spec, except that make_env() hands out the shared engine."""
    from evu_programs.envs.scienceworld.spec import ScienceWorldSpec

    class SharedEngineSpec(ScienceWorldSpec):
        def make_env(self, **options):
            return _KeepOpen(sw_engine)

    return SharedEngineSpec()


@pytest.fixture(scope="session")
def gold_task(sw_spec, sw_engine):
    """An unseen task whose gold path fits its step limit, and that path."""
    task = next(t for t in sw_spec.tasks("unseen") if t.name == "find-plant")
    actions = sw_engine.expert_actions(task)
    assert 0 < len(actions) <= task.max_steps
    return task, actions
