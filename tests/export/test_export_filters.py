"""Filters, dedupe of cached replays, demo turns, the card's counts, and what each call records."""

from __future__ import annotations

import json
import re
from pathlib import Path

import dspy
import pytest

import evu_programs as evu
from evu_programs.lm.meter import grammar_hash
from evu_programs.runs.store import RunStore, read_grammars
from evu_programs.testing.lightenv import LIGHT_SPEC
from evu_programs.testing.mock_server import MockServer
from evu_programs.testing.scripted import ScriptedLM, gold_responder

SECRET = "sk-evuexport0123456789abcdefSECRET"


@pytest.fixture(scope="module")
def light_runs(tmp_path_factory):
    """Through a caching mock provider on the light env: `a` solves 3 tasks, `b` is the same run
    again (every call a cache hit), `c` stops the same tasks after 2 steps (failures)."""
    root = tmp_path_factory.mktemp("light")
    tasks = [t for t in LIGHT_SPEC.tasks("seen") if t.name == "stash"][:3]  # 8-12 steps each
    common = dict(env=LIGHT_SPEC, tasks=tasks, cache_dir=root / "cache", constrain="actions")
    with MockServer() as server:
        lm = dspy.LM("openai/gemma3-270m", api_base=server.api_base, api_key=SECRET, temperature=0.0,
                     max_tokens=300)  # fmt: skip
        runs = {
            "a": evu.run("react+evu", out=root / "a", model=lm, **common),
            "b": evu.run("react+evu", out=root / "b", model=lm, **common),
            "c": evu.run("react+evu", out=root / "c", model=lm, max_steps=2, **common),
        }
    return runs


def _calls(result) -> list:
    return [c for r in result.records for s in r.trajectory for c in s.calls]


def _card_numbers(card: Path) -> dict[str, int]:
    text = card.read_text()
    top = {k: int(v) for k, v in re.findall(r"^- (samples|LM calls read|dropped): (\d+)$", text, re.M)}
    table = text.split("## Dropped LM calls", 1)[1].split("##", 1)[0]
    top["table"] = sum(int(n) for n in re.findall(r"^\| .+ \| (\d+) \|$", table, re.M))
    return top


def test_cached_replays_are_exported_once(light_runs, tmp_path):
    a, b = light_runs["a"], light_runs["b"]
    assert all(r.success for r in a.records) and all(c.cached for c in _calls(b))
    assert not any(c.cached for c in _calls(a))
    once = evu.export([a.out, b.out], "messages", out=tmp_path / "once.jsonl")
    assert once.samples == len(_calls(a)) and once.dropped == {"duplicate": len(_calls(b))}
    twice = evu.export([a.out, b.out], "messages", out=tmp_path / "twice" / "x.jsonl", dedupe=False)
    assert twice.samples == len(_calls(a)) + len(_calls(b)) and not twice.dropped
    for result in (once, twice):
        numbers = _card_numbers(result.card)
        lines = result.path.read_text().splitlines()
        assert numbers["samples"] == len(lines) == result.samples
        assert numbers["LM calls read"] == len(_calls(a)) + len(_calls(b))
        assert numbers["dropped"] == numbers["table"] == numbers["LM calls read"] - len(lines)


def test_only_success_and_min_score(light_runs, tmp_path):
    a, c = light_runs["a"], light_runs["c"]
    assert not any(r.success for r in c.records) and any(0 < r.score < 100 for r in c.records)
    kept = evu.export([c.out, a.out], "messages", out=tmp_path / "s.jsonl", only_success=True)
    assert kept.samples == len(_calls(a)) and kept.dropped == {"failed": len(_calls(c))}
    assert kept.selection.episodes_dropped == {"failed": len(c.records)}
    assert {s.episode_id for s in kept.selection.samples} == {r.episode_id for r in a.records}
    # without the filter, c's calls come first; a's first two steps then repeat them exactly
    everything = evu.export([c.out, a.out], "messages", out=tmp_path / "all.jsonl")
    assert everything.samples == len(_calls(a)) and everything.dropped == {"duplicate": len(_calls(c))}
    threshold = max(r.score for r in c.records)  # c's best episode is kept, nothing of a's is lost
    scored = evu.export([c.out, a.out], "messages", out=tmp_path / "m.jsonl", min_score=threshold)
    low = [r for r in c.records if r.score < threshold]
    assert scored.dropped.get("low_score", 0) == sum(len(s.calls) for r in low for s in r.trajectory)
    assert scored.samples + sum(scored.dropped.values()) == len(_calls(a)) + len(_calls(c))
    assert {s.episode_id for s in scored.selection.samples} >= {r.episode_id for r in a.records}
    strict = evu.export([c.out, a.out], "messages", out=tmp_path / "m100.jsonl", min_score=100)
    assert strict.samples == len(_calls(a)) and strict.dropped == {"low_score": len(_calls(c))}
    numbers = _card_numbers(scored.card)
    assert numbers["samples"] == scored.samples and numbers["table"] == numbers["dropped"]
    assert "- minimum score: " in scored.card.read_text()


def test_calls_record_model_settings_grammar_and_no_secret(light_runs, tmp_path):
    a = light_runs["a"]
    grammars = read_grammars(a.out)
    for call in _calls(a):
        assert call.model == "openai/gemma3-270m" and call.origin == "lm" and call.demo_messages == []
        assert call.lm_kwargs["temperature"] == 0.0 and call.lm_kwargs["max_tokens"] > 0
        assert call.lm_kwargs["extra_body"] == {"grammar": call.grammar}  # by hash, in place
        assert grammar_hash(grammars[call.grammar]) == call.grammar
        assert "root ::=" in grammars[call.grammar]
    # stored once per run: the grammar file has one line per distinct grammar
    lines = (a.out / "grammars.jsonl").read_text().splitlines()
    assert len(lines) == len({c.grammar for c in _calls(a)}) < len(_calls(a)) * 2
    out = evu.export([a.out], "verl", out=tmp_path / "v.parquet")
    for folder in (a.out, out.path.parent):
        for path in folder.iterdir():
            assert SECRET not in path.read_bytes().decode("utf-8", "replace"), path


def test_old_records_still_load():
    old = {"step": "decide", "messages": [{"role": "user", "content": "hi"}], "completion": "Action: look"}
    call = evu.LMCall.model_validate(old)
    assert call.model == "" and call.lm_kwargs == {} and call.grammar is None
    assert call.demo_messages == [] and call.origin == "lm"


def test_demo_turns_are_marked_and_left_out_unless_asked(tmp_path):
    task = LIGHT_SPEC.tasks("seen")[0]
    gold = LIGHT_SPEC.make_env().expert_actions(task)
    program = evu.build("react", env=LIGHT_SPEC)
    demo = {name: f"demo {name}" for name in program.decide.signature.fields}
    program.decide.demos = [dspy.Example(**demo), dspy.Example(**{**demo, "action": "look"})]
    from evu_programs.runs.episode import play_episode

    record = play_episode(program, task, ScriptedLM(gold_responder(gold)), "scripted/gold")
    program.close()
    assert record.success
    call = record.trajectory[0].calls[0]
    assert call.demo_messages == [1, 2, 3, 4]
    assert [m["role"] for m in call.messages] == ["system", "user", "assistant", "user", "assistant", "user"]
    assert call.messages[2]["content"].endswith("Action: demo action")
    assert call.messages[4]["content"].endswith("Action: look")
    (tmp_path / "run").mkdir()
    RunStore(tmp_path / "run").append(record)
    plain = evu.export(tmp_path / "run", "prompt-completion", out=tmp_path / "plain.jsonl")
    row = json.loads(plain.path.read_text().splitlines()[0])
    assert row["prompt"] == [call.messages[0], call.messages[-1]]
    full = evu.export(tmp_path / "run", "messages", out=tmp_path / "full" / "d.jsonl", with_demos=True)
    row = json.loads(full.path.read_text().splitlines()[0])
    assert row["messages"][:-1] == call.messages and row["messages"][-1]["content"] == call.completion
    assert "mask_history" in full.card.read_text()
