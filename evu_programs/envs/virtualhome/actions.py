"""The action table: our command grammar <-> the simulator's script actions.

One `Verb` per command form. Its `template` is what the model is shown (from
`VirtualHomeSpec.action_templates()`, i.e. from this table), `script` the simulator action it
becomes (`[PUTIN] <cup> (1000) <dishwasher> (1001)`), and `also` other wordings accepted for it,
each mapped to the simulator action of the same name where one exists ("rinse" -> `[RINSE]`).

The first block is the VirtualHome grammar of the paper. The `extension` verbs cover what the
shipped gold programs do that the paper's list cannot say (finding an object, lying on a bed,
reading, touching, putting clothes on or off, squeezing), plus "look around", which only
re-describes the room and never reaches the simulator. "find" is the simulator's FIND: like
walking to the object, except that when the object is already within reach the agent steps up to
it and stays next to everything else it stood by (walking would leave those behind).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from evu_programs.envs.base import ActionTemplate
from evu_programs.envs.virtualhome.naming import normalise_phrase

__all__ = [
    "Verb",
    "VERBS",
    "LOOK_AROUND",
    "ParsedAction",
    "parse_action",
    "verb_for_script",
    "script_line",
    "action_templates",
]

LOOK_AROUND = "look around"


@dataclass(frozen=True)
class Verb:
    """One command form. `OBJ` marks an object slot; at most two slots."""

    template: str
    script: str  # the simulator's `Action` member name; "" for look around
    description: str
    feedback: str  # what the agent is told when it works, `{0}`/`{1}` = object labels
    also: dict[str, str] = field(default_factory=dict)  # other wording -> simulator action
    extension: bool = False

    @property
    def arity(self) -> int:
        return self.template.count("OBJ")


VERBS: tuple[Verb, ...] = (
    Verb(
        "walk to OBJ",
        "WALK",
        "go to a room or next to an object anywhere in the home",
        "You walk to the {0}.",
        {"go to OBJ": "WALK"},
    ),
    Verb("run to OBJ", "RUN", "the same as walk to, faster", "You run to the {0}."),
    Verb(
        "grab OBJ",
        "GRAB",
        "pick up an object within reach; you have two hands",
        "You grab the {0}.",
        {"pick up OBJ": "GRAB", "take OBJ": "GRAB"},
    ),
    Verb("open OBJ", "OPEN", "needs a free hand", "You open the {0}."),
    Verb("close OBJ", "CLOSE", "", "You close the {0}."),
    Verb(
        "put OBJ on OBJ",
        "PUTBACK",
        "place a held object on a surface within reach",
        "You put the {0} on the {1}.",
        {"place OBJ on OBJ": "PUTBACK"},
    ),
    Verb(
        "put OBJ in OBJ",
        "PUTIN",
        "place a held object inside an open container within reach",
        "You put the {0} in the {1}.",
        {"put OBJ into OBJ": "PUTIN", "put OBJ inside OBJ": "PUTIN"},
    ),
    Verb("switch on OBJ", "SWITCHON", "", "You switch on the {0}.", {"turn on OBJ": "SWITCHON"}),
    Verb("switch off OBJ", "SWITCHOFF", "", "You switch off the {0}.", {"turn off OBJ": "SWITCHOFF"}),
    Verb("drink OBJ", "DRINK", "from a held drink or glass", "You drink from the {0}."),
    Verb("look at OBJ", "LOOKAT", "turn to it first", "You look at the {0}.", {"point at OBJ": "POINTAT"}),
    Verb("sit on OBJ", "SIT", "", "You sit on the {0}.", {"sit in OBJ": "SIT"}),
    Verb("stand up", "STANDUP", "", "You stand up."),
    Verb("watch OBJ", "WATCH", "turn to it first", "You watch the {0}."),
    Verb("wipe OBJ", "WIPE", "hold something to wipe with", "You wipe the {0}."),
    Verb("type on OBJ", "TYPE", "", "You type on the {0}."),
    Verb("wash OBJ", "WASH", "", "You wash the {0}.", {"rinse OBJ": "RINSE", "scrub OBJ": "SCRUB"}),
    Verb("cut OBJ", "CUT", "hold a knife", "You cut the {0}."),
    Verb("eat OBJ", "EAT", "", "You eat the {0}."),
    Verb("sleep", "SLEEP", "while lying or sitting", "You sleep for a while."),
    Verb("wake up", "WAKEUP", "", "You wake up."),
    Verb("plug in OBJ", "PLUGIN", "", "You plug in the {0}."),
    Verb("plug out OBJ", "PLUGOUT", "", "You unplug the {0}.", {"unplug OBJ": "PLUGOUT"}),
    Verb(
        "pour OBJ into OBJ",
        "POUR",
        "pour a held liquid or bottle into a recipient",
        "You pour the {0} into the {1}.",
        {"pour OBJ in OBJ": "POUR"},
    ),
    Verb(
        "move OBJ",
        "MOVE",
        "push or pull something within reach",
        "You move the {0}.",
        {"push OBJ": "PUSH", "pull OBJ": "PULL"},
    ),
    Verb(
        "release OBJ",
        "RELEASE",
        "let go of a held object where you stand",
        "You let go of the {0}.",
        {"drop OBJ": "DROP"},
    ),
    Verb("turn to OBJ", "TURNTO", "face an object", "You turn to the {0}.", {"face OBJ": "TURNTO"}),
    # beyond the paper's list: what the shipped programs also do
    Verb(
        "find OBJ",
        "FIND",
        "go to an object; next to it already, step up to it without leaving the rest",
        "You find the {0}.",
        extension=True,
    ),
    Verb("lie on OBJ", "LIE", "", "You lie on the {0}.", extension=True),
    Verb("read OBJ", "READ", "a held book or paper", "You read the {0}.", extension=True),
    Verb("touch OBJ", "TOUCH", "", "You touch the {0}.", {"pet OBJ": "TOUCH"}, extension=True),
    Verb("wear OBJ", "PUTON", "put on held clothes", "You put on the {0}.", extension=True),
    Verb("take off OBJ", "PUTOFF", "clothes you wear", "You take off the {0}.", extension=True),
    Verb("squeeze OBJ", "SQUEEZE", "", "You squeeze the {0}.", extension=True),
    Verb(LOOK_AROUND, "", "describe the room again; changes nothing", "", extension=True),
)

#: simulator action -> (verb, wording) used to write a gold script line in our grammar
_FROM_SCRIPT: dict[str, tuple[Verb, str]] = {}
for _verb in VERBS:
    if _verb.script:
        _FROM_SCRIPT.setdefault(_verb.script, (_verb, _verb.template))
for _verb in VERBS:
    for _wording, _script in _verb.also.items():
        _FROM_SCRIPT.setdefault(_script, (_verb, _wording))
# same executor in the simulator: write them with the paper's verb
_SAME_AS = {
    "RINSE": "WASH",
    "SCRUB": "WASH",
    "POINTAT": "LOOKAT",
    "DROP": "RELEASE",
    "PULL": "MOVE",
    "LOOKAT_SHORT": "LOOKAT",
    "LOOKAT_MEDIUM": "LOOKAT",
    "LOOKAT_LONG": "LOOKAT",
}


@dataclass(frozen=True)
class ParsedAction:
    """A command split into its verb, the simulator action and the object phrases."""

    verb: Verb
    script: str
    objects: tuple[str, ...]


@dataclass(frozen=True)
class _Form:
    verb: Verb
    script: str
    parts: tuple[str, ...]  # the literal text around the OBJ slots


_FORMS: list[_Form] = sorted(
    (_Form(v, s, tuple(w.split("OBJ"))) for v in VERBS for w, s in [(v.template, v.script), *v.also.items()]),
    key=lambda f: -len(f.parts[0]),  # longest opening words first: "take off" before "take"
)


def parse_action(text: str) -> list[ParsedAction]:
    """Every way to read `text` as a command, most likely first; [] when no verb matches.

    A two-object command is split at each occurrence of its middle word ("put X on Y"), so the
    caller can keep the first reading whose names both resolve."""
    command = normalise_phrase(text)
    found: list[ParsedAction] = []
    for form in _FORMS:
        head, tail = form.parts[0], form.parts[-1]
        if len(form.parts) == 1:
            if command == head:
                found.append(ParsedAction(form.verb, form.script, ()))
            continue
        if not (command.startswith(head) and command.endswith(tail)) or len(command) <= len(head) + len(tail):
            continue
        rest = command[len(head) : len(command) - len(tail)]
        if len(form.parts) == 2:
            found.append(ParsedAction(form.verb, form.script, (normalise_phrase(rest),)))
            continue
        middle = form.parts[1]
        for match in re.finditer(re.escape(middle), rest):
            first, second = rest[: match.start()].strip(), rest[match.end() :].strip()
            if first and second:
                found.append(
                    ParsedAction(form.verb, form.script, (normalise_phrase(first), normalise_phrase(second)))
                )
    return found


def verb_for_script(action: str) -> tuple[Verb, str]:
    """(verb, wording) that writes simulator action `action` in our grammar; KeyError if none."""
    return _FROM_SCRIPT[_SAME_AS.get(action, action)]


def script_line(script: str, objects: list[tuple[str, int]]) -> str:
    """`[PUTIN] <cup> (1000) <dishwasher> (229)` from an action name and (class name, id) pairs."""
    return f"[{script}]" + "".join(f" <{cls}> ({node_id})" for cls, node_id in objects)


def action_templates() -> list[ActionTemplate]:
    """The table as prompt templates, in table order."""
    return [ActionTemplate(template=v.template, description=v.description) for v in VERBS]
