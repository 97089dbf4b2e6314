"""The length-matched control's one step: a field of neutral text that says nothing about the
state, so a trained arm can be given EVU's target length without EVU's content."""

import dspy

__all__ = ["Filler"]


class Filler(dspy.Signature):
    """Write the fixed neutral note; it is not about the task or the environment."""

    filler: str = dspy.OutputField(
        desc="A neutral note of fixed wording that states nothing about the environment, the "
        "goal or the agent."
    )
