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
