"""Facts about how ALFWorld data is laid out on disk (as `alfworld-download` writes it)."""

from __future__ import annotations

import os
from pathlib import Path

from evu_programs.errors import UnknownNameError

__all__ = [
    "TASK_TYPES",
    "SPLIT_DIRS",
    "JSON_DIR",
    "GAME_FILE",
    "TRAJ_FILE",
    "MARKER_FILE",
    "DEFAULT_DATA_DIR",
    "data_root",
    "split_dir_name",
]

#: The six ALFWorld task types, in ALFWorld's own numbering order (1..6).
TASK_TYPES: tuple[str, ...] = (
    "pick_and_place_simple",
    "look_at_obj_in_light",
    "pick_clean_then_place_in_recep",
    "pick_heat_then_place_in_recep",
    "pick_cool_then_place_in_recep",
    "pick_two_obj_and_place",
)

#: Our split name -> the folder under `json_2.1.1/`.
SPLIT_DIRS: dict[str, str] = {"train": "train", "seen": "valid_seen", "unseen": "valid_unseen"}

JSON_DIR = "json_2.1.1"
GAME_FILE = "game.tw-pddl"
TRAJ_FILE = "traj_data.json"
#: Written by our generator into every split folder it creates; marks the games as not benchmark data.
MARKER_FILE = "evu_generated.json"

#: Where alfworld (and `alfworld-download`) put the data when ALFWORLD_DATA is unset.
DEFAULT_DATA_DIR = "~/.cache/alfworld"


def data_root() -> Path:
    """`$ALFWORLD_DATA`, or alfworld's own default `~/.cache/alfworld`. Never created here."""
    return Path(os.environ.get("ALFWORLD_DATA") or DEFAULT_DATA_DIR).expanduser()


def split_dir_name(split: str) -> str:
    """The folder of a split: `seen` -> `valid_seen`; the folder names themselves are accepted too."""
    if split in SPLIT_DIRS:
        return SPLIT_DIRS[split]
    if split in SPLIT_DIRS.values():
        return split
    raise UnknownNameError("alfworld split", split, SPLIT_DIRS)
