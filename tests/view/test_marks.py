"""What the viewer computes before any browser: highlights, divergence, the episode body encoding."""

from __future__ import annotations

import json

import pytest

import evu_programs as evu
from evu_programs.records import EpisodeRecord, LMCall, StepRecord
from evu_programs.view import (
    align_runs,
    decode_body,
    episode_body,
    first_divergence,
    is_contradiction,
    mark_steps,
)
from evu_programs.view.payload import common_prefix, embed_json

TASK = evu.Task(id="light/t/0", env="light", name="t")


def episode(actions: list[str], fields: list[dict[str, str]] | None = None, eid: str = "light/t/0", **kw):
    fields = fields or [{} for _ in actions]
    pairs = enumerate(zip(actions, fields, strict=True))
    steps = [StepRecord(t=i, action=a, fields=f, valid=True, score=10.0 * i) for i, (a, f) in pairs]
    task = TASK.model_copy(update={"id": eid})
    return EpisodeRecord(
        episode_id=eid, task=task, variant="react", mode="fused", trajectory=steps, steps=len(steps), **kw
    )


@pytest.mark.parametrize(
    "text, expected",
    [
        ("contradicted: the door was closed", True),
        ("Contradicted - the pot is empty", True),
        ("**Contradicted**, nothing moved", True),
        ("confirmed: I am in the kitchen", False),
        ("Confirmed, though the note contradicts the map", False),
        ("The observation contradicts the expectation", True),
        ("as expected", False),
        ("", False),
    ],
)
def test_contradiction_reading(text, expected):
    assert is_contradiction(text) is expected


def test_marks_belief_changes_and_score_deltas():
    fields = [
        {"verification": "confirmed", "belief_state": "in kitchen"},
        {"verification": "contradicted: still in kitchen", "belief_state": "In  Kitchen"},  # same, spacing
        {"verification": "contradicted: door shut", "belief_state": "in hallway"},
        {"verification": "confirmed", "belief_state": "in hallway"},
    ]
    marks = mark_steps(episode(["a", "b", "c", "d"], fields).trajectory)
    assert [m.contradiction for m in marks] == [False, True, True, False]
    assert [m.belief_changed for m in marks] == [True, False, True, False]
    assert [m.stale_belief for m in marks] == [False, True, False, False]
    assert [m.score_delta for m in marks] == [0.0, 10.0, 10.0, 10.0]
    plain = mark_steps(episode(["a", "b"]).trajectory)  # a variant without verification or belief
    assert all(m.contradiction is None and m.belief_changed is None for m in plain)


def test_first_divergence():
    a = episode(["go to hallway", "open door", "look"])
    assert first_divergence([a, episode(["Go to  hallway", "open door", "look"])]) is None
    assert first_divergence([a, episode(["go to hallway", "open box", "look"])]) == 1
    assert first_divergence([a, episode(["go to hallway"])]) == 1  # one ended, the other went on
    assert first_divergence([a]) is None


def test_align_runs_pairs_tasks_present_in_two_runs():
    one = [episode(["x", "y"], eid="light/a/0"), episode(["x"], eid="light/b/0")]
    two = [episode(["x", "z", "w"], eid="light/a/0"), episode(["q"], eid="light/c/0")]
    (only,) = align_runs([one, two])
    assert (
        only.task_id == "light/a/0" and only.episodes == [0, 0] and only.divergence == 1 and only.length == 3
    )


def _call(system: str, user: str, step: str = "decide") -> LMCall:
    messages = [{"role": "system", "content": system}, {"role": "user", "content": user}]
    return LMCall(step=step, messages=messages, completion="Action: look")


def test_body_round_trips_messages_and_shares_prefixes():
    system = "rules of the game 🌱 " * 40  # characters outside the BMP: JavaScript counts them as two units
    users = [
        "Goal: grow 🌱\nHistory:\n" + "".join(f"{i}. step ✓ {i} 🍎\n" for i in range(n)) for n in range(12)
    ]
    steps = [
        StepRecord(
            t=i, action="look", valid=True, calls=[_call(system, u), _call(system[:50] + "x", u, "verify")]
        )
        for i, u in enumerate(users)
    ]
    record = EpisodeRecord(episode_id="e", task=TASK, variant="react", mode="chained", trajectory=steps)
    body = episode_body(record)
    encoded = json.dumps(body)
    later = body["steps"][5]["calls"][0]["messages"]
    assert later[0]["content"] == [
        len(system.encode("utf-16-le")) // 2,
        "",
    ]  # the whole system message shared
    assert later[1]["content"][1] == "4. step ✓ 4 🍎\n"  # the history up to the previous prompt is shared
    assert body["steps"][0]["calls"][1]["messages"][0]["content"] == system[:50] + "x"  # per predictor
    decoded = decode_body(json.loads(encoded))
    for step, original in zip(decoded["steps"], steps, strict=True):
        for call, real in zip(step["calls"], original.calls, strict=True):
            assert [m["content"] for m in call["messages"]] == [m["content"] for m in real.messages]
    plain = sum(len(m["content"]) for s in steps for c in s.calls for m in c.messages)
    stored = [m["content"] for s in body["steps"] for c in s["calls"] for m in c["messages"]]
    assert sum(len(c if isinstance(c, str) else c[1]) for c in stored) < plain / 5


def test_embedded_json_cannot_close_its_script_block():
    value = {"x": "</script><script>alert(1)</script> & <!-- \\<", "y": ["\u2028"]}
    text = embed_json(value)
    assert "<" not in text and ">" not in text and "&" not in text
    assert json.loads(text) == value


def test_common_prefix():
    assert (
        common_prefix("abcdef", "abcxyz") == 3
        and common_prefix("", "a") == 0
        and common_prefix("ab", "ab") == 2
    )
