"""Stage contexts rebuilt from the exact messages of recorded runs (fused and chained)."""

from __future__ import annotations

from evu_programs.probing.stages import stage_contexts, stage_names
from evu_programs.program.variants import get_variant
from evu_programs.runs.store import read_episodes


def _steps(run_dir):
    (record,) = read_episodes(run_dir / "episodes.jsonl")
    return record.trajectory


def test_the_paper_run_has_the_scripted_neglect_steps(scripted_runs):
    steps = _steps(scripted_runs[("react", "fused")])
    assert [(s.action, s.valid) for s in steps] == [
        ("pick up bowl", True),
        ("pick up bowl", True),
        ("go to narnia", False),
        ("go to narnia", False),
        ("go to hallway", True),
    ]


def test_base_policy_stages(scripted_runs):
    steps = _steps(scripted_runs[("react", "fused")])
    before, now = steps[2], steps[3]
    stages = stage_contexts(get_variant("react"), "fused", before, now)
    assert (
        [s.stage for s in stages]
        == stage_names(get_variant("react"))
        == ["current", "estimated", "subsequent"]
    )
    current, estimated, subsequent = stages
    assert current.messages == before.calls[0].messages  # the context up to o_{t-1}
    assert estimated.messages[:-1] == before.calls[0].messages
    assert estimated.messages[-1]["role"] == "assistant"
    assert estimated.messages[-1]["content"].endswith("Action: go to narnia")  # plus a_{t-1}
    assert subsequent.messages == now.calls[0].messages  # plus o_t
    assert before.observation in subsequent.messages[-1]["content"]
    assert before.observation not in current.messages[-1]["content"]


def test_evu_stages_fused(scripted_runs):
    steps = _steps(scripted_runs[("react+evu", "fused")])
    before, now = steps[2], steps[3]
    stages = stage_contexts(get_variant("react+evu"), "fused", before, now)
    assert [s.stage for s in stages] == ["current", "estimated", "verified", "updated"]
    prompt = now.calls[0].messages
    assert all(s.messages[: len(prompt)] == prompt for s in stages)  # B_{t-1}, a_{t-1}, o_t
    assert before.observation in prompt[-1]["content"]
    replies = [s.messages[-1]["content"] for s in stages[1:]]
    assert replies[0].startswith("Expectation: ") and "Verification" not in replies[0]
    assert "Verification: " in replies[1] and "Belief State" not in replies[1]
    assert replies[2].endswith(f"Belief State: {now.fields['belief_state']}") and "Thought" not in replies[2]


def test_evu_stages_chained_use_each_calls_prompt(scripted_runs):
    steps = _steps(scripted_runs[("react+evu", "chained")])
    before, now = steps[2], steps[3]
    stages = stage_contexts(get_variant("react+evu"), "chained", before, now)
    calls = {c.step: c.messages for c in now.calls}
    assert [s.stage for s in stages] == ["current", "estimated", "verified", "updated"]
    assert stages[1].messages[:-1] == calls["estimate"]
    assert stages[2].messages[:-1] == calls["verify"] and stages[3].messages[:-1] == calls["update"]
    assert stages[2].messages[-1]["content"].startswith("Verification: ")  # that call's own reply only
    # the strict estimate does not see o_t; verification does
    assert before.observation not in calls["estimate"][-1]["content"]
    assert before.observation in calls["verify"][-1]["content"]
