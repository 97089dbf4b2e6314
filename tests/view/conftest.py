"""Fixture runs for the viewer: real ScienceWorld runs with a scripted LM, a hostile run, and a
synthetic 161 x 40 run; a headless Chromium that loads the pages."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from view_dom import parse

import evu_programs as evu
from evu_programs.prompting.labels import field_label
from evu_programs.records import EpisodeRecord, LMCall, StepRecord
from evu_programs.testing.browser import Chromium, file_url
from evu_programs.testing.scripted import ScriptedLM, requested_fields
from evu_programs.testing.synthetic import synthetic_records, write_synthetic_run

#: The react run inserts these two moves before gold step 3 (index 2): a harmless look, then a
#: command the engine rejects. Neither changes the state, so the gold path still solves the task.
DETOUR = ["look around", "fly to the moon"]
DIVERGE_AT = 2
#: In the react+evu run, the verification at these steps reports a contradiction; the belief after
#: it is left unchanged ("stale") or rewritten ("changed").
SURPRISES = {3: "stale", 6: "changed"}
PAYLOAD = "<script>document.body.dataset.pwned='completion'</script>"
BREAKOUT = "</script><script>document.body.dataset.pwned='field'</script>"
IMG = "<img src=x onerror=\"document.body.dataset.pwned='img'\">"


def scripted(actions: list[str], surprises: dict[int, str] | None = None) -> ScriptedLM:
    """Answers each requested field with text naming its turn; the action is the next in `actions`."""
    queue, turn = list(actions), [0]
    surprises = surprises or {}

    def respond(messages):
        t = turn[0]
        turn[0] += 1
        lines = []
        for name in requested_fields(messages):
            if name == "action":
                value = queue.pop(0) if queue else "look around"
            elif name == "verification":
                value = (
                    f"contradicted: turn {t} did not go as expected"
                    if t in surprises
                    else f"confirmed at {t}"
                )
            elif name == "belief_state":
                value = f"belief at turn {t - 1 if surprises.get(t) == 'stale' else t}"
            else:
                value = f"{name} at turn {t}"
            lines.append(f"{field_label(name)}: {value}")
        return "\n".join(lines)

    return ScriptedLM(respond)


@pytest.fixture(scope="session")
def chromium() -> Chromium:
    return Chromium()  # no chromium on PATH is an error here, not a skip: CI installs it


@pytest.fixture(scope="session")
def shots(tmp_path_factory) -> Path:
    """Where screenshots go; also copied to $EVU_VIEW_SHOTS when set, to look at them."""
    return tmp_path_factory.mktemp("shots")


def keep_shot(path: Path) -> None:
    target = os.environ.get("EVU_VIEW_SHOTS")
    if target:
        Path(target).mkdir(parents=True, exist_ok=True)
        shutil.copy(path, Path(target) / path.name)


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


def hostile_record() -> EpisodeRecord:
    """One episode whose texts try to inject markup and script at every place the page shows."""
    task = evu.Task(id="light/<b>bold</b>/0", env="light", name="<b>bold</b>", task_type="<i>type</i>")
    call = LMCall(
        step="decide",
        messages=[{"role": "system", "content": f"system {BREAKOUT}"}, {"role": "user", "content": IMG}],
        completion=f"Thought: {PAYLOAD}\nAction: look",
        prompt_tokens=7,
        completion_tokens=3,
    )
    step = StepRecord(
        t=0,
        fields={"thought": PAYLOAD, "belief_state": BREAKOUT},
        action=f"look {IMG}",
        valid=False,
        observation=IMG,
        calls=[call],
    )
    return EpisodeRecord(
        episode_id=task.id,
        task=task,
        variant="react",
        mode="fused",
        model="<u>m</u>",
        goal=PAYLOAD,
        steps=1,
        invalid_actions=1,
        error=f"boom {PAYLOAD}",
        trajectory=[step],
    )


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
