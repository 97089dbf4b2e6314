"""Fixtures for the training loop: a real ScienceWorld gold run, its SFT file, a tiny base model."""

from __future__ import annotations

import json
import os

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")

pytest.importorskip("trl", reason="the train extra is not installed")  # CI installs it (.[all])


def calls_of(run_dir):
    """Every LMCall of a run directory, in order."""
    from evu_programs.records import EpisodeRecord

    lines = (run_dir / "episodes.jsonl").read_text().splitlines()
    records = [EpisodeRecord.model_validate_json(line) for line in lines if line.strip()]
    return [call for r in records for step in r.trajectory for call in step.calls]


def write_sft(run_dir, path, fmt):
    """TRL conversational JSONL from a run's calls: the exact messages sent, the raw completion."""
    with path.open("w") as handle:
        for call in calls_of(run_dir):
            target = [{"role": "assistant", "content": call.completion}]
            row = (
                {"messages": [*call.messages, *target]}
                if fmt == "messages"
                else {"prompt": call.messages, "completion": target}
            )
            handle.write(json.dumps(row) + "\n")
    return path


@pytest.fixture(scope="module")
def gold_run(tmp_path_factory, sw_spec, gold_task):
    """A real ScienceWorld episode (find-plant, unseen) played by the scripted gold LM."""
    import evu_programs as evu
    from evu_programs.testing.scripted import ScriptedLM, gold_responder

    task, actions = gold_task
    out = tmp_path_factory.mktemp("gold") / "run"
    result = evu.run(
        "react+evu",
        env=sw_spec,
        tasks=[task],
        out=out,
        model=ScriptedLM(gold_responder(actions)),
        cache_dir=tmp_path_factory.mktemp("cache"),
    )
    assert result.records[0].success, "the gold path must succeed"
    return out


@pytest.fixture(scope="module")
def tiny_base(tmp_path_factory, gold_run):
    from tiny_lm import build_tiny_base

    texts = [m["content"] for call in calls_of(gold_run) for m in call.messages] + [
        call.completion for call in calls_of(gold_run)
    ]
    return build_tiny_base(texts, tmp_path_factory.mktemp("tiny") / "base")
