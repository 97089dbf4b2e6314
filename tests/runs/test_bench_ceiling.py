"""The ceiling `benchmarks/perf/throughput.py` prints: the shortest wall time from the moments
each worker could start, with the LM time split freely. It backs a claim in the perf notes, so
it is checked here against a brute-force schedule."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_COMMON = Path(__file__).resolve().parents[2] / "benchmarks" / "perf" / "_common.py"


@pytest.fixture(scope="module")
def fluid_makespan():
    spec = importlib.util.spec_from_file_location("perf_common", _COMMON)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.fluid_makespan


def brute_force(ready: list[float], work: float, grain: int = 400) -> float:
    """The best makespan when `work` comes in `grain` equal pieces, each taken by the worker
    that would finish it first (optimal for equal pieces)."""
    ends = list(ready)
    for _ in range(grain):
        best = min(range(len(ends)), key=lambda i: ends[i])
        ends[best] += work / grain
    return max(e for e, r in zip(ends, ready, strict=True) if e > r)


def test_workers_ready_together_share_the_work(fluid_makespan):
    assert fluid_makespan([0.0] * 4, 24.0) == pytest.approx(6.0)
    assert fluid_makespan([1.0] * 4, 24.0) == pytest.approx(7.0)


def test_a_worker_ready_too_late_does_not_help(fluid_makespan):
    assert fluid_makespan([0.0, 10.0], 4.0) == pytest.approx(4.0)
    assert fluid_makespan([0.0, 3.0], 4.0) == pytest.approx(3.5)


@pytest.mark.parametrize("ready", [[0.4, 1.7, 2.1, 2.9], [2.9, 0.4, 2.1, 1.7], [0.0, 0.0, 5.0, 9.0], [3.0]])
def test_matches_a_fine_schedule_in_any_order(fluid_makespan, ready):
    work = 24.0
    assert fluid_makespan(ready, work) == pytest.approx(brute_force(ready, work), abs=work / 400)
    assert fluid_makespan(ready, work) <= brute_force(ready, work) + 1e-9  # a lower bound
