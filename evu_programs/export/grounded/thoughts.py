"""The env annotator's `thought`: a short reason for the next action, in varied words.

A thought reads only what the agent has at step t (the goal, the belief, whether the last action
worked, what just got done) and the action it is about to take. It names no plan, no step number
and no plan length, and it does not restate the expected effect (that is the `expectation` of
EVU's next step). The wording is picked among several phrasings per situation by a seed made
from the task id and the step (`stable_choice`: a SHA-256 digest, not Python's salted `hash`),
so the same step gets the same thought in every variant, run and process."""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence

from evu_programs.envs.facts import TASK, Fact, named_in
from evu_programs.envs.text import normalise
from evu_programs.export.grounded.tracker import Moment

__all__ = ["thought", "stable_choice", "refused"]

_NOTHING_HAPPENS = "nothing happens"

#: (pattern, situation): the first that matches the action (lower case) names the situation;
#: its groups are the objects (x, then y) the phrasing mentions.
_SITUATIONS: list[tuple[re.Pattern[str], str]] = [
    (re.compile(r"(?:open|close) door to (.+)"), "door"),
    (re.compile(r"(?:go|walk|run|teleport) to (.+)|find (.+)"), "go"),
    (re.compile(r"(heat|cool|clean|slice) (.+?) with (.+)"), "treat"),
    (re.compile(r"open (.+)"), "open"),
    (re.compile(r"close (.+)"), "close"),
    (re.compile(r"(?:take|pick up|grab) (.+?)(?: from (.+))?"), "take"),
    (re.compile(r"(?:move|put|place) (.+?) (to|in|on|into|in/on|inside) (.+)"), "put"),
    (re.compile(r"(?:drop|put down) (.+)"), "drop"),
    (re.compile(r"use (.+?) on (.+)"), "use_on"),
    (re.compile(r"connect (.+?) to (.+)"), "connect"),
    (re.compile(r"pour (.+?) (?:into|in|to) (.+)"), "pour"),
    (re.compile(r"(\d+)"), "choose"),
    (re.compile(r"(?:deactivate|switch off|turn off) (.+)"), "off"),
    (re.compile(r"(?:use|toggle|activate|switch on|turn on) (.+)"), "on"),
    (re.compile(r"look around|look"), "look"),
    (re.compile(r"inventory"), "inventory"),
    (re.compile(r"(?:examine|look at|read|check|watch) (.+)"), "inspect"),
    (re.compile(r"focus on (.+)"), "focus"),
    (re.compile(r"wait\s*\d*"), "wait"),
]
_INVENTORY = re.compile(r"\s+in (?:the )?inventory$")  # ScienceWorld: 'thermometer in inventory'
_ADJECTIVE = {"heat": "hot", "cool": "cool", "clean": "clean", "slice": "sliced"}

_PHRASES: dict[str, tuple[str, ...]] = {
    "go": (
        "I should head to the {x} next.",
        "Next stop: the {x}.",
        "Let me go over to the {x}.",
        "The {x} is the place to be now.",
    ),
    "door": (
        "The {x} lies through that door, so I make sure it is open.",
        "To reach the {x} I need its door open.",
        "First the door to the {x}.",
    ),
    "open_closed": (
        "The {x} is closed; opening it will show what it holds.",
        "The {x} is shut, so I open it.",
        "Since the {x} is closed, I open it up.",
    ),
    "open": (
        "Let me open the {x} and see what it holds.",
        "I'll open the {x}.",
        "Opening the {x} comes next.",
    ),
    "close": (
        "I'll close the {x} again.",
        "Time to shut the {x}.",
        "The {x} can be closed now.",
    ),
    "take": (
        "I'll pick up the {x}.",
        "The {x} is what I need; I take it.",
        "Let me get the {x} in hand.",
        "Time to grab the {x}.",
    ),
    "put": (
        "The {x} goes {to} the {y} now.",
        "I'll put the {x} {to} the {y}.",
        "The {x} belongs {at} the {y}, so I put it there.",
        "Now to place the {x} {at} the {y}.",
    ),
    "drop": (
        "I'll set the {x} down here.",
        "Time to put the {x} down.",
        "The {x} can go down here.",
    ),
    "treat": (
        "The {x} has to be {adj}; the {y} will do that.",
        "Let me {verb} the {x} with the {y}.",
        "I'll use the {y} to {verb} the {x}.",
    ),
    "on": (
        "Let me switch on the {x}.",
        "The {x} should be on, so I turn it on.",
        "Turning on the {x} is next.",
    ),
    "use_on": (
        "I'll use the {x} on the {y}.",
        "Let me try the {x} on the {y}.",
        "Time to apply the {x} to the {y}.",
    ),
    "connect": (
        "I'll connect the {x} to the {y}.",
        "The {x} should be wired to the {y}.",
        "Next the {x} gets connected to the {y}.",
    ),
    "pour": (
        "I'll pour the {x} into the {y}.",
        "Time to pour the {x} into the {y}.",
        "The {x} should go into the {y}.",
    ),
    "choose": (
        "Of the options listed, I pick number {x}.",
        "I choose option {x} from that list.",
    ),
    "off": (
        "Let me switch off the {x}.",
        "The {x} can be turned off now.",
        "I'll turn the {x} off.",
    ),
    "look": (
        "Let me look around to see what is here.",
        "First a look at what this place holds.",
        "A look around should tell me what is here.",
    ),
    "inventory": (
        "Let me check what I am carrying.",
        "What am I holding? Let me check.",
    ),
    "inspect": (
        "Let me take a closer look at the {x}.",
        "I want to check the {x}.",
        "A closer look at the {x} is next.",
    ),
    "focus": (
        "The {x} looks like what the task asks for, so I focus on it.",
        "This is the one: the {x}. I focus on it.",
        "I'll focus on the {x}.",
    ),
    "wait": (
        "Nothing to do but wait a little.",
        "Best to wait for a moment.",
        "Let some time pass.",
    ),
    "other": (
        "Next, I {action}.",
        "Time to {action}.",
        "I'll {action} now.",
    ),
}
_AFTER_FAILURE = (
    "That did not work.",
    "The last action changed nothing.",
    "That attempt failed, so I try another way.",
)
_AFTER_PROGRESS = ("Good: {done}.", "That worked: {done}.", "Progress: {done}.")
_GOAL_TAIL = (" The task needs it.", " That is what the task is about.", "")


def stable_choice(options: Sequence[str], *seed: object) -> str:
    """One of `options`, picked by a SHA-256 digest of `seed` (the same in every process)."""
    digest = hashlib.sha256("/".join(str(s) for s in seed).encode()).digest()
    return options[int.from_bytes(digest[:8], "big") % len(options)]


def refused(now: Moment) -> bool:
    """Whether the action before `now` was refused (invalid, or the env said nothing happens)."""
    if now.result is None:
        return False
    said = normalise(now.observation).rstrip(".")
    return not now.result.valid or said.startswith(_NOTHING_HAPPENS)


def _situation(action: str) -> tuple[str, dict[str, str]]:
    text = normalise(action)
    for pattern, name in _SITUATIONS:
        match = pattern.fullmatch(text)
        if not match:
            continue
        groups = [_INVENTORY.sub("", g) for g in match.groups() if g]
        if name == "treat":
            verb, x, y = groups
            return name, {"x": x, "y": y, "verb": verb, "adj": _ADJECTIVE[verb]}
        if name == "put":
            x, word, y = groups
            at = {"in": "in", "into": "in", "inside": "in", "on": "on"}.get(word, "at")
            return name, {"x": x, "y": y, "to": "to" if at == "at" else at, "at": at}
        if len(groups) > 1:
            return name, {"x": groups[0], "y": groups[1]}
        return name, {"x": groups[0] if groups else ""}
    return "other", {"action": text}


def _in_goal(x: str, now: Moment) -> bool:
    """Whether object `x` (as the action writes it) is one the goal names, by name or kind."""
    if not x or not now.goal:
        return False
    kind = re.sub(r"\s+\d+$", "", x)
    return bool(named_in(now.goal, {x, kind}))


def _done(now: Moment, prev: Moment | None) -> list[str]:
    before = set(prev.belief) if prev else set()
    return [f.value for f in now.belief if f.subject == TASK and f not in before]


def thought(task_id: str, now: Moment, prev: Moment | None, action: str) -> str:
    """The thought before `action` at `now` (`prev`: the step before, None at the first)."""
    t = now.t
    name, slots = _situation(action)
    if name == "open" and Fact(slots["x"], "open", "closed") in set(now.belief):
        name = "open_closed"
    parts: list[str] = []
    if refused(now):
        parts.append(stable_choice(_AFTER_FAILURE, task_id, t, "failed"))
    else:
        done = _done(now, prev)
        if done and prev is not None:
            parts.append(stable_choice(_AFTER_PROGRESS, task_id, t, "done").format(done=", ".join(done)))
    main = stable_choice(_PHRASES[name], task_id, t, name).format(**slots)
    if name not in ("other", "look", "wait", "inventory", "choose") and _in_goal(slots.get("x", ""), now):
        main += stable_choice(_GOAL_TAIL, task_id, t, "goal")
    parts.append(main)
    return " ".join(parts)
