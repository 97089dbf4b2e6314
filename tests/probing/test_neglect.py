"""Neglect detection on fixture trajectories."""

from __future__ import annotations

import pytest

from evu_programs.envs.base import Task
from evu_programs.probing.neglect import find_cases, neglect_kind
from evu_programs.records import EpisodeRecord, StepRecord

TASK = Task(id="light/x/0", env="light", name="x")


def _episode(steps: list[tuple[str, bool]], episode_id: str = "e1") -> EpisodeRecord:
    trajectory = [StepRecord(t=i, action=a, valid=v, observation=f"o{i}") for i, (a, v) in enumerate(steps)]
    return EpisodeRecord(
        episode_id=episode_id, task=TASK, variant="react", mode="fused", trajectory=trajectory
    )


def _step(action: str, valid: bool) -> StepRecord:
    return StepRecord(t=0, action=action, valid=valid)


@pytest.mark.parametrize(
    ("before", "now", "kind"),
    [
        (("open door", False), ("Open  Door", False), "rejected-repeat"),  # case and spacing folded
        (("open door", True), ("open door", True), "effect-repeat"),
        (("pick up apple", True), ("pick up apple", False), "effect-repeat"),
        (("go to kitchen", False), ("pick up knife", False), "failed-then-proceeded"),
        (("look around", True), ("look around", True), None),  # looking twice changes nothing
        (("examine apple", True), ("examine apple", True), None),
        (("go to kitchen", False), ("open door to kitchen", True), None),  # it read the failure and adapted
        (("go to kitchen", True), ("pick up knife", True), None),
        (("", False), ("", False), None),  # no action parsed: nothing to compare
    ],
)
def test_the_rule(before, now, kind):
    assert neglect_kind(_step(*before), _step(*now)) == kind


def test_cases_in_episode_order_and_all_steps_mode():
    first = _episode([("go to hall", True), ("open box", False), ("open box", False), ("look around", True)])
    second = _episode([("take cup", True), ("take cup", True)], "e2")
    cases = find_cases([first, second])
    assert [(c.episode_id, c.t, c.kind) for c in cases] == [
        ("e1", 2, "rejected-repeat"),
        ("e2", 1, "effect-repeat"),
    ]
    every = find_cases([first, second], "all")
    assert [(c.episode_id, c.t) for c in every] == [("e1", 1), ("e1", 2), ("e1", 3), ("e2", 1)]
    assert [c.kind for c in every] == ["step", "rejected-repeat", "step", "effect-repeat"]
    with pytest.raises(ValueError, match="neglect"):
        find_cases([first], "some")


def test_a_case_cap_samples_every_episode():
    from evu_programs.probing.neglect import Case
    from evu_programs.probing.run import _spread

    found = [Case(episode_id=e, t=t, kind="step") for e in "ab" for t in range(1, 5)]
    found.append(Case(episode_id="c", t=1, kind="step"))
    assert [(c.episode_id, c.t) for c in _spread(found, 4)] == [("a", 1), ("a", 2), ("b", 1), ("c", 1)]
    assert _spread(found, None) == found and _spread(found, 20) == found
