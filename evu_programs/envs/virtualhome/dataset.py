"""The 518 VirtualHome programs that `virtualhome-eval` ships, their graphs and our splits.

A program file (`executable_programs/<scene>/<batch>/<stem>.txt`) holds a title line, a
description line, blank lines, then one script line per step such as
`[PUTBACK] <water_glass> (1.1000) <cupboard> (1.229)`. Its twin under `init_and_final_graphs/`
(`<stem>.json`) holds the scene graph before (`init_graph`) and after (`final_graph`) the program.
The file notation `(1.229)` means "instance 229 of the graph"; the simulator wants `(229)`, so
every line is rewritten on load.

Split rule (deterministic, no randomness). The default splits hold the programs the benchmark
annotated with a goal (`annotated.py`: 342 programs, of which 4 are annotated with no goal at all
and left out), so a default split is always scored by the annotated goals:

- **unseen**: every such program whose title is held out, a title being held out when the
  SHA-256 of "unseen:" + the lower-cased title, read as an integer, is divisible by 4 (6 of the
  26 titles: Change TV channel, Cook some food, Get some water, Pet cat, Relax on sofa,
  Take shower);
- **seen**: of the remaining titles, the programs at positions 5, 10, 15, ... (1-based) when the
  programs of one title are sorted by file number and variant (`file17_1` < `file17_2` < `file102_1`);
- **train**: everything else.

That gives 225 train, 47 seen and 66 unseen tasks (20 titles in train, 16 of them also in seen,
6 in unseen), and 180 unannotated programs.

So `seen` tasks share their title (the kind of activity) with training tasks, `unseen` ones do not.
The other programs (no annotation, or an empty one) form the split **unannotated**, which only
the derived goals can score (env option `goals="derived"`, see `goals.py`).
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

from evu_programs.envs.virtualhome.annotated import annotated_goals
from evu_programs.envs.virtualhome.sim import dataset_dir
from evu_programs.errors import MissingDataError

__all__ = [
    "SCENE",
    "SPLITS",
    "UNANNOTATED",
    "annotated",
    "Program",
    "programs",
    "program",
    "load_graphs",
    "split_of",
    "held_out_title",
]

SCENE = "TrimmedTestScene1_graph"
SPLITS = ("train", "seen", "unseen", "unannotated")
#: the split whose programs have no (or an empty) annotated goal
UNANNOTATED = "unannotated"
_INSTANCE = re.compile(r"\((\d+)\.(\d+)\)")
_STEM = re.compile(r"^file(\d+)_(\d+)$")


@dataclass(frozen=True)
class Program:
    """One shipped program: where it lives, what it is for, and its script lines."""

    locator: str  # "<batch>/<stem>", relative to the scene folder
    title: str
    description: str
    lines: tuple[str, ...]  # script lines with `(id)` instance notation

    @property
    def stem(self) -> str:
        """The file name without extension, e.g. "file628_2"."""
        return self.locator.rsplit("/", 1)[-1]

    @property
    def goal(self) -> str:
        """The goal shown to the agent: "<title>: <description>"."""
        return f"{self.title}: {self.description}" if self.description else self.title

    @property
    def sort_key(self) -> tuple[int, int, str]:
        """(file number, variant, stem): `file17_2` sorts before `file102_1`."""
        match = _STEM.match(self.stem)
        return (int(match.group(1)), int(match.group(2)), self.stem) if match else (10**9, 0, self.stem)


def rewrite_instances(line: str) -> str:
    """`[GRAB] <cup> (1.1000)` -> `[GRAB] <cup> (1000)`: the graph id the simulator selects."""
    return _INSTANCE.sub(r"(\2)", line.strip())


def _parse(locator: str, text: str) -> Program:
    rows = text.splitlines()
    title = rows[0].strip() if rows else ""
    description = rows[1].strip() if len(rows) > 1 else ""
    lines = tuple(rewrite_instances(r) for r in rows[2:] if r.strip().startswith("["))
    return Program(locator=locator, title=title, description=description, lines=lines)


@cache
def programs() -> tuple[Program, ...]:
    """Every shipped program of the scene, sorted by title then file number."""
    root = dataset_dir() / "executable_programs" / SCENE
    if not root.is_dir():
        raise MissingDataError(f"virtualhome-eval programs not found under {root}")
    found = [_parse(f"{p.parent.name}/{p.stem}", p.read_text()) for p in root.glob("*/*.txt")]
    return tuple(sorted(found, key=lambda p: (p.title, p.sort_key)))


@cache
def _by_locator() -> dict[str, Program]:
    index: dict[str, Program] = {}
    for p in programs():
        index[p.locator] = p
        index.setdefault(p.stem, p)
    return index


def program(locator: str) -> Program:
    """The program at `locator` ("<batch>/<stem>" or just the stem, e.g. "file628_2")."""
    found = _by_locator().get(locator.strip())
    if found is None:
        raise MissingDataError(f"no VirtualHome program {locator!r} in the shipped dataset")
    return found


def load_graphs(locator: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """(initial graph, final graph) of program `locator`, as the simulator's node/edge dicts."""
    path = dataset_dir() / "init_and_final_graphs" / SCENE / f"{program(locator).locator}.json"
    if not path.is_file():
        raise MissingDataError(f"graph file not found: {path}")
    data = json.loads(path.read_text())
    return data["init_graph"], data["final_graph"]


def held_out_title(title: str) -> bool:
    """True when `title` belongs to the unseen split (see the module docstring)."""
    digest = hashlib.sha256(f"unseen:{title.strip().lower()}".encode()).hexdigest()
    return int(digest, 16) % 4 == 0


def annotated(locator: str) -> bool:
    """Whether program `locator` has a non-empty annotated goal (the default splits' programs)."""
    goals = annotated_goals(program(locator).stem)
    return goals is not None and goals.size > 0


@cache
def _splits() -> dict[str, str]:
    by_title: dict[str, list[Program]] = {}
    assigned = {}
    for p in programs():
        if annotated(p.locator):
            by_title.setdefault(p.title, []).append(p)
        else:
            assigned[p.locator] = UNANNOTATED
    for title, group in by_title.items():
        for position, p in enumerate(sorted(group, key=lambda q: q.sort_key), start=1):
            if held_out_title(title):
                assigned[p.locator] = "unseen"
            else:
                assigned[p.locator] = "seen" if position % 5 == 0 else "train"
    return assigned


def split_of(locator: str) -> str:
    """The split ("train", "seen", "unseen" or "unannotated") program `locator` belongs to."""
    return _splits()[program(locator).locator]


def read_split_file(path: Path) -> list[str]:
    """Program locators listed in a split file.

    Accepted: a JSON list whose items are stems ("file628_2"), locators, task ids
    ("virtualhome/file628_2") or `[stem, variation]` pairs; or a text file with one of those a line.
    """
    if not path.is_file():
        raise MissingDataError(f"split file not found: {path}")
    text = path.read_text()
    try:
        items = json.loads(text)
    except ValueError:
        items = [line.strip() for line in text.splitlines() if line.strip() and not line.startswith("#")]
    if not isinstance(items, list):
        items = [items]
    names = []
    for item in items:
        name = item[0] if isinstance(item, list | tuple) and item else item
        names.append(str(name).removeprefix("virtualhome/"))
    return names
