"""Trivial belief writers: the memoryless beliefs a model's stated belief has to beat.

Each writer sees what the agent had at step t (the `Moment`s up to now, the last one being now,
and the actions taken before it) and writes a belief text in the fact format of
`evu_programs.envs.facts`. Its text is parsed and scored exactly like a model's (see
`check.score_run`), on the model's own trajectory, so a writer's figures sit beside the
model's in one table:

- `last observation`: what the last observation shows and nothing else: of the facts the agent
  could know now (the annotator's belief), those about a thing the observation names (where the
  agent is when it names the place, what it holds when it names the object);
- `last go-to + taken`: `at:` the place of the last move action and `holding:` the object of
  the last take action (or nothing), read from the action texts alone (`EnvFacts.expected`),
  whether or not the env accepted them;
- `constant`: the first step's belief (what could be known at the start), never updated."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from evu_programs.envs.facts import AGENT, TASK, EnvFacts, Fact, format_belief, named_in
from evu_programs.export.grounded.tracker import Moment

__all__ = ["BeliefWriter", "BASELINES", "last_observation", "last_goto_and_taken", "constant"]

#: (the Moments up to now, the actions taken before now, the env's facts) -> a belief text.
BeliefWriter = Callable[[Sequence[Moment], Sequence[str], EnvFacts], str]


def _named(fact: Fact, shown: set[str]) -> bool:
    if fact.subject == AGENT:
        return fact.value.lower() in shown
    if fact.subject == TASK:
        return False
    return fact.subject.lower() in shown


def last_observation(moments: Sequence[Moment], actions: Sequence[str], facts: EnvFacts) -> str:
    """The facts the last observation shows (see the module docstring)."""
    now = moments[-1]
    names = {o.name for o in now.truth.objects} | ({now.truth.location} if now.truth.location else set())
    shown = {n.lower() for n in named_in(now.observation, names)}
    return format_belief(f for f in now.belief if _named(f, shown))


def last_goto_and_taken(moments: Sequence[Moment], actions: Sequence[str], facts: EnvFacts) -> str:
    """`at:` the last move's place, `holding:` the last take's object (see the module docstring)."""
    at, held = None, None
    for action, before in zip(actions, moments, strict=False):
        for fact in facts.expected(action, before.known):
            if fact.subject == AGENT and fact.key == "at":
                at = fact.value
            elif fact.subject == AGENT and fact.key == "holding":
                held = fact.value
    stated = [Fact(AGENT, "at", at)] if at else []
    return format_belief([*stated, Fact(AGENT, "holding", held or "nothing")])


def constant(moments: Sequence[Moment], actions: Sequence[str], facts: EnvFacts) -> str:
    """The first step's belief, at every step."""
    return format_belief(moments[0].belief)


#: The baselines every model belief is compared with, by name (the order of the report).
BASELINES: dict[str, BeliefWriter] = {
    "last observation": last_observation,
    "last go-to + taken": last_goto_and_taken,
    "constant": constant,
}
