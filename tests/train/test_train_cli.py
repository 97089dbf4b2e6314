"""`evu train-sft` on bad input: one line on stderr, exit 2, no traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from types import SimpleNamespace
from typing import Any

import pytest

_CLI = "import sys; from evu_programs.cli.app import main; sys.argv = ['evu', *sys.argv[1:]]; main()"


def evu(*args: str, block: str = "") -> Any:
    """The CLI in-process (typer's runner), or in a subprocess with the module `block` unimportable."""
    if not block:
        from typer.testing import CliRunner

        from evu_programs.cli.app import app

        result = CliRunner().invoke(app, list(args))
        assert not isinstance(result.exception, Exception) or isinstance(result.exception, SystemExit)
        return SimpleNamespace(returncode=result.exit_code, stdout=result.stdout, stderr=result.stderr)
    code = f"import sys; sys.modules[{block!r}] = None; " + _CLI
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=300)


def _one_line(done: Any, needle: str) -> None:
    assert done.returncode == 2, done.stderr
    errors = [ln for ln in done.stderr.splitlines() if ln.startswith("evu: error")]
    assert len(errors) == 1 and needle in errors[0], done.stderr
    assert "Traceback" not in done.stderr + done.stdout


@pytest.fixture
def good_file(tmp_path):
    path = tmp_path / "good.jsonl"
    row = {"messages": [{"role": "user", "content": "hi"}, {"role": "assistant", "content": "Action: look"}]}
    path.write_text(json.dumps(row) + "\n")
    return path


@pytest.mark.parametrize(
    "lines, needle",
    [
        (['{"text": "plain language modelling"}'], "line 1: not TRL conversational data"),
        (['{"messages": [{"role": "user", "content": "hi"}]}'], "line 1: the last message must be"),
        (
            [
                '{"messages": [{"role": "user", "content": "a"}, {"role": "assistant", "content": "b"}]}',
                '{"prompt": [{"role": "user", "content": "a"}],'
                ' "completion": [{"role": "assistant", "content": "b"}]}',
            ],
            "line 2: mixes the messages and prompt-completion formats",
        ),
        (["not json at all"], "line 1: not JSON"),
        ([], "holds no samples"),
    ],
)
def test_bad_data_file(lines, needle, tmp_path):
    path = tmp_path / "data.jsonl"
    path.write_text("\n".join(lines) + "\n")
    _one_line(
        evu("train-sft", str(path), "--out", str(tmp_path / "o"), "--base-model", str(tmp_path)), needle
    )


def test_missing_data_file(tmp_path):
    _one_line(
        evu("train-sft", str(tmp_path / "nope.jsonl"), "--out", str(tmp_path / "o")), "no such data file"
    )


def test_missing_base_model(good_file, tmp_path):
    done = evu("train-sft", str(good_file), "--out", str(tmp_path / "o"), "--base-model", "gpt-17-huge")
    _one_line(done, "no base model 'gpt-17-huge'")


def test_torch_missing(good_file, tmp_path):
    _one_line(evu("train-sft", str(good_file), "--out", str(tmp_path / "o"), block="torch"), "pip install")


def test_used_out_dir_and_bad_numbers(good_file, tmp_path):
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "x").write_text("")
    _one_line(
        evu("train-sft", str(good_file), "--out", str(tmp_path / "o")),
        "a folder is already there; pass --overwrite",
    )
    _one_line(
        evu("train-sft", str(good_file), "--out", str(tmp_path / "p"), "--steps", "0"), "steps and batch"
    )


def test_resume_refusals_are_one_line(good_file, tmp_path):
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "x").write_text("")
    alone = evu("train-sft", str(good_file), "--out", str(tmp_path / "o"), "--resume")
    _one_line(alone, "no unfinished train-sft run")
    both = evu("train-sft", str(good_file), "--out", str(tmp_path / "o"), "--resume", "--overwrite")
    _one_line(both, "give one")
    assert (tmp_path / "o" / "x").is_file()  # nothing it did not write is touched


def test_overwrite_keeps_the_old_checkpoint_until_the_new_one_is_done(good_file, tmp_path):
    """--overwrite used to delete the old checkpoint before training; a run that then failed (here:
    an unknown base model) lost it. Now training goes to a staging folder and the old one stays."""
    old = tmp_path / "o"
    old.mkdir()
    (old / "train_config.json").write_text("{}")
    (old / "model.safetensors").write_text("old weights")
    done = evu("train-sft", str(good_file), "--out", str(old), "--overwrite", "--base-model", "gpt-17-huge")
    _one_line(done, "no base model 'gpt-17-huge'")
    assert (old / "model.safetensors").read_text() == "old weights"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no staging left


def test_hf_model_that_is_not_a_checkpoint(tmp_path):
    done = evu("run", "--model", f"hf:{tmp_path}", "--limit", "1", "--out", str(tmp_path / "run"))
    _one_line(done, "is not a transformers checkpoint")


def test_overwrite_replaces_an_old_checkpoint_once_training_is_done(good_file, tmp_path):
    """The success path of --overwrite: the new checkpoint stands at OUT, the old files are gone."""
    from tiny_lm import build_tiny_base

    base = build_tiny_base(["hi", "Action: look", "look around the room"] * 10, tmp_path / "base")
    old = tmp_path / "o"
    old.mkdir()
    (old / "train_config.json").write_text("{}")
    (old / "stale.txt").write_text("old")
    args = ["--out", str(old), "--overwrite", "--base-model", str(base), "--steps", "1"]
    args += ["--precision", "fp32"]
    done = evu("train-sft", str(good_file), *args)
    assert done.returncode == 0, done.stderr
    assert not (old / "stale.txt").exists() and (old / "config.json").is_file()
    assert json.loads((old / "train_config.json").read_text())["steps"] == 1
    assert f"checkpoint: {old}" in done.stdout
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
