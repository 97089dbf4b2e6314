"""Each verb's options are generated from its typed config: every field is an option (less the
ones a command takes as an argument or refuses), and a setting reaches the verb's function as
the config's field, with the old short flags kept."""

from __future__ import annotations

import inspect

import pytest

from evu_programs.program.config import PLANNER_FIELDS
from tests.helpers import evu_in_process, one_error_line

#: The planner's settings: no option of the verbs that play no search
PLANNER = set(PLANNER_FIELDS)


def _options(command) -> set[str]:
    return {p.name for p in inspect.signature(command).parameters.values()}


@pytest.mark.parametrize(
    "module, command, config, outside",
    [
        ("evu_programs.cli.train", "train_sft_command", "evu_programs.train.sft_config:SftConfig", {"data"}),
        ("evu_programs.cli.train_grpo", "train_grpo_command", "evu_programs.train.grpo_config:GrpoConfig",
         {"constrain", *PLANNER}),
        ("evu_programs.cli.annotate", "annotate_command",
         "evu_programs.export.annotate_config:AnnotateConfig", {"program", "program_hash", *PLANNER}),
        ("evu_programs.cli.probe", "probe_command", "evu_programs.probing.config:ProbeConfig", set()),
    ],
)  # fmt: skip
def test_every_config_field_is_an_option(module, command, config, outside):
    import importlib

    model_module, _, name = config.partition(":")
    model = getattr(importlib.import_module(model_module), name)
    options = _options(getattr(importlib.import_module(module), command))
    assert set(model.model_fields) - outside <= options
    assert not (outside - {"data"}) & options  # refused or fixed settings are no options


def test_train_sft_takes_the_short_flags_into_its_config(monkeypatch, tmp_path):
    """`--lr` and `--batch` (the flags of earlier versions) set `learning_rate` and `batch_size`
    of the config `train_sft` receives; a bad value is refused before OUT is made."""
    import evu_programs.train.sft as sft

    seen = {}

    def stand_in(*, config, out, on_step, resume):
        seen["config"], seen["resume"] = config, resume
        raise SystemExit(0)

    monkeypatch.setattr(sft, "train_sft", stand_in)
    data = tmp_path / "d.jsonl"
    data.write_text("")
    evu_in_process("train-sft", str(data), "--out", str(tmp_path / "o"), "--lr", "3e-5", "--batch", "4",
                   "--learning-rate", "2e-5")  # fmt: skip
    config = seen["config"]
    assert (config.learning_rate, config.batch_size, config.data) == (2e-5, 4, str(data))
    assert seen["resume"] is False
    done = evu_in_process("train-sft", str(data), "--out", str(tmp_path / "o2"), "--steps", "0")
    one_error_line(done, "steps and batch must be >= 1")
    assert not (tmp_path / "o2").exists()


def test_train_grpo_refuses_a_grammar_in_one_line(tmp_path):
    from evu_programs.errors import EvuError
    from evu_programs.export.annotate_config import annotate_config
    from evu_programs.train.grpo import grpo_config

    with pytest.raises(EvuError, match="train-grpo samples without a grammar"):
        grpo_config("alfworld", constrain="actions")
    with pytest.raises(EvuError, match="--planner mcts is not used in training rollouts"):
        grpo_config("virtualhome", planner="mcts")
    with pytest.raises(EvuError, match="annotate plays the expert's path"):
        annotate_config(env="virtualhome", planner="mcts")
    done = evu_in_process("train-grpo", "--out", str(tmp_path / "o"), "--estimator", "a2c")
    one_error_line(done, "unknown estimator 'a2c'")
    assert not (tmp_path / "o").exists()
