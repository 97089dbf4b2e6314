"""Run directories the export tests read: real ScienceWorld episodes played on gold paths by the
scripted LM, and light-env runs through a caching mock provider."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

SHORT_GOLD = ("lifespan-longest-lived", "find-non-living-thing")  # gold paths of 4 and 7 steps


def stored_calls(run: Path) -> list[dict]:
    """Every LM call of a run directory, read straight from its episodes.jsonl."""
    lines = (run / "episodes.jsonl").read_text(encoding="utf-8").splitlines()
    return [c for line in lines for s in json.loads(line)["trajectory"] for c in s["calls"]]


@pytest.fixture(scope="session")
def read_calls():
    """`stored_calls` as a fixture (test folders here are not packages)."""
    return stored_calls


@pytest.fixture(scope="session")
def sw_gold_tasks(sw_spec, sw_engine):
    """Two unseen ScienceWorld tasks with short gold paths, and those paths."""
    tasks = [next(t for t in sw_spec.tasks("unseen") if t.name == name) for name in SHORT_GOLD]
    return [(t, sw_engine.expert_actions(t)) for t in tasks]


def _play(sw_spec, tasks_and_gold, out: Path, variant: str, mode: str, cache: Path) -> Path:
    import evu_programs as evu
    from evu_programs.testing.scripted import ScriptedLM, gold_responder

    tasks = [t for t, _ in tasks_and_gold]
    actions = [a for _, gold in tasks_and_gold for a in gold]  # episodes play one after another
    evu.run(
        variant,
        env=sw_spec,
        tasks=tasks,
        out=out,
        mode=mode,
        model=ScriptedLM(gold_responder(actions)),
        cache_dir=cache,
    )
    return out


@pytest.fixture(scope="session")
def sw_run(sw_spec, sw_gold_tasks, tmp_path_factory) -> Path:
    """react+evu, fused: two successful ScienceWorld episodes."""
    root = tmp_path_factory.mktemp("sw_fused")
    return _play(sw_spec, sw_gold_tasks, root / "run", "react+evu", "fused", root / "cache")


@pytest.fixture(scope="session")
def sw_chained_run(sw_spec, sw_gold_tasks, tmp_path_factory) -> Path:
    """plan-and-act+evu, chained: one call per composition step."""
    root = tmp_path_factory.mktemp("sw_chained")
    return _play(sw_spec, sw_gold_tasks[:1], root / "run", "plan-and-act+evu", "chained", root / "cache")
