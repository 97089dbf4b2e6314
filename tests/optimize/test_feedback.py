"""The episode metric and GEPA's feedback, on fixture trajectories (no env, no LM)."""

from __future__ import annotations

import dspy

from evu_programs.optimize.metrics import episode_feedback, episode_metric, gepa_metric, step_of
from evu_programs.program.agent import NO_ACTION_OBSERVATION
from evu_programs.records import StepRecord


def _pred(steps, success=False, score=0.0):
    return dspy.Prediction(success=success, score=score, steps=len(steps), trajectory=steps)


STEPS = [
    StepRecord(
        t=0, fields={"thought": "look first"}, action="look around", valid=True, observation="A room."
    ),
    StepRecord(
        t=1,
        fields={"thought": "grab it", "verification": "contradicted: the door was closed"},
        action="pick up door",
        valid=False,
        observation="You can't pick that up.",
    ),
    StepRecord(
        t=2,
        fields={"thought": ""},
        action="",
        parse_error="missing: action",
        observation=NO_ACTION_OBSERVATION,
    ),
    StepRecord(
        t=3, fields={"thought": "look first"}, action="look around", valid=True, observation="A room."
    ),
]


def test_metric_orders_success_above_every_failure():
    assert episode_metric(None, _pred(STEPS, True, 100)) == 1.0
    assert episode_metric(None, _pred(STEPS, False, 99)) < 0.5
    assert episode_metric(None, _pred(STEPS, False, 40)) > episode_metric(None, _pred(STEPS, False, 10))
    assert episode_metric(None, _pred(STEPS, False, -100)) == 0.0


def test_episode_feedback_names_what_went_wrong():
    text = episode_feedback(_pred(STEPS, False, 25))
    assert "failed with score 25/100 after 4 steps" in text
    assert "step limit was reached" in text
    assert "step 1: 'pick up door' -> You can't pick that up." in text
    assert "lacked a field (steps 2)" in text
    assert "contradiction at steps 1" in text


def test_feedback_points_at_the_step_the_trace_came_from():
    pred = _pred(STEPS, False, 25)
    rejected = gepa_metric(
        None, pred, None, "decide", [(None, {}, {"thought": "grab it", "action": "pick up door"})]
    )
    assert rejected.score == episode_metric(None, pred)
    first = rejected.feedback.splitlines()[0]
    assert "step 1 of 4" in first and "rejected the action 'pick up door'" in first
    assert "contradicted" in first
    missing = gepa_metric(None, pred, None, "decide", [(None, {}, {"thought": "", "action": ""})])
    assert "step 2 of 4" in missing.feedback and "no action was written" in missing.feedback
    # the same outputs at steps 0 and 3: the inputs (previous action, observation) tell them apart
    later = {"previous_action": "none", "observation": NO_ACTION_OBSERVATION}
    assert step_of(STEPS, {"thought": "look first", "action": "look around"}, later).t == 3
    assert (
        step_of(
            STEPS,
            {"thought": "look first", "action": "look around"},
            {"previous_action": "none", "observation": "The start."},
        ).t
        == 0
    )
    unmatched = gepa_metric(None, pred, None, "act", [(None, {}, {"action": "jump"})])
    assert "could not be matched" in unmatched.feedback
    assert gepa_metric(None, pred).feedback == episode_feedback(pred)
