"""ScienceWorld's failing expert: refused mistakes inserted into the gold path, each followed by
the gold path again, seeded; the episode still succeeds, and the env annotator says
"contradicted" where a mistake was refused."""

from __future__ import annotations

import pytest

import evu_programs as evu
from evu_programs.envs.scienceworld.expert import expert_settings
from evu_programs.errors import EvuError


def _tasks(names: tuple[str, ...]):
    found = {}
    for task in evu.tasks("scienceworld", split="train"):
        found.setdefault(task.name, task)
    return [found[n] for n in names]


def test_mistakes_are_refused_and_the_gold_path_recovers(sw_engine, monkeypatch):
    (task,) = _tasks(("melt",))
    env = sw_engine  # the session's engine, its expert set for each path below

    def path(rate: float, seed: int) -> list[str]:
        monkeypatch.setattr(
            env, "expert", expert_settings({"expert_failure_rate": rate, "expert_seed": seed})
        )
        return env.expert_actions(task)

    gold, failing, again, other = path(0.0, 0), path(0.5, 1), path(0.5, 1), path(0.5, 2)
    assert failing == again and failing != other  # seeded
    extra = [a for a in failing if a not in gold]
    kept = [a for a in failing if a in gold]
    assert extra and kept == gold[: len(kept)]  # gold in order (to the success), plus mistakes
    assert not any(a.startswith("focus on") for a in extra)
    env.reset(task)
    results = [env.step(a) for a in failing]
    assert [r.valid for r, a in zip(results, failing, strict=True) if a in extra] == [False] * len(extra)
    assert results[-1].success


def test_the_env_annotator_fails_by_default_and_says_contradicted(tmp_path):
    tasks = _tasks(("find-plant",))
    result = evu.annotate(
        "react+evu", "scienceworld", "train", tasks=tasks, annotator="env", out=tmp_path / "r"
    )
    (record,) = result.kept
    refused = [i for i, s in enumerate(record.trajectory) if not s.valid]
    assert refused and record.success
    after = [
        record.trajectory[i + 1].fields["verification"] for i in refused if i + 1 < len(record.trajectory)
    ]
    assert after and all(v.startswith("contradicted") for v in after)
    assert 0 < result.measures["contradicted_share"] < 0.5


def test_bad_settings_are_one_line():
    with pytest.raises(EvuError, match="expert_failure_rate"):
        expert_settings({"expert_failure_rate": 0.9})
    with pytest.raises(EvuError, match="unknown scienceworld env option"):
        evu.get_spec("scienceworld").manifest_facts(expert="search")
