"""Fixtures for the training loop: a real ScienceWorld gold run, its SFT file, a tiny base model."""

from __future__ import annotations

import os

import pytest

from tests.train.sft_rows import calls_of

os.environ.setdefault("HF_HUB_OFFLINE", "1")

pytest.importorskip("trl", reason="the train extra is not installed")  # CI installs it (.[all])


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
