"""Benchmark: whole processes, 8 ten-step ScienceWorld episodes, 1000 ms provider: 4 workers vs 1.

Each row is a fresh Python process that does what `evu run --model openai/...` does, in its
order: imports, the task list, the envs' background start (where `evu.run` starts them, before
it builds the LM), the LM from a model string (the LiteLLM import), the run. The wall time is
the process's whole life, measured from outside. "on demand" rows skip the background start
(each env starts its JVM at its first reset), as the project did before. The env transition
cache is off: the rows play the same tasks, and the second would replay the first's steps.

    python benchmarks/perf/sw_processes.py [--latency 1.0] [--episodes 8]"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _common  # noqa: F401 - sets paths
from _common import load_note, print_table, sw_available

from evu_programs.testing.mock_server import MockServer


def child(args: argparse.Namespace) -> None:
    started = time.perf_counter()
    from _common import engine_starts, prestart

    import evu_programs as evu

    tasks = evu.tasks("scienceworld", "unseen")[::10][: args.episodes]
    spec = evu.get_spec("scienceworld")
    if args.prestart:
        prestart(spec, args.workers, tasks)
    imported = time.perf_counter()
    from evu_programs.lm.configure import make_lm

    lm = make_lm("openai/mock", api_base=args.api_base, api_key="mock", cache=False, num_retries=0)
    built = time.perf_counter()
    result = evu.run("react", env=spec, split="bench", out=args.out, model=lm, tasks=tasks,
                     workers=args.workers, max_steps=args.max_steps, env_cache=False)  # fmt: skip
    done = time.perf_counter()
    print(json.dumps({"imports": imported - started, "lm": built - imported, "run": done - built,
                      "calls": sum(r.lm_calls for r in result.records), "errors": result.errors,
                      "jvm_starts": engine_starts()}))  # fmt: skip


def one(workers: int, prestart: bool, args: argparse.Namespace, api_base: str, out: Path) -> list:
    cmd = [sys.executable, __file__, "--child", "--workers", str(workers), "--api-base", api_base,
           "--out", str(out), "--episodes", str(args.episodes),
           "--max-steps", str(args.max_steps)]  # fmt: skip
    cmd += ["--prestart"] if prestart else []
    begin = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, check=True, env=os.environ.copy())
    wall = time.perf_counter() - begin
    info = json.loads(done.stdout.strip().splitlines()[-1])
    ideal = info["calls"] * args.latency / workers
    return [("prestart" if prestart else "on demand"), workers, info["calls"], wall, info["imports"],
            info["lm"], info["run"], ideal, ideal / info["run"], info["jvm_starts"] or "-",
            info["errors"]]  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--latency", type=float, default=1.0)
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--max-steps", type=int, default=10)
    parser.add_argument("--modes", default="prestart,on demand")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--prestart", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--workers", type=int, default=1, help=argparse.SUPPRESS)
    parser.add_argument("--api-base", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args)
        return
    if not sw_available():
        raise SystemExit("ScienceWorld or Java is not installed")
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    rows, walls = [], {}
    print(load_note())
    with MockServer(latency=args.latency, process=True, max_seconds=1800) as server, \
            tempfile.TemporaryDirectory() as tmp:  # fmt: skip
        for mode in modes:
            for workers in (1, 4):
                row = one(workers, mode == "prestart", args, server.api_base, Path(tmp) / f"{mode}-{workers}")
                rows.append(row)
                walls[(mode, workers)] = row[3]
                print(load_note(), flush=True)
    header = ["engines", "workers", "LM calls", "process s", "imports s", "LM build s", "run s", "ideal s",
              "ideal/run", "JVM starts", "errors"]  # fmt: skip
    print_table(f"whole processes, {args.episodes} episodes of {args.max_steps} steps, react, "
                f"{args.latency * 1000:.0f} ms provider", header, rows)  # fmt: skip
    for mode in modes:
        print(f"{mode}: process wall, 4 workers vs 1 = {walls[(mode, 1)] / walls[(mode, 4)]:.2f}x")


if __name__ == "__main__":
    main()
