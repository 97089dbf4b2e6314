"""The check every resumable trainer (SFT, GRPO/PPO) makes before it continues a run: the
settings it is given are those the run started with, but for the ones that may change."""

from __future__ import annotations

from collections.abc import Collection, Mapping
from pathlib import Path
from typing import Any

from evu_programs.errors import EvuError

__all__ = ["refuse_other_settings"]


def refuse_other_settings(
    out: Path, saved: Mapping[str, Any], given: Mapping[str, Any], may_change: Collection[str]
) -> None:
    """Refuse, in one line naming them, the settings of `given` (a config dump) that differ from
    `saved` (the dump the run in `out` started with), leaving out those in `may_change`."""
    changed = sorted(
        k for k in set(saved) | set(given) if k not in may_change and saved.get(k) != given.get(k)
    )
    if changed:
        raise EvuError(f"--resume: {out} was started with other settings: {', '.join(changed)}")
