"""Shared checks of the reliability suite: a run directory read line by line."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

from evu_programs.records import EpisodeRecord

SECRET = "sk-reliab0123456789abcdefKEYXYZ"


def episode_lines(out: Path) -> list[EpisodeRecord]:
    """Every line of OUT/episodes.jsonl parsed (a line that does not parse fails the test)."""
    lines = (Path(out) / "episodes.jsonl").read_text(encoding="utf-8").splitlines()
    return [EpisodeRecord.model_validate_json(line) for line in lines if line.strip()]


def duplicates(records: list[EpisodeRecord]) -> int:
    """How many episode ids occur more than once."""
    return sum(n - 1 for n in Counter(r.episode_id for r in records).values() if n > 1)


def files_holding(root: Path, secret: str) -> list[str]:
    """Paths under `root` whose bytes contain `secret`."""
    return [str(p) for p in Path(root).rglob("*") if p.is_file() and secret.encode() in p.read_bytes()]


def manifest(out: Path) -> dict:
    return json.loads((Path(out) / "manifest.json").read_text())
