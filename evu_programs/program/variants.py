"""The variant registry: a variant is a belief intervention (steps) + a base policy (steps).

Names are `<base>` or `<base>+<intervention>`; `variants()` lists them all. The registry also
holds what reports and plots show of a variant (label, colour, order, the baseline it is compared
with), so no other module re-lists variant names. A name may also be an import path
`package.module:attribute` naming a `Variant`, which makes user variants reachable from the CLI
in a new process."""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import evu_programs.signatures as sig
from evu_programs.errors import EvuError, UnknownNameError
from evu_programs.program.steps import Step, rename_output
from evu_programs.signatures.filler import Filler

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
    "VariantInfo",
    "variant_info",
    "CONTEXTS",
    "CONTROLS",
    "SYSTEMS",
    "controls",
    "split_context",
]

#: Display labels and order of base policies; interventions: label and colour, in display order.
BASE_LABELS = {"nothinking": "NoThinking", "react": "ReAct", "plan-and-act": "Plan-and-Act", "mem1": "MEM1"}
INTERVENTION_STYLE: dict[str, tuple[str, str]] = {
    "": ("NoneBI", "#9e9e9e"),
    "dbi": ("DBI", "#8fb3d9"),
    "obi": ("OBI", "#5b8fc7"),
    "reflact": ("ReflAct", "#e6b35c"),
    "vagen": ("VAGEN", "#9c7fc4"),
    "multi-reflection": ("Multi-Refl.", "#7fb88f"),
    "filler": ("Filler", "#b0a58f"),
    "evu": ("EVU", "#c8453a"),
}
_OTHER_COLOUR = "#555555"

MULTI_REFLECTION_ROUNDS = 3

#: Context settings a variant name may end with (`react+evu@interleaved`): the context every step
#: sees, whatever the variant's own steps would give it. `belief`: the goal, the last actions
#: numbered, the previous belief ("none yet" for a variant that writes none) and the observation;
#: `interleaved`: the last turns with their base-policy reasoning, action and result.
CONTEXTS: dict[str, str] = {
    "belief": "goal, numbered past actions, the previous belief and the observation",
    "interleaved": "goal, the past turns (reasoning, action, result) and the observation",
}


@dataclass(frozen=True)
class Variant:
    """An agent design: optional intervention steps, then base-policy steps, in prompt order."""

    name: str
    base: tuple[Step, ...]
    intervention: tuple[Step, ...] = ()
    label: str | None = None
    colour: str | None = None
    baseline: str | None = None
    context: str | None = None  # a key of CONTEXTS, or None: the context its steps give it

    def __post_init__(self) -> None:
        outputs = [o for s in self.steps for o in s.outputs]
        if len(set(outputs)) != len(outputs):
            raise ValueError(f"variant {self.name!r}: two steps write the same field")
        if not outputs or outputs[-1] != "action":
            raise ValueError(f"variant {self.name!r}: the last field written must be 'action'")
        if len({s.name for s in self.steps}) != len(self.steps):
            raise ValueError(f"variant {self.name!r}: step names must be unique")
        if self.context is not None and self.context not in CONTEXTS:
            raise ValueError(f"variant {self.name!r}: context must be one of {', '.join(CONTEXTS)}")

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
    def carried(self) -> dict[str, str]:
        """Context input -> the output shown in it at later env steps, as the steps declare."""
        return {target: output for s in self.steps for output, target in s.carries}

    @property
    def keeps_belief(self) -> bool:
        """A belief state replaces the raw observation history in the context: as the steps
        declare, unless the variant's `context` setting says which context it sees."""
        if self.context is not None:
            return self.context == "belief"
        return "previous_belief" in self.carried

    @property
    def keeps_history(self) -> bool:
        """The context shows earlier turns (or actions): all variants but one that carries an
        internal state (MEM1), whose state is all it keeps, unless a `context` setting names one."""
        return self.context is not None or "previous_internal_state" not in self.carried

    @property
    def plans(self) -> bool:
        return "plan" in self.carried

    @property
    def info(self) -> VariantInfo:
        return variant_info(self)

    @property
    def base_fields(self) -> tuple[str, ...]:
        return tuple(o for s in self.base for o in s.outputs)


_BELIEF = (("belief_state", "previous_belief"),)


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
    "plan-and-act": lambda: (
        Step("plan", sig.Plan, first_only=True, carries=(("plan", "plan"),)),
        Step("act", sig.Act),
    ),
}

INTERVENTIONS: dict[str, Callable[[], tuple[Step, ...]]] = {
    "evu": lambda: (_estimate(), Step("verify", sig.Verify), Step("update", sig.Update, carries=_BELIEF)),
    "dbi": lambda: (Step("believe", sig.DirectBelief, carries=_BELIEF),),
    "obi": lambda: (
        Step("restate", sig.RestateObservation),
        Step("believe", sig.DirectBelief, carries=_BELIEF),
    ),
    "reflact": lambda: (Step("reflect", sig.Reflect),),
    "vagen": lambda: (Step("look_ahead", sig.LookAhead),),
    "multi-reflection": _multi_reflection,
}

#: Control variants outside the paper's grid (not combined with every base, not in `variants()`):
#: name -> (base policy, intervention steps). `react+filler`, the length-matched control of the
#: SFT comparison: a neutral field that says nothing about the state, written by the env
#: annotator at EVU's mean length (`evu_programs.export.grounded.filler`).
CONTROLS: dict[str, tuple[str, Callable[[], tuple[Step, ...]]]] = {
    "react+filler": ("react", lambda: (Step("pad", Filler),)),
}

#: Baseline systems of the paper's appendix, outside its grid (not combined with the
#: interventions): name -> steps. `mem1`, after MEM1 (Zhou et al. 2025): one internal state that
#: merges memory and reasoning, rewritten every turn from the previous state and the new
#: observation, with no history and no estimate or verify step; then the action.
SYSTEMS: dict[str, Callable[[], tuple[Step, ...]]] = {
    "mem1": lambda: (
        Step("consolidate", sig.InternalState, carries=(("internal_state", "previous_internal_state"),)),
        Step("act", sig.Act),
    ),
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


def controls() -> list[str]:
    """The variants outside the paper's grid, reachable by name like any variant: the baseline
    systems (`SYSTEMS`) and the controls (`CONTROLS`)."""
    return [*SYSTEMS, *CONTROLS]


def _from_import_path(path: str) -> Variant:
    module, _, attr = path.strip().partition(":")
    try:
        found = getattr(importlib.import_module(module), attr)
    except ImportError as exc:
        raise EvuError(f"variant {path!r}: cannot import module {module!r} ({exc})") from None
    except AttributeError:
        raise EvuError(f"variant {path!r}: module {module!r} has no attribute {attr!r}") from None
    if callable(found) and not isinstance(found, Variant):
        found = found()
    if not isinstance(found, Variant):
        raise EvuError(f"variant {path!r} is a {type(found).__name__}, not an evu_programs Variant")
    return found


def split_context(name: str) -> tuple[str, str | None]:
    """(`name` without its context setting, the setting or None): `react+evu@interleaved` ->
    (`react+evu`, `interleaved`)."""
    key, at, context = name.strip().lower().partition("@")
    return key, (context if at else None)


def get_variant(name: str) -> Variant:
    """The variant called `name`, or the `Variant` at import path `pkg.module:attr`; an unknown
    name raises `UnknownNameError` listing the valid ones. A name may end with `@<context>` (a
    key of `CONTEXTS`): the same steps, seeing that context (`react@belief`,
    `react+evu@interleaved`), so two arms can be given the same context."""
    if ":" in name:
        return _from_import_path(name)
    key, context = split_context(name)
    if context is not None:
        if context not in CONTEXTS:
            raise UnknownNameError("variant context", context, CONTEXTS)
        return dataclasses.replace(get_variant(key), name=f"{key}@{context}", context=context)
    if key in _CUSTOM:
        return _CUSTOM[key]
    if key in CONTROLS:
        base_name, steps = CONTROLS[key]
        return Variant(key, base=BASES[base_name](), intervention=steps())
    if key in SYSTEMS:
        return Variant(key, base=SYSTEMS[key]())
    base, _, intervention = key.partition("+")
    if base not in BASES or (intervention and intervention not in INTERVENTIONS):
        raise UnknownNameError("variant", name, variants() + controls())
    return Variant(
        key, base=BASES[base](), intervention=INTERVENTIONS[intervention]() if intervention else ()
    )


def register_variant(variant: Variant, *, replace: bool = False) -> Variant:
    """Make a user-built variant reachable by name (e.g. from `evu run --variant`)."""
    key = variant.name.strip().lower()
    if not replace and (key in _CUSTOM or key in variants() or key in controls()):
        raise ValueError(f"variant {variant.name!r} is already registered")
    _CUSTOM[key] = variant
    return variant


def custom_variant(
    name: str,
    steps: Sequence[Step],
    base: str = "nothinking",
    *,
    label: str | None = None,
    colour: str | None = None,
    baseline: str | None = None,
) -> Variant:
    """A variant made of your own steps placed before base policy `base`; `baseline` (default:
    the base policy alone) is what reports compare it with."""
    return Variant(
        name,
        base=base_steps(base),
        intervention=tuple(steps),
        label=label,
        colour=colour,
        baseline=baseline or base,
    )


@dataclass(frozen=True)
class VariantInfo:
    """How reports and plots show a variant."""

    name: str
    base: str
    intervention: str  # "" for none
    label: str
    base_label: str
    intervention_label: str
    colour: str
    baseline: str | None  # the variant it is compared with (its base policy alone), or None
    order: tuple[int, str, int, str]


def variant_info(variant: str | Variant) -> VariantInfo:
    """Display metadata of a variant by name (registered or not: a run directory may name a
    custom variant this process never registered) or of a `Variant`."""
    if isinstance(variant, str):
        key = variant.strip().lower()
        variant = _CUSTOM.get(key, variant)
    name = variant.name if isinstance(variant, Variant) else variant.strip().lower()
    steps_name, context = split_context(name)
    base, _, intervention = steps_name.partition("+")
    base_order = list(BASE_LABELS).index(base) if base in BASE_LABELS else len(BASE_LABELS)
    known = intervention in INTERVENTION_STYLE
    i_label, i_colour = INTERVENTION_STYLE.get(intervention, (intervention, _OTHER_COLOUR))
    i_order = list(INTERVENTION_STYLE).index(intervention) if known else len(INTERVENTION_STYLE)
    b_label = BASE_LABELS.get(base, base)
    label = b_label + (f"+{i_label}" if intervention else "") + (f" @{context}" if context else "")
    baseline = base if intervention else None
    if isinstance(variant, Variant):
        label, i_colour = variant.label or label, variant.colour or i_colour
        baseline = variant.baseline or baseline
    return VariantInfo(
        name=name,
        base=base,
        intervention=intervention,
        label=label,
        base_label=b_label,
        intervention_label=i_label,
        colour=i_colour,
        baseline=baseline,
        order=(base_order, base, i_order, intervention + (f"@{context}" if context else "")),
    )
