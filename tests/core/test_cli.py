"""The CLI: listings, and bad input ending in one line and exit code 2 (no traceback)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest


def evu(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    env = dict(os.environ, OPENAI_API_KEY="sk-clitest0123456789abcdefghij")
    return subprocess.run(
        [sys.executable, "-m", "evu_programs", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def test_variants_and_envs():
    listed = evu("variants").stdout.split()
    assert len(listed) == 21 and "plan-and-act+multi-reflection" in listed
    envs = evu("envs")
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
        (["--constrain", "actions", "--adapter", "chat", "--limit", "1"], "needs the text adapter"),
        (["--constrain", "sometimes"], "unknown constraint 'sometimes'"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, needle, tmp_path):
    done = evu("run", "--out", str(tmp_path / "run"), *args)
    assert done.returncode == 2, done.stderr
    assert needle in done.stderr
    assert "Traceback" not in done.stderr + done.stdout
    assert len([ln for ln in done.stderr.splitlines() if ln.startswith("evu: error")]) == 1
    assert "sk-clitest" not in done.stderr
