"""An API key in the environment and on the command line never reaches the run directory,
the terminal or an error message (the tests grep for the key)."""

from __future__ import annotations

import subprocess
import sys

from evu_programs.testing.mock_server import MockServer
from tests.reliability.helpers import SECRET, files_holding
from tests.reliability.test_bad_input import ENV


def test_key_in_environment_stays_out_of_run_dir_and_terminal(tmp_path):
    out = tmp_path / "run"
    with MockServer() as server:
        env = dict(ENV, OPENAI_API_KEY=SECRET, OPENAI_API_BASE=server.api_base,
                   EVU_CACHE_DIR=str(tmp_path / "cache"))  # fmt: skip
        done = subprocess.run(
            [sys.executable, "-m", "evu_programs", "run", "--model", "openai/mock", "--limit", "1",
             "--max-steps", "2", "--out", str(out), "--variant", "react"],  # fmt: skip
            capture_output=True, text=True, timeout=300, env=env,
        )  # fmt: skip
        assert server.requests() >= 2  # the key really was used for calls
    assert done.returncode == 0, done.stderr[-2000:]
    assert (out / "episodes.jsonl").exists()
    assert files_holding(tmp_path, SECRET) == []
    assert SECRET not in done.stdout + done.stderr


def test_key_on_the_command_line_is_redacted_from_errors(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "evu_programs", "run", "--out", str(tmp_path / "run"),
         "--split-file", f"/nonexistent/{SECRET}.json"],  # fmt: skip
        capture_output=True, text=True, timeout=300, env=ENV,
    )  # fmt: skip
    assert done.returncode == 2 and "split file not found" in done.stderr
    assert SECRET not in done.stdout + done.stderr and "***" in done.stderr


def test_redacted_error_of_an_episode(tmp_path):
    import evu_programs as evu
    from evu_programs.lm.configure import make_lm
    from evu_programs.testing.lightenv import LIGHT_SPEC, make_tasks

    with MockServer(faults=1.0, kinds=("500",)) as server:
        lm = make_lm("openai/mock", api_base=server.api_base, api_key=SECRET, retries=0, timeout=5)
        result = evu.run("react", LIGHT_SPEC, out=tmp_path / "run", model=lm, tasks=make_tasks(2))
    assert result.errors == 2
    assert all(SECRET not in r.error for r in result.records)
    assert files_holding(tmp_path, SECRET) == []
