"""The SFT comparison's settings without running it: the paper-scale config dry-runs, arms take
one context, the expert is a setting of its own, and what the trainer cannot do yet is refused
before anything is written."""

from __future__ import annotations

from pathlib import Path

import pytest

from evu_programs.errors import EvuError
from evu_programs.experiment.config import DEFAULT_VARIANTS, load_config
from evu_programs.experiment.sft_compare import sft_compare, stage_plan
from tests.helpers import evu_in_process, one_error_line

PAPER = Path(__file__).resolve().parents[2] / "benchmarks" / "paper" / "sft_compare.toml"


def test_the_paper_config_loads_and_dry_runs(tmp_path):
    config = load_config(PAPER, dry_run=True)
    assert (config.learning_rate, config.lr_schedule, config.epochs) == (1e-5, "cosine", 3)
    assert config.eval_limit is not None and config.eval_limit >= 100 and 30 <= (config.max_steps or 0) <= 50
    assert config.variants == list(DEFAULT_VARIANTS) and config.seeds == [0, 1, 2]
    out = tmp_path / "paper"
    result = sft_compare(config, out=out)
    plan = result.stages["plan"]
    assert plan == stage_plan(config) and not out.exists() and result.rows == []  # nothing written
    arms, seeds, decodings = len(config.variants), len(config.seeds), len(config.decodings)
    assert sum(p.startswith("train/") for p in plan) == arms * seeds
    evals = [p for p in plan if p.startswith("eval/")]
    assert len(evals) == arms * seeds * decodings + arms * decodings  # trained per seed, then base
    assert "train/react+evu@interleaved/seed-2" in plan and "eval/sft-react_filler-actions-seed-1" in plan
    assert sum(p.startswith("probe-set/") for p in plan) == arms
    assert sum(p.startswith("probe/") for p in plan) == len(evals)


def test_the_cli_prints_the_plan(tmp_path):
    done = evu_in_process("experiment", "sft-compare", "--config", str(PAPER), "--dry-run",
                          "--out", str(tmp_path / "x"))  # fmt: skip
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert lines[0] == "annotate/react" and lines[-1].endswith("stages (dry run: nothing was run or written)")
    assert not (tmp_path / "x").exists()


def test_a_schedule_the_trainer_lacks_is_refused_before_anything_runs(tmp_path):
    with pytest.raises(EvuError, match="constant learning rate"):
        sft_compare(load_config(PAPER), out=tmp_path / "paper")
    assert not (tmp_path / "paper").exists()


def test_one_context_for_every_arm():
    config = load_config(variants=["react", "react+evu", "react+dbi@interleaved"], context="belief")
    assert config.arms == ["react@belief", "react+evu@belief", "react+dbi@interleaved"]
    assert load_config(variants=["react", "react+evu"]).arms == ["react", "react+evu"]
    with pytest.raises(EvuError, match="makes two arms the same"):
        load_config(variants=["react@belief", "react"], context="belief").check()


def test_the_expert_is_a_setting_of_its_own():
    config = load_config(env="alfworld", expert_failure_rate=0.2, env_options={"max_objects": 3})
    assert config.annotation_env_options() == {
        "max_objects": 3,
        "expert": "search",
        "expert_failure_rate": 0.2,
    }
    assert load_config(env="scienceworld").annotation_env_options() == {}
    with pytest.raises(EvuError, match="--expert as settings of their own"):
        load_config(env="alfworld", env_options={"expert": "planner"}).check()


def test_bad_seeds_are_one_line(tmp_path):
    done = evu_in_process("experiment", "sft-compare", "--seeds", "0,0", "--out", str(tmp_path / "x"))
    one_error_line(done, "each seed once")
