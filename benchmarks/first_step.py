"""What a new user waits for: the README's first command, timed from the process start.

Runs `evu run --env scienceworld --variant react+evu --split unseen --limit 1 --max-steps 5` (the
embedded model, its default `actions` constraint) in a fresh process with a fresh DSPy cache, reads
its stderr line by line (each phase and each step is one line when stderr is not a terminal) and
prints when each phase started, when the first step ended, and the steady seconds per step after it.

    python benchmarks/first_step.py [--max-steps 5] [--rounds 1]

The load average is printed with the figures: on 2 shared cores it moves them a lot."""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def one_round(max_steps: int) -> dict[str, float | list[float]]:
    with tempfile.TemporaryDirectory() as tmp:
        command = [sys.executable, "-m", "evu_programs", "run", "--env", "scienceworld",
                   "--variant", "react+evu", "--split", "unseen", "--limit", "1",
                   "--max-steps", str(max_steps), "--out", f"{tmp}/run",
                   "--cache-dir", f"{tmp}/cache"]  # fmt: skip
        started = time.perf_counter()
        proc = subprocess.Popen(command, cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        phases: dict[str, float] = {}
        steps: list[float] = []
        assert proc.stderr is not None
        for line in proc.stderr:
            now = time.perf_counter() - started
            if line.startswith("evu: "):
                phases[line[5:].strip()] = now
            elif ": step " in line:
                steps.append(now)
        proc.wait()
        if proc.returncode != 0:
            raise SystemExit(f"the run failed with exit code {proc.returncode}")
        return {
            "total": time.perf_counter() - started,
            "steps": steps,
            **{f"phase: {k}": v for k, v in phases.items()},
        }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-steps", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=1)
    args = parser.parse_args()
    for r in range(args.rounds):
        load = os.getloadavg()[0]
        got = one_round(args.max_steps)
        steps = got.pop("steps")
        total = got.pop("total")
        print(f"round {r + 1} (load average {load:.1f} on {os.cpu_count()} cores)")
        for name, at in got.items():
            print(f"  {at:6.1f} s  {name}")
        if steps:
            gaps = [b - a for a, b in zip(steps, steps[1:], strict=False)]
            print(f"  {steps[0]:6.1f} s  first step done (from process start)")
            if gaps:
                print(f"  steady: {statistics.mean(gaps):.2f} s/step over {len(gaps)} steps after the first")
        print(f"  {total:6.1f} s  process ended")


if __name__ == "__main__":
    main()
