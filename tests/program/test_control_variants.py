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


def test_the_filler_can_match_evus_length_in_a_models_tokens(tmp_path):
    """`filler_tokenizer`: the filler is sized in the trained model's tokens (the unit the loss
    counts), not characters; a measure other than `len` sizes `filler_text` in its own unit, and
    `len` keeps the character sizing as it was."""
    from evu_programs.errors import EvuError
    from evu_programs.export.annotate_config import annotate_config
    from evu_programs.export.grounded.filler import TokenCount
    from tests.helpers import build_tiny_base

    def words(text: str) -> int:
        return len(text.split())

    assert words(filler_text("task-1", 7, words)) == 7
    assert filler_text("task-1", 120, len) == filler_text("task-1", 120)

    tasks = LIGHT_SPEC.tasks("seen")[:3]
    common = dict(env=LIGHT_SPEC, tasks=tasks, annotator="env")
    evu_run = evu.annotate("react+evu", out=tmp_path / "evu", **common)
    # a tokenizer that knows EVU's words and not the filler's: characters would mismatch badly
    texts = [str(v) for r in evu_run.kept for s in r.trajectory for v in s.fields.values()]
    base = build_tiny_base(texts * 20, tmp_path / "base", vocab_size=600)
    count = TokenCount(str(base))
    filler = evu.annotate("react+filler", out=tmp_path / "filler", filler_tokenizer=str(base), **common)
    by_chars = evu.annotate("react+filler", out=tmp_path / "chars", **common)
    for f, c, e in zip(filler.kept, by_chars.kept, evu_run.kept, strict=True):
        added = sum(evu_length(s.fields, count) for s in e.trajectory)
        tokens = sum(count(f"Filler: {s.fields['filler']}\n") for s in f.trajectory)
        chars = sum(count(f"Filler: {s.fields['filler']}\n") for s in c.trajectory)
        assert abs(tokens / added - 1) <= 0.10 < abs(chars / added - 1)
    with pytest.raises(EvuError, match="needs --annotator env"):
        annotate_config(variant="react+filler", filler_tokenizer=str(base))
