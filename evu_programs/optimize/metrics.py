"""Metrics for optimising agent programs: an episode's outcome as one number, and (for GEPA)
text feedback drawn from what happened in the episode."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import dspy

from evu_programs.program.agent import NO_ACTION_OBSERVATION
from evu_programs.program.context import NO_ACTION_YET
from evu_programs.records import StepRecord

__all__ = ["episode_metric", "episode_feedback", "gepa_metric", "step_of", "SUCCESS"]

#: What `episode_metric` gives a successful episode; every failure scores below 0.5.
SUCCESS = 1.0


def _score(pred: Any) -> float:
    return max(0.0, min(100.0, float(getattr(pred, "score", 0.0) or 0.0)))


def episode_metric(example: Any, pred: Any, trace: Any = None) -> float:
    """Success first, the env's score (0-100) as tie-breaker: (success + score/100) / 2.

    A success is 1.0, a failure lies in [0, 0.5), higher when it got further; use
    `metric_threshold=SUCCESS` where only successes may count (bootstrapped demos)."""
    return (float(bool(getattr(pred, "success", False))) + _score(pred) / 100.0) / 2.0


def _clip(text: str, n: int = 160) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= n else text[: n - 3] + "..."


def _step_notes(step: StepRecord) -> list[str]:
    notes = []
    if step.parse_error:
        notes.append(f"the reply could not be read in full ({step.parse_error})")
    if not step.action:
        notes.append("no action was written, so the turn was lost")
    elif not step.valid:
        notes.append(f"the env rejected the action {step.action!r}: {_clip(step.observation)}")
    verification = step.fields.get("verification", "")
    if "contradicted" in verification.lower():
        notes.append(f"the verification said the expectation was contradicted: {_clip(verification)}")
    return notes


def episode_feedback(pred: Any) -> str:
    """What went right and wrong over a whole episode, in a few lines."""
    steps: Sequence[StepRecord] = getattr(pred, "trajectory", None) or []
    success, score = bool(getattr(pred, "success", False)), _score(pred)
    lines = [
        f"The episode {'succeeded' if success else 'failed'} with score {score:.0f}/100 "
        f"after {len(steps)} steps."
    ]
    if not success and steps and not steps[-1].done:
        lines.append("The step limit was reached before the task was done.")
    elif not success and steps and steps[-1].done:
        lines.append(f"The episode ended without completing the task: {_clip(steps[-1].observation)}")
    invalid = [s for s in steps if s.action and not s.valid]
    missing = [s for s in steps if not s.action or s.parse_error]
    contradicted = [s for s in steps if "contradicted" in s.fields.get("verification", "").lower()]
    if invalid:
        shown = "; ".join(f"step {s.t}: {s.action!r} -> {_clip(s.observation, 80)}" for s in invalid[:3])
        lines.append(f"{len(invalid)} actions were not accepted by the env ({shown}).")
    if missing:
        lines.append(
            f"{len(missing)} replies lacked a field (steps {', '.join(str(s.t) for s in missing[:5])})."
        )
    if contradicted:
        lines.append(
            "The verification reported a contradiction at steps "
            f"{', '.join(str(s.t) for s in contradicted[:5])}."
        )
    return "\n".join(lines)


def _as_dict(values: Any) -> dict[str, str]:
    items = values.items() if hasattr(values, "items") else []
    return {k: str(v or "").strip() for k, v in items}


def step_of(steps: Sequence[StepRecord], outputs: Any, inputs: Any = None) -> StepRecord | None:
    """The step of the episode a predictor call came from: its outputs are that step's parsed
    fields, and (to tell apart steps with the same outputs) its previous action and observation
    inputs are those of the step before. None when no step matches."""
    wrote, saw = _as_dict(outputs), _as_dict(inputs)
    if not wrote:
        return None
    found = [
        s for s in steps if all({**s.fields, "action": s.action}.get(k, "") == v for k, v in wrote.items())
    ]
    if len(found) <= 1:
        return found[0] if found else None

    def follows(step: StepRecord) -> bool:  # its inputs are what the step before left
        before = steps[step.t - 1]
        return (
            saw.get("previous_action", NO_ACTION_YET) == (before.action or NO_ACTION_YET)
            and saw.get("observation", before.observation) == before.observation
        )

    later = [s for s in found if s.t > 0 and follows(s)]
    return later[0] if later else found[0]


def gepa_metric(
    gold: Any, pred: Any, trace: Any = None, pred_name: str | None = None, pred_trace: Any = None
) -> dspy.Prediction:
    """GEPA's feedback metric: the episode score, and feedback for the step a predictor's trace
    came from (its rejected action, missing field or contradicted verification), then the episode."""
    score = episode_metric(gold, pred, trace)
    summary = episode_feedback(pred)
    if not pred_name or not pred_trace:
        return dspy.Prediction(score=score, feedback=summary)
    _, _, outputs = pred_trace[0]
    steps = getattr(pred, "trajectory", None) or []
    step = step_of(steps, outputs, pred_trace[0][1])
    if step is None:
        focus = f"The reply of '{pred_name}' shown here could not be matched to a step of the episode."
    else:
        notes = _step_notes(step)
        said = (
            ""
            if step.observation == NO_ACTION_OBSERVATION
            else f" The env answered: {_clip(step.observation)}"
        )
        focus = f"This reply of '{pred_name}' was step {step.t} of {len(steps)}." + (
            f" At this step {'; '.join(notes)}."
            if notes
            else f" Its action {step.action!r} was accepted." + said
        )
    return dspy.Prediction(score=score, feedback=f"{focus}\n{summary}")
