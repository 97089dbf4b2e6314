"""Benchmark 1: run throughput at 1, 4 and 16 workers against the ideal, 200 ms LM latency.

ideal wall time = LM calls x latency / workers (perfect overlap, zero framework and env time).
efficiency = ideal / measured. The mock server runs in its own process and is reached through
LiteLLM like a real provider; the light env isolates the runner, ScienceWorld is shown beside it
(its JVM starts and task loads are inside the measured time, as they are for a user).

    python benchmarks/perf/throughput.py [--latency 0.2] [--sw-workers 1,4]"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import _common  # noqa: F401 - sets paths and the LiteLLM env before dspy is imported
from _common import EnvTimer, TimedSpec, mock_lm, print_table, stopwatch, sw_available

import evu_programs as evu
from evu_programs.testing.lightenv import LIGHT_SPEC, make_tasks
from evu_programs.testing.mock_server import MockServer

#: Episodes per worker, the same at every worker count, so the end-of-run tail (workers idle
#: while the last episodes finish) weighs the same in each row.
EPISODES_PER_WORKER = 24
WORKERS = (1, 4, 16)


def measure(variant: str, spec, tasks, workers: int, lm, latency: float, out: Path, **kw) -> list:  # noqa: ANN001
    timer = EnvTimer()
    run = evu.run  # the runner is imported before the clock starts
    with stopwatch() as elapsed:
        result = run(variant, env=TimedSpec(spec, timer), split="bench", out=out, model=lm, tasks=tasks,
                     workers=workers, **kw)  # fmt: skip
    wall = elapsed()
    calls = sum(r.lm_calls for r in result.records)
    longest = max(r.lm_calls for r in result.records) * latency  # no schedule beats the longest episode
    ideal = calls * latency / workers
    errors = sum(r.error is not None for r in result.records)
    busy = sum(r.wall_time_s for r in result.records) / (workers * wall)  # < 1: idle workers (tail)
    per_call_ms = 1000 * sum(r.lm_latency_s for r in result.records) / calls  # as the LM call sees it
    fixed = (timer.seconds["start"] + timer.seconds["reset"]) / workers  # env start + task loads, per worker
    return [workers, len(tasks), calls, wall, ideal, ideal / wall, max(ideal, longest) / wall, fixed,
            ideal / (wall - fixed), busy, per_call_ms, errors]  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--latency", type=float, default=0.2)
    parser.add_argument("--variant", default="react")
    parser.add_argument("--engine", default="auto", help="DSPy LM engine: auto (DSPy's default) or litellm")
    parser.add_argument("--sw-workers", default="1,4", help="ScienceWorld worker counts ('' to skip)")
    parser.add_argument("--sw-episodes-per-worker", type=int, default=3)
    parser.add_argument("--sw-max-steps", type=int, default=10)
    args = parser.parse_args()
    header = ["workers", "episodes", "LM calls", "wall s", "ideal s", "ideal/wall", "bound/wall",
              "env fixed s", "ideal/(wall-fixed)", "busy", "ms/call", "errors"]  # fmt: skip
    with MockServer(latency=args.latency, process=True, max_seconds=1800) as server, \
            tempfile.TemporaryDirectory() as tmp:  # fmt: skip
        lm = mock_lm(server.api_base, cache=False, engine=args.engine)
        evu.run(args.variant, env=LIGHT_SPEC, split="bench", out=Path(tmp) / "warm", model=lm,
                tasks=make_tasks(2, 9000), workers=1)  # warm-up: imports, first connection  # fmt: skip
        rows = [measure(args.variant, LIGHT_SPEC, make_tasks(w * EPISODES_PER_WORKER), w, lm, args.latency,
                        Path(tmp) / f"light-{w}") for w in WORKERS]  # fmt: skip
        ms = args.latency * 1000
        title = f"throughput, light env, {args.variant}, {ms:.0f} ms latency, engine {args.engine}"
        print_table(title, header, rows)

        sw_workers = [int(w) for w in args.sw_workers.split(",") if w.strip()]
        if sw_workers and sw_available():
            sw_tasks = evu.tasks("scienceworld", "unseen")[::10]  # one variation per subtask
            sw_rows = []
            for w in sw_workers:
                tasks = sw_tasks[: w * args.sw_episodes_per_worker]
                sw_rows.append(measure(args.variant, evu.get_spec("scienceworld"), tasks, w, lm, args.latency,
                                       Path(tmp) / f"sw-{w}", max_steps=args.sw_max_steps))  # fmt: skip
            print_table(f"throughput, ScienceWorld (max {args.sw_max_steps} steps, JVM start and task load "
                        f"included), {args.variant}", header, sw_rows)  # fmt: skip
    print(
        "\nideal = LM calls x latency / workers; bound = max(ideal, longest episode's calls x latency);"
        "\nenv fixed = env starts (JVMs) + resets (task loads) per worker, which overlapping LM calls"
        " cannot hide;\nbusy = time workers spent in episodes / (workers x wall); ms/call = LM call time"
        " as DSPy sees it"
    )


if __name__ == "__main__":
    main()
