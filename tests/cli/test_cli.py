"""The CLI: listings, and bad input ending in one line and exit code 2 (no traceback)."""

from __future__ import annotations

import pytest

from tests.helpers import evu_in_process, one_error_line

KEY = {"OPENAI_API_KEY": "sk-clitest0123456789abcdefghij"}


def test_variants_and_envs():
    from evu_programs.program.variants import BASES, INTERVENTIONS

    listed = evu_in_process("variants").stdout.split()
    built_in = {*BASES, *(f"{b}+{i}" for b in BASES for i in INTERVENTIONS)}
    # in process, a variant another test registered is listed too: the 21 built-in ones must be
    assert len(built_in) == 21 and built_in <= set(listed) and "plan-and-act+multi-reflection" in listed
    envs = evu_in_process("envs")
    assert envs.returncode == 0 and "scienceworld" in envs.stdout and "alfworld" in envs.stdout


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--variant", "react+evv"], "unknown variant 'react+evv'"),
        (["--env", "minecraft"], "unknown env 'minecraft'"),
        (["--split", "dev"], "unknown scienceworld split 'dev'"),
        (["--mode", "parallel"], "unknown mode 'parallel'"),
        (["--split-file", "/nonexistent/split.json"], "split file not found"),
        (["--model", "nonsense-model-xyz", "--limit", "1"], "unknown model 'nonsense-model-xyz'"),
        (["--model", "openai/gpt-4o-mini", "--constrain", "actions"], "cannot take a decoding"),
        (["--constrain", "actions", "--adapter", "chat", "--limit", "1"], "needs the text or brief adapter"),
        (["--constrain", "sometimes"], "unknown constraint 'sometimes'"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, needle, tmp_path):
    done = evu_in_process("run", "--out", str(tmp_path / "run"), *args, env=KEY)
    one_error_line(done, needle, secret=KEY["OPENAI_API_KEY"])


def test_env_option_is_one_option_and_reaches_the_run_config(tmp_path):
    """`--env-option` is made once, from RunConfig.env_options (`evu run` had a second, unused
    parameter of the same flag): the value reaches the env spec, which refuses an unknown key."""
    assert evu_in_process("run", "--help").stdout.count("--env-option") == 1
    args = ["--env", "virtualhome", "--env-option", "no_such_option=1", "--limit", "1"]
    done = evu_in_process("run", "--out", str(tmp_path / "run"), *args, env=KEY)
    one_error_line(done, "unknown virtualhome env option(s): no_such_option", secret=KEY["OPENAI_API_KEY"])
    assert not (tmp_path / "run").exists()


def test_scienceworld_refuses_an_unknown_option_before_it_starts(tmp_path):
    """ScienceWorld used to take any key and fail each episode with a TypeError; it now refuses
    an option it does not take in one line, before any episode (no run directory)."""
    args = ["--env", "scienceworld", "--env-option", "no_such_option=1", "--limit", "1"]
    done = evu_in_process("run", "--out", str(tmp_path / "run"), *args, env=KEY)
    needle = "unknown scienceworld env option(s): no_such_option; valid: jvm_heap, simplification"
    one_error_line(done, needle, secret=KEY["OPENAI_API_KEY"])
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("env", ["scienceworld", "alfworld", "virtualhome"])
def test_every_registered_env_checks_its_options_in_manifest_facts(env):
    """`manifest_facts` (called before a run starts anything) refuses an unknown option."""
    from evu_programs.envs.registry import get_spec
    from evu_programs.errors import EvuError

    with pytest.raises(EvuError, match="no_such_option"):
        get_spec(env).manifest_facts(no_such_option=1)


@pytest.mark.parametrize("flag, value", [("--no-env-cache", False), ("--env-cache", True), (None, None)])
def test_a_setting_on_by_default_can_be_turned_off(monkeypatch, flag, value):
    """Boolean settings take --X/--no-X; left out, the setting is not given (its default applies)."""
    import evu_programs.cli.run as run_cli
    from evu_programs.errors import EvuError

    seen = {}

    def capture(model, **given):
        seen.update(given)
        raise EvuError("stop here")

    monkeypatch.setattr(run_cli, "validated", capture)
    result = evu_in_process("run", *([flag] if flag else []), "--no-strict-estimate")
    assert result.returncode == 2 and "stop here" in result.stderr
    assert seen.get("env_cache") is value and seen["strict_estimate"] is False


@pytest.mark.parametrize(
    "args",
    [
        ["--variants", "react,react+evu", "--decodings", "actions, none"],
        ["--variants", "react", "--variants", "react+evu", "--decodings", "actions", "--decodings", "none"],
        ["--variants", "react,", "--variants", "react+evu", "--decodings", "actions,none"],
    ],
)
def test_list_options_take_commas_and_repeats_alike(monkeypatch, args):
    """A list option reads `a,b` as `--x a --x b` (blanks dropped); the config sees the same list."""
    import evu_programs.experiment.config as config_module
    from evu_programs.errors import EvuError

    seen = {}

    def capture(path, **given):
        seen.update(given)
        raise EvuError("stop here")

    monkeypatch.setattr(config_module, "load_config", capture)
    done = evu_in_process("experiment", "sft-compare", *args)
    assert done.returncode == 2 and "stop here" in done.stderr
    assert seen["variants"] == ["react", "react+evu"]
    assert sorted(seen["decodings"]) == ["actions", "none"]


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--variants", "react,react+evv"], "unknown variant 'react+evv'"),
        (["--decodings", "actions,greedy"], "unknown decoding 'greedy'"),
    ],
)
def test_an_unknown_list_item_is_named_alone(args, needle, tmp_path):
    done = evu_in_process("experiment", "sft-compare", "--out", str(tmp_path / "x"), *args)
    one_error_line(done, needle)
    assert "react,react+evv" not in done.stderr and "actions,greedy" not in done.stderr
    assert not (tmp_path / "x").exists()


def test_bench_envs_take_commas_and_refuse_an_unknown_one(tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text(
        'name = "g"\nenvs = ["scienceworld", "alfworld"]\nsplits = ["seen"]\nvariants = ["react"]\n'
    )
    listed = evu_in_process("bench", str(grid), "--env", "alfworld,scienceworld", "--dry-run")
    assert listed.returncode == 0, listed.stderr
    assert len(listed.stdout.splitlines()) == 2
    one_error_line(evu_in_process("bench", str(grid), "--env", "alfworld,minecraft", "--dry-run"),
                   "unknown env of this grid 'minecraft'")  # fmt: skip


def test_every_list_option_says_it_takes_commas():
    """Options generated from a config with a list field say so in --help; dict options do not."""
    from evu_programs.cli.options import list_fields
    from evu_programs.experiment.config import SftCompareConfig
    from evu_programs.runs.config import RunConfig

    assert {"variants", "decodings"} <= list_fields(SftCompareConfig)
    assert "env_options" not in list_fields(SftCompareConfig) | list_fields(RunConfig)
    shown = evu_in_process("experiment", "sft-compare", "--help").stdout
    assert shown.count("comma-separated") >= 2


_ONLY_WHAT_RUNS = """
import sys
from evu_programs.cli import app
sys.argv = ["evu", *sys.argv[1:]]
try:
    app.main()
except SystemExit:
    pass
shared = {"app", "errors", "options", "imports"}
ours = [m for m in sys.modules if m.startswith("evu_programs.cli.")]
loaded = sorted(m for m in ours if m.split(".")[-1] not in shared)
print(",".join(loaded))
"""


@pytest.mark.parametrize(
    "args, modules",
    [
        (["variants"], "evu_programs.cli.listing"),
        (["train-grpo", "--help"], "evu_programs.cli.train_grpo"),
        (["alfworld", "--help"], "evu_programs.cli.alfworld"),
    ],
)
def test_the_console_script_imports_only_the_command_it_runs(args, modules):
    """`evu NAME` builds an app holding NAME alone (the other command modules stay unloaded, a
    first step's ~0.4 s), and NAME is still a subcommand, with its own help."""
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-c", _ONLY_WHAT_RUNS, *args], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == modules
    if "--help" in args:
        assert f"Usage: evu {args[0]}" in done.stdout


def test_the_whole_app_lists_every_command():
    from evu_programs.cli.app import COMMANDS, GROUPS, app

    names = {c.name for c in app.registered_commands} | {g.name for g in app.registered_groups}
    assert set(COMMANDS) | set(GROUPS) | {"alfworld"} <= names
