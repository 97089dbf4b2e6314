"""Belief interventions: what the agent writes about the world before it acts.

Estimate -> Verify -> Update is the paper's EVU; the others are its comparison points
(direct belief, observation-based belief, ReflAct reflection, VAGEN look-ahead)."""

import dspy


class Estimate(dspy.Signature):
    """Before looking at the new observation, say what the previous action should have done,
    judging only from the belief held before it and the action itself."""

    expectation: str = dspy.OutputField(
        desc="The outcome the previous action was expected to produce: where the agent would be, "
        "what it would hold, and which objects would change."
    )


class Verify(dspy.Signature):
    """Compare the expectation with what the environment actually reported."""

    verification: str = dspy.OutputField(
        desc="Start with 'confirmed' if the observation matches the expectation or 'contradicted' if "
        "it does not, then name exactly what differs (a surprise is a signal to revise the belief)."
    )


class Update(dspy.Signature):
    """Rewrite the belief state from the previous belief, the action, the observation, the
    expectation and the verification, keeping only what matters for the goal."""

    belief_state: str = dspy.OutputField(
        desc="The agent's current location, what it is holding, and the known status of each "
        "goal-relevant object; drop anything irrelevant and anything the observation disproved."
    )


class DirectBelief(dspy.Signature):
    """Write the current belief state directly from the previous belief and the new observation."""

    belief_state: str = dspy.OutputField(
        desc="The agent's current location, what it is holding, and the known status of each "
        "goal-relevant object."
    )


class RestateObservation(dspy.Signature):
    """Restate the latest observation in your own words before forming a belief."""

    restated_observation: str = dspy.OutputField(
        desc="A faithful, short restatement of what the environment just reported."
    )


class Reflect(dspy.Signature):
    """Reflect on progress toward the goal."""

    reflection: str = dspy.OutputField(
        desc="What has been achieved so far relative to the goal and what still remains to be done."
    )


class LookAhead(dspy.Signature):
    """Describe the present state, consider one candidate action, and predict its result."""

    current_state: str = dspy.OutputField(desc="The present state of the agent and the relevant objects.")
    hypothetical_action: str = dspy.OutputField(desc="One action worth considering next.")
    predicted_state: str = dspy.OutputField(desc="The state expected if that action were taken.")
