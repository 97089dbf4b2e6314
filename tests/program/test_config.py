"""The configs' named choices: each is a `Literal` type, declared once; an unknown value is one
`UnknownNameError` line however the config is made, and the CLI lists the choices in --help."""

from __future__ import annotations

import typing

import pytest
from typer.testing import CliRunner

from evu_programs.cli.app import app
from evu_programs.errors import EvuError, UnknownNameError
from evu_programs.optimize.config import BUDGETS, OPTIMIZERS, OptimizeConfig
from evu_programs.program.config import (
    ADAPTER_NAMES,
    CONSTRAINTS,
    MODES,
    PLANNERS,
    ProgramConfig,
    choices,
    validated,
)
from evu_programs.runs.config import RunConfig, RunManifest

#: (model, field, the name the message uses, the valid values)
CHOICES = [
    (ProgramConfig, "mode", "mode", MODES),
    (ProgramConfig, "adapter", "adapter", ADAPTER_NAMES),
    (ProgramConfig, "constrain", "constraint", CONSTRAINTS),
    (ProgramConfig, "planner", "planner", PLANNERS),
    (OptimizeConfig, "optimizer", "optimizer", OPTIMIZERS),
    (OptimizeConfig, "budget", "budget", BUDGETS),
]


def test_the_choices_are_the_literal_types():
    assert MODES == ("fused", "chained") and CONSTRAINTS == ("none", "format", "actions")
    assert ADAPTER_NAMES == ("text", "brief", "chat", "json") and BUDGETS == ("light", "medium", "heavy")
    assert OPTIMIZERS == ("bootstrap", "mipro", "gepa", "simba") and PLANNERS == ("none", "mcts")
    for model, name, _, valid in CHOICES:
        assert choices(model.model_fields[name].annotation) == valid
    assert choices(RunConfig.model_fields["model"].annotation) == ()


@pytest.mark.parametrize("model, name, kind, valid", CHOICES)
def test_an_unknown_choice_is_one_line_however_the_config_is_made(model, name, kind, valid):
    expected = f"unknown {kind} 'bogus'; valid: {', '.join(sorted(valid))}"
    for make in (model, lambda **kw: validated(model, **kw), lambda **kw: model.model_validate(kw)):
        with pytest.raises(UnknownNameError) as caught:
            make(**{name: "bogus"})
        assert str(caught.value) == expected and caught.value.valid == sorted(valid)
    for value in valid:  # every listed choice is taken
        assert getattr(model(**{name: value}), name) == value


def test_run_configs_and_manifests_inherit_the_check():
    with pytest.raises(UnknownNameError, match="unknown mode 'parallel'"):
        RunConfig(mode="parallel")
    with pytest.raises(UnknownNameError, match="unknown constraint 'always'"):
        RunManifest.model_validate({"constrain": "always"})
    assert RunConfig(constrain=None).constrain is None  # optional choices still take None


def test_other_bad_values_keep_pydantic_s_reason_in_one_line():
    with pytest.raises(EvuError, match=r"^invalid mode 3: Input should be 'fused' or 'chained'$"):
        validated(ProgramConfig, mode=3)
    with pytest.raises(EvuError, match=r"^invalid history -1: "):
        validated(ProgramConfig, history=-1)


def test_help_lists_the_choices_and_a_bad_one_is_our_line():
    runner = CliRunner()
    shown = runner.invoke(app, ["run", "--help"], env={"COLUMNS": "200"})
    assert shown.exit_code == 0
    for values in (MODES, ADAPTER_NAMES, CONSTRAINTS):
        assert f"<{'|'.join(values)}>" in shown.stdout, shown.stdout
    shown = runner.invoke(app, ["optimize", "--help"], env={"COLUMNS": "200"})
    assert f"<{'|'.join(OPTIMIZERS)}>" in shown.stdout and f"<{'|'.join(BUDGETS)}>" in shown.stdout
    refused = runner.invoke(app, ["optimize", "--optimizer", "adam"])
    assert refused.exit_code == 2
    assert refused.stderr == f"evu: error: unknown optimizer 'adam'; valid: {', '.join(sorted(OPTIMIZERS))}\n"


def test_literal_annotations_are_plain_text_on_the_cli():
    from evu_programs.cli.options import config_options

    by_name = {p.name: p for p in config_options(ProgramConfig)}
    (plain, option) = typing.get_args(by_name["mode"].annotation)
    assert typing.get_args(plain) == (str, type(None)) and option.metavar == "<fused|chained>"
    assert by_name["history"].annotation.__metadata__[0].metavar is None
