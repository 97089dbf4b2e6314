"""The embedded model's server process: taken over when spawned early, gone with its parent,
a failed start in one line."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from evu_programs.errors import EvuError
from evu_programs.lm import local, server_process
from evu_programs.lm.local_models import LOCAL_MODELS
from evu_programs.runs.config import RunConfig
from evu_programs.runs.phases import start_model_early

MODEL = "smollm2-135m"  # the smallest packaged model: the quickest start


def _gone(pid: int) -> bool:
    """True once process `pid` has exited (a zombie nobody reaped counts as exited)."""
    try:
        state = Path(f"/proc/{pid}/status").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return True
    return "\nState:\tZ" in state


def _wait_gone(pid: int, deadline_s: float = 120.0) -> bool:
    """Wait for process `pid` to exit; False if it is still running at the deadline."""
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        if _gone(pid):
            return True
        time.sleep(0.1)
    return False


@pytest.mark.local_model
def test_an_early_server_is_taken_over_by_the_first_lm(monkeypatch):
    monkeypatch.setattr(local, "_servers", {})
    start_model_early(RunConfig(model=f"local:{MODEL}"))
    spec = server_process.spec_for(LOCAL_MODELS[MODEL])
    early = server_process._early[spec]
    try:
        url = local.local_server_url(MODEL)
        running = local._servers[MODEL]
        assert running.process is early and url == running.url  # no second process was spawned
        assert server_process.take_early(spec) is None  # handed over once
        assert local.local_server_url(MODEL) == url
    finally:
        local.shutdown_local_servers()
    assert not early.alive() and not running.staging.exists()


@pytest.mark.local_model
def test_an_early_server_nobody_takes_is_stopped():
    spec = server_process.spec_for(LOCAL_MODELS[MODEL])
    server_process.spawn_early(spec)
    early = server_process._early[spec]
    server_process.stop_early()
    assert not early.alive() and server_process.take_early(spec) is None


@pytest.mark.local_model
def test_the_server_process_ends_when_its_parent_is_killed(tmp_path):
    script = textwrap.dedent(f"""
        import sys, threading
        from evu_programs.lm import local
        local.local_server_url({MODEL!r})
        print(local._servers[{MODEL!r}].process._proc.pid, flush=True)
        threading.Event().wait()
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert parent.stdout is not None
    line = parent.stdout.readline()  # blocks until the server listens (or the parent dies)
    assert line.strip().isdigit(), f"the parent printed {line!r}"
    child = int(line)
    assert not _gone(child)
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    assert _wait_gone(child), "the server process outlived its killed parent"


def test_a_start_that_fails_is_one_line(tmp_path):
    weights = tmp_path / "broken.gguf"
    weights.write_bytes(b"GGUF" + b"\0" * 64)  # a header and nothing of a model
    spec = server_process.ServerSpec(
        weights=str(weights), alias="broken", n_ctx=512, jinja=True, chat_template="", verbosity=0, threads=1
    )
    proc = server_process.ServerProcess(spec)
    with pytest.raises(EvuError) as info:
        proc.ready()
    assert "did not start" in str(info.value) and "\n" not in str(info.value)
    assert not proc.alive()


def test_no_early_start_for_a_served_model():
    start_model_early(RunConfig(model="openai/gpt-4o-mini"))
    assert not server_process._early
