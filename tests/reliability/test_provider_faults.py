"""Provider faults from the mock OpenAI-compatible server, through LiteLLM, over a 30-episode run
of the light env: every episode ends finished or recorded as an error with its cause, retries and
timeouts are DSPy/LiteLLM's own, resume completes the errored ones, a hung provider is cut off."""

from __future__ import annotations

import time

import pytest

import evu_programs as evu
from evu_programs.lm.configure import make_lm
from evu_programs.testing.lightenv import LIGHT_SPEC, make_tasks
from evu_programs.testing.mock_server import FAULT_KINDS, MockServer
from tests.reliability.helpers import SECRET, duplicates, episode_lines, files_holding

TASKS = make_tasks(30)


def _lm(server: MockServer, retries: int, timeout: float):
    return make_lm("openai/mock", api_base=server.api_base, api_key=SECRET, retries=retries,
                   timeout=timeout, max_tokens=200)  # fmt: skip


def _play(server, out, retries, timeout, resume=False):
    return evu.run("react+evu", LIGHT_SPEC, out=out, model=_lm(server, retries, timeout), tasks=TASKS,
                   workers=4, max_steps=6, cache_dir=str(out.parent / "cache"), resume=resume)  # fmt: skip


def test_retries_and_timeout_are_dspy_litellm_settings():
    lm = make_lm("openai/mock", retries=5, timeout=2.5)
    assert lm.num_retries == 5 and lm.kwargs["timeout"] == 2.5


def test_every_fault_kind_is_injected_and_counted():
    with MockServer(faults=1.0, seed=3, hang_seconds=0.1) as server:
        lm = make_lm("openai/mock", api_base=server.api_base, api_key=SECRET, retries=0, timeout=5,
                     cache=False)  # fmt: skip
        for i in range(40):
            try:
                lm(f"say something {i}")
            except Exception:
                pass
        seen = server.faults_injected()
    assert set(seen) == set(FAULT_KINDS) and sum(seen.values()) == 40


def test_faults_without_retries_are_recorded_then_resume_completes_them(tmp_path):
    out = tmp_path / "run"
    with MockServer(faults=0.2, seed=7, hang_seconds=3) as server:
        first = _play(server, out, retries=0, timeout=1.5)
        injected = server.faults_injected()
    assert sum(injected.values()) > 10
    lines = episode_lines(out)
    assert len(lines) == 30 and duplicates(lines) == 0
    errored = [r for r in lines if r.error]
    assert errored and first.errors == len(errored)  # transport faults end episodes as errors...
    assert all(r.error.split(":")[0] for r in errored)  # ...each with its cause named
    assert all(r.steps > 0 for r in lines if not r.error)
    # empty, truncated and unformatted answers are invalid steps, not crashes
    with MockServer() as healthy:
        second = _play(healthy, out, retries=3, timeout=5, resume=True)
    lines = episode_lines(out)
    assert second.errors == 0 and len(lines) == 30 and duplicates(lines) == 0
    assert {r.episode_id for r in lines} == {t.id for t in TASKS}
    kept = {r.episode_id for r in first.records if not r.error}
    assert kept <= {r.episode_id for r in lines}
    assert files_holding(tmp_path, SECRET) == []


def test_retries_absorb_faults(tmp_path):
    out = tmp_path / "run"
    with MockServer(faults=0.2, seed=11, hang_seconds=3) as server:
        result = _play(server, out, retries=3, timeout=1.5)
        injected, requests = server.faults_injected(), server.requests()
    calls = sum(r.lm_calls for r in result.records)
    assert sum(injected.values()) > 10
    assert requests > calls  # the faulted requests were retried by LiteLLM/DSPy
    assert result.errors <= 2  # four faults in a row on one call is rare (0.2**4 per call)
    assert duplicates(episode_lines(out)) == 0


@pytest.mark.parametrize("workers", [2])
def test_hung_provider_is_cut_off_by_timeout(tmp_path, workers):
    with MockServer(faults=1.0, kinds=("timeout",), hang_seconds=60) as server:
        started = time.perf_counter()
        result = evu.run("react", LIGHT_SPEC, out=tmp_path / "run", model=_lm(server, 0, 1.0),
                         tasks=TASKS[:2], workers=workers, max_steps=3)  # fmt: skip
        took = time.perf_counter() - started
    assert took < 30
    assert result.errors == 2
    assert all("timeout" in r.error.lower() or "timed out" in r.error.lower() for r in result.records)
