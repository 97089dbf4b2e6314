"""The SFT file formats an export writes, each a row shape plus a writer.

- `messages`: TRL's conversational layout, `{"messages": [system, user, ..., assistant]}`;
- `prompt-completion`: TRL's conversational prompt-completion layout,
  `{"prompt": [system, user, ...], "completion": [assistant]}`;
- `sharegpt`: LLaMA-Factory's sharegpt layout, `{"conversations": [{"from": "human"|"gpt",
  "value": ...}], "system": ...}`, with a `dataset_info.json` entry written beside the file;
- `verl`: a parquet file with a `messages` column (verl's multi-turn SFT dataset).

JSON formats are JSON Lines for `.jsonl` and one JSON array for `.json`; verl is `.parquet`."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from evu_programs.errors import EvuError, MissingDependencyError, UnknownNameError
from evu_programs.export.samples import Sample

__all__ = ["Format", "FORMATS", "get_format", "write_rows"]

_SHAREGPT_ROLES = {"user": "human", "assistant": "gpt"}


@dataclass(frozen=True)
class Format:
    """One export format: how a sample becomes a row, and which file endings it writes."""

    name: str
    row: Callable[[Sample], dict[str, Any]]
    suffixes: tuple[str, ...]
    description: str


def _messages(sample: Sample) -> dict[str, Any]:
    return {"messages": sample.messages}


def _prompt_completion(sample: Sample) -> dict[str, Any]:
    return {"prompt": sample.prompt, "completion": [{"role": "assistant", "content": sample.completion}]}


def _sharegpt(sample: Sample) -> dict[str, Any]:
    system = "\n\n".join(m["content"] for m in sample.messages if m["role"] == "system")
    turns = [
        {"from": _SHAREGPT_ROLES[m["role"]], "value": m["content"]}
        for m in sample.messages
        if m["role"] in _SHAREGPT_ROLES
    ]
    return {"conversations": turns, "system": system}


FORMATS: dict[str, Format] = {
    "messages": Format("messages", _messages, (".jsonl", ".json"), "TRL conversational (messages)"),
    "prompt-completion": Format(
        "prompt-completion", _prompt_completion, (".jsonl", ".json"), "TRL conversational prompt-completion"
    ),
    "sharegpt": Format("sharegpt", _sharegpt, (".json", ".jsonl"), "LLaMA-Factory sharegpt"),
    "verl": Format("verl", _messages, (".parquet",), "verl multi-turn SFT parquet (messages column)"),
}


def get_format(name: str) -> Format:
    """The format called `name`; an unknown name lists the valid ones."""
    if name not in FORMATS:
        raise UnknownNameError("export format", name, FORMATS)
    return FORMATS[name]


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def write_rows(fmt: Format, samples: Sequence[Sample], path: Path) -> None:
    """Write `samples` as `fmt` rows to `path` (its suffix picks JSON Lines, JSON or parquet)."""
    if path.suffix not in fmt.suffixes:
        raise EvuError(f"format {fmt.name} writes {' or '.join(fmt.suffixes)} files, not {path.name!r}")
    rows = [fmt.row(s) for s in samples]
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".jsonl":
        _atomic_text(path, "".join(json.dumps(r, ensure_ascii=False) + "\n" for r in rows))
    elif path.suffix == ".json":
        _atomic_text(path, json.dumps(rows, ensure_ascii=False, indent=1) + "\n")
    else:
        try:
            import datasets
        except ImportError as exc:
            raise MissingDependencyError('parquet export needs datasets: pip install -e ".[export]"') from exc
        tmp = path.with_name(path.name + ".tmp")
        datasets.Dataset.from_list(rows).to_parquet(str(tmp))
        os.replace(tmp, path)
    if fmt.name == "sharegpt":
        _write_dataset_info(path)


def _write_dataset_info(path: Path) -> None:
    """Add (or replace) this file's entry in `dataset_info.json` beside it, as LLaMA-Factory reads it."""
    info_path = path.parent / "dataset_info.json"
    info = json.loads(info_path.read_text()) if info_path.is_file() else {}
    info[path.stem] = {
        "file_name": path.name,
        "formatting": "sharegpt",
        "columns": {"messages": "conversations", "system": "system"},
        "tags": {"role_tag": "from", "content_tag": "value", "user_tag": "human", "assistant_tag": "gpt"},
    }
    _atomic_text(info_path, json.dumps(info, indent=2) + "\n")
