"""Base policies: the steps that choose the action (NoThinking, ReAct, Plan-and-Act)."""

import dspy


class Think(dspy.Signature):
    """Reason briefly about what to do next."""

    thought: str = dspy.OutputField(desc="A short line of reasoning about the next move.")


class Plan(dspy.Signature):
    """At the start of the episode, lay out the steps that should reach the goal."""

    plan: str = dspy.OutputField(desc="A numbered sequence of high-level steps toward the goal, on one line.")


class Act(dspy.Signature):
    """Choose the next action."""

    action: str = dspy.OutputField(
        desc="Exactly one action, written as the environment expects it, with no other text."
    )


class InternalState(dspy.Signature):
    """Rewrite your one internal state from the previous one and the new observation: it is all
    you will remember of this episode, so fold in what the observation taught you and decide
    what comes next. No earlier turns are shown."""

    internal_state: str = dspy.OutputField(
        desc="A compact note that merges memory and reasoning: where you are, what you hold, what "
        "you have found and where, what is already done, and the next move with its reason."
    )
