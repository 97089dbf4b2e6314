"""The SFT comparison's controls: `react+filler` (a neutral field as long as EVU's) and
`<variant>@<context>` (the same steps, seeing another context)."""

from __future__ import annotations

import pytest

import evu_programs as evu
from evu_programs.errors import UnknownNameError
from evu_programs.export.grounded.filler import SENTENCES, evu_length, filler_text
from evu_programs.program.variants import get_variant, variant_info
from evu_programs.testing.lightenv import LIGHT_SPEC
from evu_programs.testing.mock_server import reply_for
from evu_programs.testing.scripted import ScriptedLM


def test_a_context_setting_keeps_the_steps_and_changes_the_context():
    evu_own, evu_turns = get_variant("react+evu"), get_variant("react+evu@interleaved")
    assert evu_turns.fields == evu_own.fields and evu_own.keeps_belief and not evu_turns.keeps_belief
    react_belief = get_variant("react@belief")
    assert react_belief.fields == ("thought", "action") and react_belief.keeps_belief
    assert variant_info("react+evu@interleaved").label == "ReAct+EVU @interleaved"
    with pytest.raises(UnknownNameError, match="variant context"):
        get_variant("react+evu@sideways")


def test_the_prompts_show_the_chosen_context(tmp_path):
    seen = {}
    for name in ("react@belief", "react+evu@interleaved"):
        lm = ScriptedLM(reply_for)
        evu.run(name, env=LIGHT_SPEC, split="seen", limit=1, out=tmp_path / name, model=lm)
        seen[name] = lm.history[-1]["messages"][-1]["content"]
    belief, turns = seen["react@belief"], seen["react+evu@interleaved"]
    assert (
        "Previous Belief: none yet" in belief and "\n1. go to cellar\n" in belief and "Thought:" not in belief
    )
    assert "Step 1\nThought:" in turns and "Previous Belief" not in turns


def test_the_filler_says_nothing_and_matches_evus_length(tmp_path):
    text = filler_text("task-1", 120)
    assert 90 <= len(text) <= 120 and filler_text("task-1", 120) == text
    words = {w for s in SENTENCES for w in s.lower().rstrip(".").split()}
    assert set(text.lower().replace(".", "").split()) <= words  # only the neutral sentences' words
    tasks = LIGHT_SPEC.tasks("seen")[:3]
    common = dict(env=LIGHT_SPEC, tasks=tasks, annotator="env")
    filler = evu.annotate("react+filler", out=tmp_path / "filler", **common)
    evu_run = evu.annotate("react+evu", out=tmp_path / "evu", **common)
    for f, e in zip(filler.kept, evu_run.kept, strict=True):
        padded = [len(s.fields["filler"]) + len("Filler: \n") for s in f.trajectory]
        added = [evu_length(s.fields) for s in e.trajectory]
        assert abs(sum(padded) / sum(added) - 1) <= 0.10
        assert [s.fields["thought"] for s in f.trajectory] == [s.fields["thought"] for s in e.trajectory]
