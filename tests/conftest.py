"""Shared fixtures: the `shared/` data folder, one reusable ScienceWorld engine, gold paths."""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

import pytest  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
if str(ROOT) not in sys.path:  # benchmarks/ helpers (mock server, light env) are imported by tests
    sys.path.insert(0, str(ROOT))


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    data = SHARED / "data" / "scienceworld"
    assert data.is_dir(), f"the shared data folder is missing: {data}"
    return SHARED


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
