"""Fixture runs for the viewer: real ScienceWorld runs with a scripted LM, a hostile run, and a
synthetic 161 x 40 run; a headless Chromium that loads the pages."""

from __future__ import annotations

from pathlib import Path

import pytest
from view_dom import parse
from view_fixtures import DETOUR, DIVERGE_AT, SURPRISES, hostile_record, scripted

import evu_programs as evu
from evu_programs.testing.browser import Chromium, file_url
from evu_programs.testing.synthetic import synthetic_records, write_synthetic_run


@pytest.fixture(scope="session")
def chromium() -> Chromium:
    return Chromium()  # no chromium on PATH is an error here, not a skip: CI installs it


@pytest.fixture(scope="session")
def shots(tmp_path_factory) -> Path:
    """Where screenshots go; also copied to $EVU_VIEW_SHOTS when set, to look at them."""
    return tmp_path_factory.mktemp("shots")


@pytest.fixture(scope="session")
def view_tasks(sw_spec, sw_engine):
    """Two find-plant tasks and their gold paths."""
    tasks = [t for t in sw_spec.tasks("unseen") if t.name == "find-plant"][:2]
    return [(t, sw_engine.expert_actions(t)) for t in tasks]


@pytest.fixture(scope="session")
def real_runs(sw_spec, view_tasks, tmp_path_factory) -> dict[str, Path]:
    """`react` (with a detour on the first task) and `react+evu` (with scripted surprises), real engine."""
    root = tmp_path_factory.mktemp("runs")
    out = {}
    for variant in ("react", "react+evu"):
        out[variant] = root / variant
        for k, (_, gold) in enumerate(view_tasks):
            actions = (
                gold[:DIVERGE_AT] + DETOUR + gold[DIVERGE_AT:] if variant == "react" and k == 0 else gold
            )
            lm = scripted(actions, SURPRISES if variant == "react+evu" else None)
            chosen = [t for t, _ in view_tasks[: k + 1]]
            evu.run(variant, env=sw_spec, tasks=chosen, out=out[variant], model=lm, resume=k > 0)
    return out


@pytest.fixture(scope="session")
def hostile_run(tmp_path_factory) -> Path:
    return write_synthetic_run(tmp_path_factory.mktemp("hostile") / "run", [hostile_record()], env="light")


@pytest.fixture(scope="session")
def big_run(sw_spec, tmp_path_factory) -> Path:
    """161 unseen tasks x 40 steps, synthetic react+evu episodes in the real task list."""
    tasks = sw_spec.tasks("unseen")
    assert len(tasks) == 161
    return write_synthetic_run(
        tmp_path_factory.mktemp("big") / "react+evu", synthetic_records(tasks, steps=40)
    )


@pytest.fixture(scope="session")
def load(chromium):
    """load(html_file, fragment) -> the parsed DOM Chromium holds after the page ran."""
    return lambda path, fragment="": parse(chromium.dump_dom(file_url(path, fragment)))
