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


class _Called(Exception):
    """Raised by a stand-in for a stage's callee, once it has recorded its keywords."""


#: Keywords that say where or how fast a stage works, never what it computes.
_NOT_RESULTS = {"out", "resume", "cache_dir", "on_episode", "on_step", "progress", "workers", "backend"}


def _called_with(monkeypatch, module: str, name: str, stage) -> tuple[dict, dict]:
    """The keywords stage() passes to `module.name`, and the settings its stage.json holds."""
    import importlib

    seen: dict = {}

    def stand_in(*args, **kwargs):
        seen.update(kwargs, _args=args)
        raise _Called

    monkeypatch.setattr(importlib.import_module(module), name, stand_in)
    with pytest.raises(_Called):
        stage()
    return seen, seen.pop("_args")


def _identity(folder: Path) -> dict:
    import json

    return json.loads((folder / "stage.json").read_text())["settings"]


@pytest.mark.parametrize("field, value", [("history", 2), ("mode", "chained"), ("expert_seed", 7)])
def test_every_keyword_a_stage_passes_is_in_its_identity(field, value, monkeypatch, tmp_path):
    from evu_programs.experiment.sft_compare import _Experiment

    def stages(config, root):
        run = _Experiment(config, root, lambda _: None)
        annotate = _called_with(monkeypatch, "evu_programs.export.annotate", "annotate",
                                lambda: run.annotate("react+evu"))  # fmt: skip
        train = _called_with(monkeypatch, "evu_programs.train.sft", "train_sft",
                             lambda: run.train("react+evu", 3, {"data": "sft.jsonl"}, "data-id"))  # fmt: skip
        evaluate = _called_with(
            monkeypatch, "evu_programs.runs.runner", "run",
            lambda: run.evaluate("sft", 3, "hf:M", "model-id", "react+evu", "actions"),
        )  # fmt: skip
        folders = [root / "annotate" / "react+evu", root / "train" / "react+evu" / "seed-3",
                   root / "eval" / "sft-react_evu-actions-seed-3"]  # fmt: skip
        return [(kw, _identity(f)) for (kw, _), f in zip((annotate, train, evaluate), folders, strict=True)]

    config = load_config(env="alfworld", seeds=[3])
    for kwargs, identity in stages(config, tmp_path / "a"):
        for key, given in kwargs.items():
            if (
                key in _NOT_RESULTS
                or key == "model"
                and "model" in identity
                and identity["model"] == "model-id"
            ):
                continue
            assert key in identity and identity[key] == given, (key, given, identity)
    before = [identity for _, identity in stages(config, tmp_path / "a")]
    after = [
        identity
        for _, identity in stages(load_config(env="alfworld", seeds=[3], **{field: value}), tmp_path / "b")
    ]
    changed = [b != a for a, b in zip(before, after, strict=True)]
    assert changed[0] and (
        changed[2] == (field != "expert_seed")
    )  # the annotation always; eval unless expert-only


def test_an_older_experiment_folder_is_refused_in_one_line(tmp_path):
    out = tmp_path / "old"
    out.mkdir()
    (out / "experiment.json").write_text('{"env": "alfworld"}')
    with pytest.raises(EvuError, match="stage format 1; this version writes format 2"):
        sft_compare(out=out, env="alfworld")
    assert sorted(p.name for p in out.iterdir()) == ["experiment.json"]  # nothing written
