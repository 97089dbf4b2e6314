"""Reading SFT data: TRL conversational JSONL, as `evu export` writes it.

Two formats are accepted, one per file (TRL's own names):
- `messages`: `{"messages": [{"role": ..., "content": ...}, ...]}`, ending with the assistant turn;
- `prompt-completion`: `{"prompt": [...messages], "completion": [{"role": "assistant", ...}]}`.

Other keys on a line (export metadata) are kept out of the training set. A line that fits
neither format, a mix of formats, or an empty file is an `EvuError` naming the first bad line."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from evu_programs.errors import EvuError, MissingDataError

__all__ = ["SFTData", "read_sft_data", "FORMATS"]

FORMATS = ("messages", "prompt-completion")
_ROLES = {"system", "user", "assistant"}


class SFTData(BaseModel):
    """The samples of one data file, in one format, with only TRL's columns."""

    path: Path
    format: str
    samples: list[dict[str, list[dict[str, str]]]]


def _messages(value: Any, where: str, name: str) -> list[dict[str, str]]:
    if not isinstance(value, list) or not value:
        raise EvuError(f"{where}: {name!r} must be a non-empty list of {{role, content}} messages")
    out = []
    for message in value:
        if not isinstance(message, dict) or message.get("role") not in _ROLES:
            raise EvuError(f"{where}: every message in {name!r} needs a role of system, user or assistant")
        if not isinstance(message.get("content"), str):
            raise EvuError(f"{where}: every message in {name!r} needs a text content")
        out.append({"role": message["role"], "content": message["content"]})
    return out


def _sample(row: Any, where: str) -> tuple[str, dict[str, list[dict[str, str]]]]:
    if not isinstance(row, dict):
        raise EvuError(f"{where}: expected a JSON object")
    if "messages" in row:
        messages = _messages(row["messages"], where, "messages")
        if messages[-1]["role"] != "assistant":
            raise EvuError(f"{where}: the last message must be the assistant's (the training target)")
        return "messages", {"messages": messages}
    if "prompt" in row and "completion" in row:
        prompt = _messages(row["prompt"], where, "prompt")
        completion = _messages(row["completion"], where, "completion")
        if any(m["role"] != "assistant" for m in completion):
            raise EvuError(f"{where}: the completion must hold assistant messages only")
        return "prompt-completion", {"prompt": prompt, "completion": completion}
    raise EvuError(
        f"{where}: not TRL conversational data: expected 'messages', or 'prompt' and 'completion' "
        "(write it with `evu export --format messages|prompt-completion`)"
    )


def _resolve(path: Path) -> Path:
    if path.is_dir():
        files = sorted(path.glob("*.jsonl"))
        if len(files) != 1:
            raise MissingDataError(f"{path} is a directory with {len(files)} .jsonl files: name one")
        return files[0]
    if not path.is_file():
        raise MissingDataError(f"no such data file: {path}")
    return path


def read_sft_data(path: str | Path) -> SFTData:
    """Read and check an SFT JSONL file (or a directory holding exactly one)."""
    source = _resolve(Path(path))
    samples, kinds = [], set()
    with source.open(encoding="utf-8") as handle:
        for number, line in enumerate(handle, 1):
            if not line.strip():
                continue
            where = f"{source.name} line {number}"
            try:
                row = json.loads(line)
            except json.JSONDecodeError as exc:
                raise EvuError(f"{where}: not JSON ({exc.msg})") from exc
            kind, sample = _sample(row, where)
            kinds.add(kind)
            if len(kinds) > 1:
                raise EvuError(f"{where}: mixes the messages and prompt-completion formats in one file")
            samples.append(sample)
    if not samples:
        raise EvuError(f"{source} holds no samples")
    return SFTData(path=source, format=kinds.pop(), samples=samples)
