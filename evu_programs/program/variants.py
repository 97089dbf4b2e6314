"""The variant registry: a variant is a belief intervention (steps) + a base policy (steps).

Names are `<base>` or `<base>+<intervention>`; `variants()` lists them all."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import signatures as sig
from evu_programs.errors import UnknownNameError
from evu_programs.program.steps import Step, rename_output

__all__ = [
    "Variant",
    "BASES",
    "INTERVENTIONS",
    "variants",
    "get_variant",
    "register_variant",
    "base_steps",
    "intervention_steps",
    "custom_variant",
]

MULTI_REFLECTION_ROUNDS = 3


@dataclass(frozen=True)
class Variant:
    """An agent design: optional intervention steps, then base-policy steps, in prompt order."""

    name: str
    base: tuple[Step, ...]
    intervention: tuple[Step, ...] = ()

    def __post_init__(self) -> None:
        outputs = [o for s in self.steps for o in s.outputs]
        if len(set(outputs)) != len(outputs):
            raise ValueError(f"variant {self.name!r}: two steps write the same field")
        if not outputs or outputs[-1] != "action":
            raise ValueError(f"variant {self.name!r}: the last field written must be 'action'")
        if len({s.name for s in self.steps}) != len(self.steps):
            raise ValueError(f"variant {self.name!r}: step names must be unique")

    @property
    def steps(self) -> tuple[Step, ...]:
        return self.intervention + self.base

    def steps_at(self, first: bool) -> tuple[Step, ...]:
        """The steps active at the first env step, or at any later one."""
        return tuple(s for s in self.steps if first or not s.first_only)

    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(o for s in self.steps for o in s.outputs)

    @property
    def keeps_belief(self) -> bool:
        """A belief state replaces the raw observation history in the context."""
        return "belief_state" in self.fields

    @property
    def plans(self) -> bool:
        return any(s.first_only and "plan" in s.outputs for s in self.steps)

    @property
    def base_fields(self) -> tuple[str, ...]:
        return tuple(o for s in self.base for o in s.outputs)


def _estimate() -> Step:
    return Step("estimate", sig.Estimate, hidden_inputs=frozenset({"observation", "valid_actions"}))


def _multi_reflection() -> tuple[Step, ...]:
    steps = [Step("reflect_1", rename_output(sig.Reflect, "reflection", "reflection_1"))]
    for i in range(2, MULTI_REFLECTION_ROUNDS + 1):
        again = "Reflect again on progress toward the goal, refining the earlier reflection."
        steps.append(Step(f"reflect_{i}", rename_output(sig.Reflect, "reflection", f"reflection_{i}", again)))
    return tuple(steps)


BASES: dict[str, Callable[[], tuple[Step, ...]]] = {
    "nothinking": lambda: (Step("act", sig.Act),),
    "react": lambda: (Step("think", sig.Think), Step("act", sig.Act)),
    "plan-and-act": lambda: (Step("plan", sig.Plan, first_only=True), Step("act", sig.Act)),
}

INTERVENTIONS: dict[str, Callable[[], tuple[Step, ...]]] = {
    "evu": lambda: (_estimate(), Step("verify", sig.Verify), Step("update", sig.Update)),
    "dbi": lambda: (Step("believe", sig.DirectBelief),),
    "obi": lambda: (Step("restate", sig.RestateObservation), Step("believe", sig.DirectBelief)),
    "reflact": lambda: (Step("reflect", sig.Reflect),),
    "vagen": lambda: (Step("look_ahead", sig.LookAhead),),
    "multi-reflection": _multi_reflection,
}

_CUSTOM: dict[str, Variant] = {}


def base_steps(name: str) -> tuple[Step, ...]:
    """The steps of base policy `name` (for building your own variants)."""
    if name not in BASES:
        raise UnknownNameError("base policy", name, BASES)
    return BASES[name]()


def intervention_steps(name: str) -> tuple[Step, ...]:
    """The steps of belief intervention `name`."""
    if name not in INTERVENTIONS:
        raise UnknownNameError("belief intervention", name, INTERVENTIONS)
    return INTERVENTIONS[name]()


def variants() -> list[str]:
    """Every registered variant name: each base alone and with each intervention, plus custom ones."""
    names = [b for b in BASES] + [f"{b}+{i}" for b in BASES for i in INTERVENTIONS]
    return names + sorted(_CUSTOM)


def get_variant(name: str) -> Variant:
    """The variant called `name`; an unknown name raises `UnknownNameError` listing the valid ones."""
    key = name.strip().lower()
    if key in _CUSTOM:
        return _CUSTOM[key]
    base, _, intervention = key.partition("+")
    if base not in BASES or (intervention and intervention not in INTERVENTIONS):
        raise UnknownNameError("variant", name, variants())
    return Variant(
        key, base=BASES[base](), intervention=INTERVENTIONS[intervention]() if intervention else ()
    )


def register_variant(variant: Variant, *, replace: bool = False) -> Variant:
    """Make a user-built variant reachable by name (e.g. from `evu run --variant`)."""
    key = variant.name.strip().lower()
    if not replace and (key in _CUSTOM or key in variants()):
        raise ValueError(f"variant {variant.name!r} is already registered")
    _CUSTOM[key] = variant
    return variant


def custom_variant(name: str, steps: Sequence[Step], base: str = "nothinking") -> Variant:
    """A variant made of your own steps placed before base policy `base`."""
    return Variant(name, base=base_steps(base), intervention=tuple(steps))
