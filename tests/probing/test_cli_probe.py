"""`evu probe`: bad input ends in one line on stderr and exit code 2, before any model starts."""

from __future__ import annotations

import pytest

from tests.helpers import evu_in_process


def evu(*args: str):
    return evu_in_process(*args, env={"ANTHROPIC_API_KEY": "sk-ant-clitest0123456789abcdefghij"})


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--model", "anthropic/claude-3-5-haiku-latest"], "returns no logprobs"),
        (["--cases", "some"], "unknown case selection 'some'"),
        (["--max-cases", "0"], "max_cases must be at least 1"),
        (["--questions", "/nonexistent/q.json"], "questions file not found"),
        (["--history", "-1"], "--history must be >= 0, got -1"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(scripted_runs, tmp_path, extra, needle):
    done = evu("probe", str(scripted_runs[("react", "fused")]), "--out", str(tmp_path / "p"), *extra)
    assert done.returncode == 2, done.stderr
    assert needle in done.stderr and "Traceback" not in done.stderr + done.stdout
    assert len([ln for ln in done.stderr.splitlines() if ln.startswith("evu: error")]) == 1
    assert "sk-ant-clitest" not in done.stderr + done.stdout
    assert not (tmp_path / "p").exists()


def test_a_directory_without_a_run(tmp_path):
    done = evu("probe", str(tmp_path), "--out", str(tmp_path / "p"))
    assert done.returncode == 2 and "not a run directory" in done.stderr


def test_out_holding_a_users_files_is_refused_before_any_model_starts(scripted_runs, tmp_path):
    out = tmp_path / "notes"
    out.mkdir()
    (out / "summary.json").write_text('{"mine": true}')
    (out / "todo.txt").write_text("my own list")
    # an unreachable model: the refusal must come first, or the error would be about the model
    done = evu("probe", str(scripted_runs[("react", "fused")]), "--out", str(out),
               "--model", "openai/mock", "--max-cases", "1")  # fmt: skip
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert f"--out {out}: a folder is already there; pass --overwrite" in done.stderr
    assert (out / "summary.json").read_text() == '{"mine": true}'
    assert sorted(p.name for p in out.iterdir()) == ["summary.json", "todo.txt"]
    file_out = tmp_path / "file"
    file_out.write_text("x")
    done = evu("probe", str(scripted_runs[("react", "fused")]), "--out", str(file_out))
    assert done.returncode == 2 and "is a file" in done.stderr and file_out.read_text() == "x"


def test_probe_folder_of_ours_is_redone_and_a_users_is_not(tmp_path):
    from evu_programs.probing.write import is_probe_folder

    assert is_probe_folder(tmp_path)  # empty
    (tmp_path / "probes.jsonl").write_text("")
    (tmp_path / "summary.json").write_text("{}")
    (tmp_path / "stages.csv").write_text("")
    assert is_probe_folder(tmp_path)  # what an earlier probe wrote
    (tmp_path / "notes.md").write_text("mine")
    assert not is_probe_folder(tmp_path)
    (tmp_path / "notes.md").unlink()
    (tmp_path / "probes.jsonl").unlink()
    assert not is_probe_folder(tmp_path)  # a lone summary.json may be anyone's
