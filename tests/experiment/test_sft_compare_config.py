"""The SFT comparison's settings without running it: the paper-scale config dry-runs, arms take
one context, the expert is a setting of its own, and each stage's settings reach its verb's
config."""

from __future__ import annotations

import json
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


def test_the_paper_schedule_reaches_the_trainer():
    """The paper's cosine schedule and 3 epochs are the training stage's config (and so its
    identity), where the trainer turns them into TRL's `lr_scheduler_type` and epochs."""
    config = load_config(PAPER)
    sft = config.sft_config("sft.jsonl", seed=0)
    assert (sft.learning_rate, sft.lr_schedule, sft.epochs, sft.batch_size) == (1e-5, "cosine", 3, 32)
    assert sft.identity("data-id")["lr_schedule"] == "cosine"


def test_one_context_for_every_arm():
    config = load_config(variants=["react", "react+evu", "react+dbi@interleaved"], context="belief")
    assert config.arms == ["react@belief", "react+evu@belief", "react+dbi@interleaved"]
    assert load_config(variants=["react", "react+evu"]).arms == ["react", "react+evu"]
    with pytest.raises(EvuError, match="makes two arms the same"):
        load_config(variants=["react@belief", "react"], context="belief").check()


def test_the_prompt_form_reaches_every_stage_that_prompts():
    """The brief adapter is the annotation's, the probe set's and the evaluation's (so a model is
    played with the prompts it was trained on); the default keeps the text adapter."""
    config = load_config(env="alfworld", adapter="brief")
    made = [config.annotate_config("react"), config.probe_set_config("react"),
            config.eval_config("react", "actions", "hf:M")]  # fmt: skip
    assert [c.adapter for c in made] == ["brief"] * 3
    assert load_config(env="alfworld").eval_config("react", "none", "hf:M").adapter == "text"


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


def _called_with(monkeypatch, module: str, name: str, stage) -> dict:
    """The keywords stage() passes to `module.name`."""
    import importlib

    seen: dict = {}

    def stand_in(*args, **kwargs):
        seen.update(kwargs)
        raise _Called

    monkeypatch.setattr(importlib.import_module(module), name, stand_in)
    with pytest.raises(_Called):
        stage()
    return seen


def _identity(folder: Path) -> dict:
    import json

    return json.loads((folder / "stage.json").read_text())["settings"]


def _stages(monkeypatch, config, root) -> list[tuple[object, dict]]:
    """(the config each stage's callee received, the settings its stage.json identifies it by)
    for the annotate, train and evaluate stages of one arm and seed."""
    from evu_programs.experiment.sft_compare import _Done, _Experiment, _Model

    run = _Experiment(config, root, lambda _: None)
    data = _Done({"data": "sft.jsonl"}, "data-id")
    calls = [
        ("evu_programs.export.annotate", "annotate", lambda: run.annotate("react+evu")),
        ("evu_programs.train.sft", "train_sft", lambda: run.train("react+evu", 3, data)),
        ("evu_programs.runs.runner", "run",
         lambda: run.evaluate("sft", 3, _Model("hf:M", "model-id", "hf:M"), "react+evu", "actions")),
    ]  # fmt: skip
    folders = [root / "annotate" / "react+evu", root / "train" / "react+evu" / "seed-3",
               root / "eval" / "sft-react_evu-actions-seed-3"]  # fmt: skip
    found = []
    for (module, name, stage), folder in zip(calls, folders, strict=True):
        found.append((_called_with(monkeypatch, module, name, stage)["config"], _identity(folder)))
    return found


def test_each_stage_is_identified_by_the_dump_of_the_config_it_plays(monkeypatch, tmp_path):
    """The identity is made from the very config object the stage's callee receives, so a setting
    the callee reads cannot be missing from the identity."""
    from evu_programs.experiment.config import stage_identity

    config = load_config(env="alfworld", seeds=[3])
    (annotated, a), (trained, t), (evaluated, e) = _stages(monkeypatch, config, tmp_path / "a")
    assert a == stage_identity(annotated)
    assert t == trained.identity("data-id") and trained.seed == 3 and trained.data == "sft.jsonl"
    assert e == stage_identity(evaluated, model="model-id", eval_engine="hf")
    assert evaluated.model == "hf:M" and evaluated.constrain == "actions"
    assert "cache_dir" not in a and "workers" not in e  # where and how fast, never what


@pytest.mark.parametrize(
    "field, value", [("history", 2), ("mode", "chained"), ("expert_seed", 7), ("adapter", "brief")]
)
def test_a_changed_setting_changes_the_identities_that_read_it(field, value, monkeypatch, tmp_path):
    before = [i for _, i in _stages(monkeypatch, load_config(env="alfworld", seeds=[3]), tmp_path / "a")]
    changed_config = load_config(env="alfworld", seeds=[3], **{field: value})
    after = [i for _, i in _stages(monkeypatch, changed_config, tmp_path / "b")]
    changed = [b != a for a, b in zip(before, after, strict=True)]
    # the annotation always; the training never (it reads the data by identity); eval unless expert-only
    assert changed == [True, False, field != "expert_seed"]


def test_a_field_added_to_a_stage_config_changes_its_identity(monkeypatch, tmp_path):
    """A new setting of `SftConfig` (here a subclass's field) is part of the training stage's
    identity with no edit to the experiment: its value and its presence both change it."""
    from evu_programs.experiment.config import SftCompareConfig
    from evu_programs.train.sft_config import SftConfig

    class Wider(SftConfig):
        warmup: int = 0

    config = load_config(env="alfworld", seeds=[3])
    plain = _stages(monkeypatch, config, tmp_path / "plain")[1][1]
    identities = []
    for warmup in (0, 5):
        made = SftCompareConfig.sft_config

        def wider(self, data, seed, warmup=warmup, made=made):
            return Wider(**made(self, data, seed).model_dump(), warmup=warmup)

        monkeypatch.setattr(SftCompareConfig, "sft_config", wider)
        identities.append(_stages(monkeypatch, config, tmp_path / f"w{warmup}")[1][1])
        monkeypatch.setattr(SftCompareConfig, "sft_config", made)
    assert identities[0]["warmup"] == 0 and identities[1]["warmup"] == 5
    assert len({json.dumps(i, sort_keys=True) for i in (plain, *identities)}) == 3


def test_expert_options_match_the_envs(tmp_path):
    """The experiment's expert settings are the options ALFWorld's expert reads (ScienceWorld's
    are a subset), so a setting added to an expert is not missed here."""
    from evu_programs.envs.alfworld.expert import ENV_OPTIONS as ALFWORLD
    from evu_programs.envs.scienceworld.expert import EXPERT_OPTIONS as SCIENCEWORLD
    from evu_programs.experiment.config import EXPERT_OPTIONS

    assert set(EXPERT_OPTIONS) == set(ALFWORLD) and set(SCIENCEWORLD) <= set(EXPERT_OPTIONS)


def test_an_older_experiment_folder_is_refused_in_one_line(tmp_path):
    out = tmp_path / "old"
    out.mkdir()
    (out / "experiment.json").write_text('{"env": "alfworld"}')
    with pytest.raises(EvuError, match="stage format 1; this version writes format 3"):
        sft_compare(out=out, env="alfworld")
    assert sorted(p.name for p in out.iterdir()) == ["experiment.json"]  # nothing written


def test_the_report_states_the_steps_each_seed_trained():
    """With --epochs the report names the epochs and the steps each seed took (their count is
    only known from the run), not the unused --steps default."""
    from evu_programs.experiment.report import _context

    stages = {"train/react/seed-0": {"losses": [1.4] + [0.5] * 664 + [0.1], "s_per_step": 4.1}}
    line = _context(load_config(env="alfworld", variants=["react"], epochs=3), stages)[0]
    assert "; 3 epoch(s) (" in line and "seed 0: 666 steps, loss 1.400 -> 0.100, 4.1 s/step" in line
    assert "; 30 steps (" in _context(load_config(env="alfworld", variants=["react"]), stages)[0]


def test_the_report_times_a_step_from_the_loss_log(tmp_path):
    """A training stage's s/step is the median of its loss log's timed steps: a resume (the clock
    restarts) and a paused step (another job, a SIGSTOP) do not move it, unlike the mean."""
    from evu_programs.experiment.report import _context
    from evu_programs.train.losslog import LossPoint, step_seconds

    clock = [4.0 * i for i in range(1, 6)] + [3.0, 7.0, 11.0, 1811.0, 1815.0]  # resumed at step 6
    points = [LossPoint(step=i, loss=1.0, seconds=s) for i, s in enumerate(clock, start=1)]
    assert step_seconds(points) == [4.0] * 4 + [4.0, 4.0, 1800.0, 4.0]
    model = tmp_path / "model"
    model.mkdir()
    (model / "loss.jsonl").write_text("".join(p.model_dump_json() + "\n" for p in points))
    stages = {"train/react/seed-0": {"losses": [1.0] * 10, "s_per_step": 183.5, "model": f"hf:{model}"}}
    line = _context(load_config(env="alfworld", variants=["react"]), stages)[0]
    assert "seed 0: 10 steps, loss 1.000 -> 1.000, median 4.00 s/step over 8 timed steps" in line
