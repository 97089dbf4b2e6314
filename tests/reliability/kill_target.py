"""A run the kill test SIGKILLs at random moments: 12 light-env episodes against a slow mock."""

from __future__ import annotations

import sys

import evu_programs as evu
from evu_programs.lm.configure import make_lm
from evu_programs.testing.lightenv import LIGHT_SPEC, make_tasks

TASKS = make_tasks(12)

if __name__ == "__main__":
    api_base, out = sys.argv[1], sys.argv[2]
    lm = make_lm("openai/mock", api_base=api_base, api_key="mock", retries=0, timeout=10, cache=False)
    result = evu.run("react", LIGHT_SPEC, out=out, model=lm, tasks=TASKS, workers=3, max_steps=4,
                     resume=True)  # fmt: skip
    sys.exit(1 if result.errors else 0)
