"""The run directory: `manifest.json` + `episodes.jsonl` (one finished episode per line).

Lines are appended and fsync'ed as episodes finish, so a crash or SIGKILL loses at most
the episode in flight; a torn last line is ignored on read and dropped on resume."""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path

from pydantic import ValidationError

from evu_programs.records import EpisodeRecord
from evu_programs.runs.config import RunManifest

__all__ = ["RunStore", "read_episodes"]

MANIFEST, EPISODES = "manifest.json", "episodes.jsonl"


def read_episodes(path: Path) -> list[EpisodeRecord]:
    """Every readable record of an episodes file, the last one kept per episode_id."""
    found: dict[str, EpisodeRecord] = {}
    if not path.exists():
        return []
    for line in path.read_text(encoding="utf-8").splitlines():
        if not line.strip():
            continue
        try:
            record = EpisodeRecord.model_validate_json(line)
        except (ValidationError, ValueError):
            continue  # a line torn by a kill
        found[record.episode_id] = record
    return list(found.values())


class RunStore:
    """Writes one run directory; thread-safe appends."""

    def __init__(self, out: Path):
        self.out = Path(out)
        self.episodes_path = self.out / EPISODES
        self._lock = threading.Lock()

    def write_manifest(self, manifest: RunManifest) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        tmp = self.out / (MANIFEST + ".tmp")
        tmp.write_text(manifest.model_dump_json(indent=2), encoding="utf-8")
        os.replace(tmp, self.out / MANIFEST)

    def existing(self) -> list[EpisodeRecord]:
        return read_episodes(self.episodes_path)

    def keep_only(self, records: list[EpisodeRecord]) -> None:
        """Rewrite the episodes file atomically with exactly `records` (used by resume)."""
        self.out.mkdir(parents=True, exist_ok=True)
        tmp = self.out / (EPISODES + ".tmp")
        with tmp.open("w", encoding="utf-8") as fh:
            for record in records:
                fh.write(record.model_dump_json() + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.episodes_path)

    def append(self, record: EpisodeRecord) -> None:
        line = record.model_dump_json() + "\n"
        with self._lock, self.episodes_path.open("a", encoding="utf-8") as fh:
            fh.write(line)
            fh.flush()
            os.fsync(fh.fileno())


def load_manifest(out: Path) -> RunManifest | None:
    path = Path(out) / MANIFEST
    return RunManifest.model_validate(json.loads(path.read_text())) if path.exists() else None
