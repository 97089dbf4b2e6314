"""Benchmark 3: framework milliseconds per env step, LM and env excluded (target <= 1 ms).

The LM is the project's in-process `ScriptedLM` answering like the mock server (first valid
action, filler in the other fields), so no network is involved. For each episode:
framework = episode wall time - time inside LM calls (as DSPy's callbacks see them) - env time
(every env call timed by `_common.TimedSpec`). What is left is prompt formatting, parsing,
context building, metering and records. A second figure goes through `evu.run` (thread pool,
records appended and fsync'ed per episode, manifest). `benchmarks/overhead.py` measures the same
on ScienceWorld, counting DSPy's LM wrapper as framework.

    python benchmarks/perf/framework_overhead.py [--episodes 48]"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import _common  # noqa: F401 - sets paths and the LiteLLM env
import dspy
from _common import EnvTimer, TimedSpec, print_table, stopwatch

import evu_programs as evu
from evu_programs.testing.lightenv import LIGHT_SPEC, make_tasks
from evu_programs.testing.mock_server import reply_for
from evu_programs.testing.scripted import ScriptedLM

CASES = (("react", "fused"), ("react+evu", "fused"), ("react+evu", "chained"), ("plan-and-act+evu", "fused"))


def measure(variant: str, mode: str, tasks: list, tmp: Path) -> list:
    lm = ScriptedLM(lambda messages: reply_for(messages))
    timer = EnvTimer()
    spec = TimedSpec(LIGHT_SPEC, timer)
    program = evu.build(variant, env=spec, mode=mode)
    with dspy.context(lm=lm):
        program(task=make_tasks(1, 9000)[0])  # warm-up
        env_before = timer.total
        wall = lm_s = 0.0
        steps = calls = 0
        for task in tasks:
            with stopwatch() as elapsed:
                pred = program(task=task)
            wall += elapsed()
            lm_s += sum(c.latency_s for s in pred.trajectory for c in s.calls)
            calls += sum(len(s.calls) for s in pred.trajectory)
            steps += len(pred.trajectory)
    env_s = timer.total - env_before
    program.close()
    run = evu.run
    env_before = timer.total
    with stopwatch() as elapsed:
        result = run(variant, env=spec, split="bench", out=tmp / f"{variant}-{mode}", model=lm, mode=mode,
                     tasks=tasks, workers=1)  # fmt: skip
    run_wall, run_env = elapsed(), timer.total - env_before
    run_lm = sum(r.lm_latency_s for r in result.records)
    ms = 1000 / steps
    return [f"{variant} ({mode})", steps, calls / steps, (wall - lm_s - env_s) * ms, lm_s * ms, env_s * ms,
            (run_wall - run_lm - run_env) * ms]  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=48)
    args = parser.parse_args()
    tasks = make_tasks(args.episodes)
    with tempfile.TemporaryDirectory() as tmp:
        rows = [measure(v, m, tasks, Path(tmp)) for v, m in CASES]
    header = ["variant", "steps", "calls/step", "framework ms/step", "LM-path ms/step", "env ms/step",
              "via evu.run ms/step"]  # fmt: skip
    print_table("framework overhead per env step, light env, instant scripted LM", header, rows)
    print(
        "\nframework = wall - LM calls - env; LM-path = time inside DSPy's LM call for an instant LM;"
        "\nvia evu.run adds the thread pool, the run directory and an fsync per episode"
    )


if __name__ == "__main__":
    main()
