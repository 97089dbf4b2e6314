"""What the agent knows when it decides a step: the input fields every step may read.

A composition picks the subset it needs (for example `previous_belief` only when the
variant keeps a belief state); the descriptions below are what the model is told."""

import dspy


class TurnContext(dspy.Signature):
    """The information available at the start of an environment step."""

    goal: str = dspy.InputField(desc="The task the agent must complete in this environment.")
    history: str = dspy.InputField(
        desc="The most recent earlier turns, oldest first (only actions when a belief state is kept)."
    )
    previous_action: str = dspy.InputField(
        desc="The action taken at the previous step ('none' at the start)."
    )
    previous_belief: str = dspy.InputField(
        desc="The belief state written at the previous step ('none yet' at the start)."
    )
    previous_internal_state: str = dspy.InputField(
        desc="The internal state written at the previous step, all that is kept of the episode "
        "('none yet' at the start)."
    )
    plan: str = dspy.InputField(desc="The plan written at the first step.")
    valid_actions: str = dspy.InputField(desc="The actions the environment accepts now, one per line.")
    observation: str = dspy.InputField(desc="What the environment reported after the previous action.")


CONTEXT_FIELDS: tuple[str, ...] = tuple(TurnContext.input_fields)
