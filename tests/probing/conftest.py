"""Run directories played by the scripted LM on real ScienceWorld, with known neglect steps."""

from __future__ import annotations

import pytest

import evu_programs as evu
from evu_programs.testing.scripted import ScriptedLM, gold_responder

#: find-plant starts in the art studio holding an orange; a bowl is on the table there.
#: t=1 repeats a pick-up that worked (effect-repeat), t=3 repeats a rejected move (rejected-repeat).
SCRIPT = ["pick up bowl", "pick up bowl", "go to narnia", "go to narnia", "go to hallway"]


@pytest.fixture(scope="session")
def sw_task(sw_spec):
    return next(t for t in sw_spec.tasks("unseen") if t.name == "find-plant")


@pytest.fixture(scope="session")
def scripted_runs(sw_spec, sw_task, tmp_path_factory):
    """{(variant, mode): run directory} for react and react+evu, fused, and react+evu chained."""
    root = tmp_path_factory.mktemp("runs")
    out = {}
    for variant, mode in [("react", "fused"), ("react+evu", "fused"), ("react+evu", "chained")]:
        path = root / f"{variant}-{mode}"
        evu.run(
            variant,
            env=sw_spec,
            tasks=[sw_task],
            out=path,
            mode=mode,
            max_steps=len(SCRIPT),
            model=ScriptedLM(gold_responder(SCRIPT)),
        )
        out[(variant, mode)] = path
    return out
