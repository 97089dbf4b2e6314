"""`evu probe`: bad input ends in one line on stderr and exit code 2, before any model starts."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest


def evu(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, ANTHROPIC_API_KEY="sk-ant-clitest0123456789abcdefghij")
    return subprocess.run(
        [sys.executable, "-m", "evu_programs", *args], capture_output=True, text=True, timeout=180, env=env
    )


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--model", "anthropic/claude-3-5-haiku-latest"], "returns no logprobs"),
        (["--cases", "some"], "unknown case selection 'some'"),
        (["--max-cases", "0"], "max_cases must be at least 1"),
        (["--questions", "/nonexistent/q.json"], "questions file not found"),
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
