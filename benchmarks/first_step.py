"""What a new user waits for: the README's first command, timed from the process start.

Runs `evu run --env scienceworld --variant react+evu --max-steps 5` on one unseen task (the
embedded model, its default `actions` constraint) in a fresh process, reads its stderr line by
line (each phase and each step is one line when stderr is not a terminal) and prints when each
phase started, when the first step ended, and the steady seconds per step after it.

Each round has two modes, one after the other:

- cold: a fresh cache dir, the unseen split's first task: nothing cached, the instructions'
  prefix is processed (and its slot saved in the cache dir);
- warm: the same cache dir, the split's second task: no completion is cached, but the
  instructions' slot is restored from the cache dir instead of processed.

    python benchmarks/first_step.py [--max-steps 5] [--rounds 1] [--modes cold,warm]

The load average is printed beside every figure (the 1-minute one, before and after each run):
on 2 shared cores it moves them a lot, so compare cold with warm within one round."""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODES = ("cold", "warm")


def split_files(folder: Path) -> dict[str, Path]:
    """One split file per mode: the unseen split's first task (cold) and its second (warm)."""
    import evu_programs as evu

    tasks = evu.tasks("scienceworld", split="unseen")[:2]
    files = {}
    for mode, task in zip(MODES, tasks, strict=True):
        files[mode] = folder / f"{mode}.json"
        files[mode].write_text(json.dumps([[task.name, task.variation]]))
    return files


def one_run(split_file: Path, cache: Path, out: Path, max_steps: int) -> dict[str, float | list[float]]:
    """One `evu run` in a fresh process: when each phase line and each step line came."""
    command = [sys.executable, "-m", "evu_programs", "run", "--env", "scienceworld",
               "--variant", "react+evu", "--split", "unseen", "--split-file", str(split_file),
               "--max-steps", str(max_steps), "--out", str(out), "--cache-dir", str(cache)]  # fmt: skip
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


def report(
    mode: str, got: dict[str, float | list[float]], loads: tuple[float, float], slots: int
) -> float | None:
    """Print one run's figures; its first step's time (None when it played no step)."""
    steps = got.pop("steps")
    total = got.pop("total")
    assert isinstance(steps, list) and isinstance(total, float)
    print(f"  {mode} (load average {loads[0]:.1f} before, {loads[1]:.1f} after, on {os.cpu_count()} cores; "
          f"slot files in the cache dir before the run: {slots})")  # fmt: skip
    for name, at in got.items():
        print(f"    {at:6.1f} s  {name}")
    if steps:
        gaps = [b - a for a, b in zip(steps, steps[1:], strict=False)]
        print(f"    {steps[0]:6.1f} s  first step done (from process start)")
        if gaps:
            print(f"    steady: {statistics.mean(gaps):.2f} s/step over {len(gaps)} steps after the first")
    print(f"    {total:6.1f} s  process ended")
    return steps[0] if steps else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-steps", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument(
        "--modes", default="cold,warm", help="cold, warm or both (warm follows cold in a round)"
    )
    args = parser.parse_args()
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    if not modes or any(m not in MODES for m in modes):
        raise SystemExit(f"--modes: give cold, warm or cold,warm (got {args.modes!r})")
    with tempfile.TemporaryDirectory() as tmp:
        files = split_files(Path(tmp))
        for r in range(args.rounds):
            print(f"round {r + 1}")
            cache = Path(tmp) / f"cache{r}"
            if "warm" in modes and "cold" not in modes:  # the cache a cold run would leave, made first
                one_run(files["cold"], cache, Path(tmp) / f"prep{r}", 1)
            first: dict[str, float | None] = {}
            for mode in modes:
                slots = len(list((cache / "slots").glob("*.bin")))
                before = os.getloadavg()[0]
                got = one_run(files[mode], cache, Path(tmp) / f"run{r}-{mode}", args.max_steps)
                first[mode] = report(mode, got, (before, os.getloadavg()[0]), slots)
            cold, warm = first.get("cold"), first.get("warm")
            if cold and warm:
                print(f"  first step, warm / cold: {warm / cold:.2f} ({warm:.1f} s / {cold:.1f} s)")


if __name__ == "__main__":
    main()
