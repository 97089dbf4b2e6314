"""Shared pieces of the viewer tests: what the fixture runs contain, and how they are scripted."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import evu_programs as evu
from evu_programs.prompting.labels import field_label
from evu_programs.records import EpisodeRecord, LMCall, StepRecord
from evu_programs.testing.scripted import ScriptedLM, requested_fields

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


def keep_shot(path: Path) -> None:
    target = os.environ.get("EVU_VIEW_SHOTS")
    if target:
        Path(target).mkdir(parents=True, exist_ok=True)
        shutil.copy(path, Path(target) / path.name)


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
