"""The tests that kill, time out or poll, run round after round: to be started beside a CPU-heavy
job (a training, a benchmark), where a timing assumption or a race shows itself.

Each round is one `python -m pytest -q` of the files below in a fresh process; one line a round
(the round, pytest's exit code and summary line, seconds, the 1/5/15-minute load average) is
printed and appended to `--log`, and a rerun with the same `--log` goes on after its last round.
The exit code is 1 when any round failed. A failed round's whole output is kept beside the log
(`<log>.round-N.txt`).

    python benchmarks/kill_rounds.py [--rounds 20] [--log kill_rounds.log] [-- extra pytest args]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Ray's actor kills and the driver's SIGKILL, the embedded server's child process, saved slots,
# a JVM that dies under shared engines, the evu run kill rounds, the executors' early starts
FILES = (
    "tests/reliability/test_kills.py",
    "tests/reliability/test_env_death.py",
    "tests/ray/test_ray_backend.py",
    "tests/lm/test_server_process.py",
    "tests/lm/test_local_slots.py",
    "tests/envs/test_scienceworld_shared_jvm.py",
    "tests/runs/test_executors.py",
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--log", type=Path, default=Path("kill_rounds.log"))
    parser.add_argument("pytest_args", nargs="*", help="after --: more pytest arguments")
    args = parser.parse_args()
    done = len(args.log.read_text().splitlines()) if args.log.is_file() else 0
    failed = 0
    for r in range(done + 1, args.rounds + 1):
        started = time.perf_counter()
        got = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *FILES,
                              *args.pytest_args], cwd=ROOT, capture_output=True, text=True)  # fmt: skip
        lines = got.stdout.strip().splitlines()
        load = " ".join(f"{x:.2f}" for x in os.getloadavg())
        line = (f"round {r}: exit {got.returncode}, {lines[-1] if lines else 'no output'}, "
                f"{time.perf_counter() - started:.0f} s, load average {load}")  # fmt: skip
        if got.returncode != 0:
            failed += 1
            Path(f"{args.log}.round-{r}.txt").write_text(got.stdout + got.stderr)
        with args.log.open("a") as handle:
            handle.write(line + "\n")
        print(line, flush=True)
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
