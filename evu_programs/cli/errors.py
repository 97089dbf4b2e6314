"""How the CLI ends on a user error: one line on stderr, exit code 2, no traceback."""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from evu_programs.errors import EvuError
from evu_programs.runs.secrets import redact

__all__ = ["fail", "user_errors", "check_out_dir"]

EXIT_OK, EXIT_EPISODE_ERRORS, EXIT_BAD_INPUT = 0, 1, 2


def fail(message: str) -> None:
    """Print `message` (redacted, first line only) and exit 2."""
    first = redact(str(message)).strip().splitlines()[0] if str(message).strip() else "error"
    print(f"evu: error: {first}", file=sys.stderr, flush=True)
    raise typer.Exit(EXIT_BAD_INPUT)


def check_out_dir(out: Path) -> None:
    """Refuse an output path that cannot be a run directory (a file, an unwritable place)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise EvuError(f"--out {out} is a file, not a run directory: choose a directory")
    probe = out
    while not probe.exists():  # the nearest existing ancestor must take new entries
        probe = probe.parent
    if not probe.is_dir():
        raise EvuError(f"--out {out}: {probe} is a file, not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise EvuError(f"--out {out}: cannot write in {probe}")
    for name in ("manifest.json", "episodes.jsonl"):
        if (out / name).exists() and not os.access(out / name, os.R_OK):
            raise EvuError(f"--out {out}: cannot read {out / name}")
    if out.is_dir():
        _check_ours(out)


def _check_ours(out: Path) -> None:
    """A directory holding something other than a run of ours is refused, never overwritten."""
    from pydantic import ValidationError

    from evu_programs.records import EpisodeRecord
    from evu_programs.runs.config import RunManifest

    manifest, episodes = out / "manifest.json", out / "episodes.jsonl"
    ours = {"manifest.json", "episodes.jsonl", "manifest.json.tmp", "episodes.jsonl.tmp"}
    others = sorted(p.name for p in out.iterdir() if p.name not in ours)
    if others and not manifest.exists():
        raise EvuError(f"--out {out} holds other files ({others[0]}, ...) and no run: choose a new directory")
    if manifest.exists():
        try:
            RunManifest.model_validate_json(manifest.read_text(encoding="utf-8"))
        except (ValidationError, ValueError, UnicodeDecodeError) as exc:
            raise EvuError(f"--out {out}: manifest.json is not a run manifest of ours") from exc
    if episodes.exists():
        text = episodes.read_text(encoding="utf-8", errors="replace")
        lines = [ln for ln in text.splitlines() if ln.strip()]
        for line in lines[:-1]:  # only the last line may be torn (by a kill)
            try:
                EpisodeRecord.model_validate_json(line)
            except (ValidationError, ValueError) as exc:
                raise EvuError(f"--out {out}: episodes.jsonl holds lines that are not episodes") from exc


def user_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Decorate a command so that an `EvuError` ends it with `fail()`."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except EvuError as exc:
            fail(str(exc))

    return wrapper
