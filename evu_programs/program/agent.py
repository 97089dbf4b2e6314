"""`EvuProgram`: a variant composed into a `dspy.Module` that plays one episode per call."""

from __future__ import annotations

import weakref
from typing import Any, Literal

import dspy
from dspy.utils.exceptions import AdapterParseError

from evu_programs.envs.base import EnvSpec, StepResult, Task, TextEnv
from evu_programs.errors import EvuError, UnknownNameError
from evu_programs.lm.meter import CallMeter
from evu_programs.program.compose import chain, context_fields, fuse
from evu_programs.program.context import ContextPolicy, Turn
from evu_programs.program.envpool import EnvPool
from evu_programs.program.variants import Variant
from evu_programs.prompting.adapter import make_adapter
from evu_programs.prompting.templates import render
from evu_programs.records import StepRecord

__all__ = ["EvuProgram", "MODES", "CONSTRAINTS", "NO_ACTION_OBSERVATION"]

MODES = ("fused", "chained")
CONSTRAINTS = ("none", "format", "actions")
NO_ACTION_OBSERVATION = "No action could be read from your reply. Write one line starting with 'Action:'."


class EvuProgram(dspy.Module):
    """Plays `task` with `variant` on env `spec`; returns success, score and the trajectory.

    Binds no LM: it uses the LM configured in DSPy. Each call leases its own env from a pool,
    so one instance can run episodes in several threads."""

    def __init__(
        self,
        variant: Variant,
        spec: EnvSpec,
        mode: Literal["fused", "chained"] = "fused",
        history: int | None = None,
        strict_estimate: bool = True,
        max_steps: int | None = None,
        adapter: str = "text",
        constrain: str = "none",
        env_options: dict[str, Any] | None = None,
    ):
        super().__init__()
        if mode not in MODES:
            raise UnknownNameError("mode", mode, MODES)
        if constrain not in CONSTRAINTS:
            raise UnknownNameError("constraint", constrain, CONSTRAINTS)
        if constrain != "none" and adapter != "text":
            raise EvuError(f"--constrain {constrain} needs the text adapter (the grammar is labelled text)")
        if max_steps is not None and max_steps < 1:
            raise EvuError("max_steps must be at least 1")
        self.variant, self.spec, self.mode = variant, spec, mode
        self.max_steps, self.constrain, self.adapter_name = max_steps, constrain, adapter
        self.adapter = make_adapter(adapter)
        self.context = ContextPolicy(variant.keeps_belief, history, variant.base_fields[:-1])
        self.instructions = render(
            f"{spec.name}/instructions.jinja",
            action_templates=spec.action_templates(),
            **spec.template_context(),
        )
        lists = spec.lists_valid_actions
        if mode == "fused":
            later = context_fields(variant.keeps_belief, variant.plans, first=False, lists_actions=lists)
            self.decide = dspy.Predict(fuse(variant.steps_at(False), later, self.instructions, "Decide"))
            if variant.plans:
                first = context_fields(variant.keeps_belief, True, first=True, lists_actions=lists)
                self.decide_first = dspy.Predict(fuse(variant.steps, first, self.instructions, "DecideFirst"))
        else:
            inputs = context_fields(variant.keeps_belief, False, first=True, lists_actions=lists)
            for step, signature in zip(
                variant.steps, chain(variant.steps, inputs, self.instructions, strict_estimate), strict=True
            ):
                if hasattr(self, step.name):
                    raise EvuError(f"step name {step.name!r} clashes with a program attribute")
                setattr(self, step.name, dspy.Predict(signature))
        self._envs = EnvPool.for_spec(spec, env_options)  # envs kept across programs (envpool.KEEPER)
        weakref.finalize(self, self._envs.close)  # at garbage collection or at exit

    # -- one decision -------------------------------------------------------------------------
    def _calls_at(self, t: int) -> list[tuple[str, dspy.Predict]]:
        if self.mode == "fused":
            name = "decide_first" if t == 0 and self.variant.plans else "decide"
            return [(name, getattr(self, name))]
        return [(s.name, getattr(self, s.name)) for s in self.variant.steps_at(t == 0)]

    def _lm_kwargs(self, predictor: dspy.Predict, valid: list[str] | None) -> dict[str, Any]:
        if self.constrain == "none":
            return {}
        from evu_programs.prompting import grammar  # constrained decoding (its own module)

        fields = grammar.fields_from_signature(predictor.signature)
        if self.constrain == "actions" and "action" in predictor.signature.output_fields:
            templates = [a.template for a in self.spec.action_templates()]
            gbnf = grammar.build_gbnf(fields, mode="actions", actions=valid, action_templates=templates)
        else:  # `format`, and steps that write no action
            gbnf = grammar.build_gbnf(fields, mode="format")
        return grammar.constraint_kwargs(getattr(dspy.settings.lm, "model", ""), gbnf)

    def _decide_step(self, t: int, context: dict[str, str], valid: list[str] | None, meter: CallMeter):
        """Run the steps active at env step t; returns (fields, parse_error)."""
        produced: dict[str, str] = {}
        missing: list[str] = []
        for name, predictor in self._calls_at(t):
            signature = predictor.signature
            inputs = {k: v for k, v in {**context, **produced}.items() if k in signature.input_fields}
            with meter.scope(name, self.constrain):
                try:
                    out = predictor(**inputs, config=self._lm_kwargs(predictor, valid))
                    values = {k: str(out.get(k) or "").strip() for k in signature.output_fields}
                except AdapterParseError:
                    values = {k: "" for k in signature.output_fields}
            produced.update(values)
            missing += [k for k, v in values.items() if not v]
        return produced, (f"missing: {', '.join(missing)}" if missing else None)

    # -- one episode ---------------------------------------------------------------------------
    def forward(self, task: Task) -> dspy.Prediction:
        if dspy.settings.lm is None:
            raise EvuError("no LM configured: call dspy.configure(lm=...) or pass --model to evu run")
        with self._envs.lease() as env, dspy.context(adapter=self.adapter):
            return self._play(env, task)

    def _play(self, env: TextEnv, task: Task) -> dspy.Prediction:
        start = env.reset(task)
        limit = min(task.max_steps, self.max_steps or task.max_steps)
        need_valid = self.spec.lists_valid_actions or self.constrain == "actions"
        meter, turns, records = CallMeter(), [], []
        observation, plan, last = start.observation, "", StepResult(observation=start.observation)
        for t in range(limit):
            valid = env.valid_actions() if need_valid else None
            context = self.context.inputs(start.goal, turns, observation, plan, valid)
            fields, parse_error = self._decide_step(t, context, valid, meter)
            action = fields.pop("action", "")
            if action:
                last = env.step(action)
            else:
                last = StepResult(observation=NO_ACTION_OBSERVATION, valid=False, score=last.score)
            plan = plan or fields.get("plan", "")
            records.append(
                StepRecord(
                    t=t,
                    fields=fields,
                    action=action,
                    valid=last.valid,
                    observation=last.observation,
                    reward=last.reward,
                    score=last.score,
                    done=last.done,
                    parse_error=parse_error,
                    calls=meter.take(),
                )
            )
            turns.append(Turn(t, action, last.observation, fields))
            observation = last.observation
            if last.done:
                break
        return dspy.Prediction(
            task=task,
            goal=start.goal,
            success=bool(records) and last.success,
            score=last.score,
            steps=len(records),
            legacy_done=bool(records) and last.done,
            trajectory=records,
        )

    def close(self) -> None:
        """Close the envs this program started."""
        self._envs.close()
