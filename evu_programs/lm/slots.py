"""The embedded model's instructions prefix, kept on disk between runs (llama.cpp slot files).

Every episode's first prompt starts with the same system message (the program's instructions),
and processing it costs the embedded model several seconds on 2 cores. `warm_prefix` makes the
server's only slot hold exactly that prefix: it restores the slot from a file in the cache dir
when one was saved for the same model, template and prefix tokens, and otherwise processes the
prefix once and saves the slot there for the next run.

How it is done with llama.cpp's own server:

- the prefix tokens are the longest common prefix of the prompts the server renders
  (`/apply-template`) and tokenizes (`/tokenize`) for the system message followed by a few
  unlike user messages, so a real first prompt starts with all of them;
- the slot is filled with those tokens only (`/completion` with the token list, one token
  generated and never decoded into the cache): with a sliding-window model (Gemma 3) a saved slot
  keeps only the window's last cells, and a cached prefix longer than what the next prompt shares
  could not be reused after a restore;
- `/slots/0?action=save|restore` writes and reads the slot file in the server's
  `slot_save_path`, a folder private to the server (`staging`); the file is published into
  `<cache dir>/slots/<key>.bin` by an atomic rename, and linked (or copied) back to restore it.

The key (`state_key`) hashes the served model's identity (weights, chat template, llama.cpp
build, context settings) and the exact prefix tokens. A restored slot gives the same
completions as one filled by processing the prefix: it holds the same cache cells.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
import urllib.error
import urllib.request
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

__all__ = [
    "SLOTS_FOLDER",
    "MAX_SLOT_FILES",
    "WarmResult",
    "common_prefix",
    "prefix_tokens",
    "state_key",
    "slot_file",
    "warm_prefix",
    "prune",
]

#: The folder of the cache dir that holds the saved slots.
SLOTS_FOLDER = "slots"
#: Most slot files kept in one cache dir (least recently used removed first); ~10-20 MB each.
MAX_SLOT_FILES = 16
# User messages unlike each other in their first characters: the longest prefix their prompts
# share ends where the system message's part of the prompt ends, for any real user message.
_PROBES = (".", "Goal: a", "[[ ## x ## ]]\n1")
_SLOT = 0  # the server runs one slot (`n_parallel = 1`)

How = Literal["restored", "computed", "unsaved", "failed"]


@dataclass(frozen=True)
class WarmResult:
    """What `warm_prefix` did: `how` is "restored" (from the cache dir), "computed" (processed
    and saved), "unsaved" (processed, but the slot could not be saved) or "failed" (the slot
    holds nothing useful; the run goes on without it); `tokens` the prefix length, `seconds`
    the wall time, `file` the slot file in the cache dir (None when there is none)."""

    how: How
    tokens: int
    seconds: float
    file: Path | None = None


def _post(url: str, path: str, body: Mapping[str, Any], timeout: float = 300.0) -> dict[str, Any]:
    """POST `body` as JSON to the server; its JSON answer. Raises OSError (an HTTP error included)
    or ValueError (an answer that is not JSON)."""
    request = urllib.request.Request(
        f"{url}{path}", json.dumps(body).encode(), {"Content-Type": "application/json"}
    )
    with urllib.request.urlopen(request, timeout=timeout) as answer:
        got = json.loads(answer.read())
    if not isinstance(got, dict):
        raise ValueError(f"{path}: the server answered {type(got).__name__}, not an object")
    return got


def common_prefix(sequences: Sequence[Sequence[int]]) -> list[int]:
    """The longest list every one of `sequences` starts with ([] for no sequences)."""
    if not sequences:
        return []
    first = sequences[0]
    n = min(len(s) for s in sequences)
    for seq in sequences[1:]:
        i = 0
        while i < n and seq[i] == first[i]:
            i += 1
        n = i
    return list(first[:n])


def prefix_tokens(url: str, system: str, timeout: float = 60.0) -> list[int]:
    """The tokens every first prompt with system message `system` starts with, as the server at
    `url` renders (its chat template) and tokenizes (special tokens included) its prompts. The
    probes are tokenized at once (the server tokenizes in its HTTP threads: ~30-80 ms each for a
    2,600-character message here)."""
    from concurrent.futures import ThreadPoolExecutor

    def tokens_of(probe: str) -> list[int]:
        messages = [{"role": "system", "content": system}, {"role": "user", "content": probe}]
        prompt = _post(url, "/apply-template", {"messages": messages}, timeout)["prompt"]
        asked = {"content": prompt, "add_special": True, "parse_special": True}
        return [int(t) for t in _post(url, "/tokenize", asked, timeout)["tokens"]]

    with ThreadPoolExecutor(len(_PROBES)) as pool:
        return common_prefix(list(pool.map(tokens_of, _PROBES)))


def state_key(identity: Mapping[str, Any], tokens: Sequence[int]) -> str:
    """A hex digest naming one slot state: the served model's `identity` (weights, template,
    llama.cpp build, settings; JSON-serialisable values) and the exact prefix `tokens`."""
    digest = hashlib.sha256(json.dumps(dict(identity), sort_keys=True, default=str).encode())
    digest.update(b"\0")
    digest.update(",".join(str(int(t)) for t in tokens).encode())
    return digest.hexdigest()[:32]


def slot_file(cache_dir: Path, key: str) -> Path:
    """Where the slot state named `key` lives in `cache_dir`."""
    return cache_dir / SLOTS_FOLDER / f"{key}.bin"


def prune(folder: Path, keep: int = MAX_SLOT_FILES) -> list[Path]:
    """Remove all but the `keep` most recently used slot files of `folder` (a restore touches its
    file); the removed paths. Files another process removed meanwhile are skipped."""
    files = []
    for path in folder.glob("*.bin"):
        try:
            files.append((path.stat().st_mtime, path))
        except OSError:
            continue
    files.sort(reverse=True)
    removed = []
    for _, path in files[keep:]:
        try:
            path.unlink()
            removed.append(path)
        except OSError:
            continue
    return removed


def _link_or_copy(source: Path, target: Path) -> None:
    """Put `source`'s content at `target` (a hard link when both are on one file system)."""
    target.unlink(missing_ok=True)
    try:
        os.link(source, target)
    except OSError:
        shutil.copyfile(source, target)


def _publish(staged: Path, target: Path) -> None:
    """Move the server's slot file into the cache dir atomically: readers see all of it or none."""
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f"{target.name}.{os.getpid()}.tmp")
    try:
        try:
            os.replace(staged, tmp)  # same file system: a rename
        except OSError:
            shutil.copyfile(staged, tmp)
            staged.unlink(missing_ok=True)
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)


def _fill(url: str, tokens: list[int]) -> None:
    """Process `tokens` into the slot: one token is generated, and never decoded into the cache."""
    _post(url, "/completion", {"prompt": tokens, "n_predict": 1, "temperature": 0.0, "cache_prompt": True})


def _restore(url: str, staging: Path, saved: Path, n_tokens: int) -> bool:
    """Fill the slot from `saved`; True when it now holds the `n_tokens` prefix tokens."""
    name = saved.name
    try:
        _link_or_copy(saved, staging / name)
    except OSError:  # removed by another process's pruning, or unreadable
        return False
    try:
        got = _post(url, f"/slots/{_SLOT}?action=restore", {"filename": name})
    except (OSError, ValueError):
        return False
    finally:
        (staging / name).unlink(missing_ok=True)
    if got.get("n_restored") != n_tokens:
        return False
    try:
        os.utime(saved)  # recently used: kept by `prune`
    except OSError:
        pass
    return True


def _compute_and_save(url: str, staging: Path, tokens: list[int], target: Path) -> How:
    """Process `tokens` into the slot and save the slot as `target`; what was done."""
    try:
        _post(
            url, "/completion", {"prompt": tokens, "n_predict": 1, "temperature": 0.0, "cache_prompt": True}
        )
    except (OSError, ValueError):
        return "failed"
    staged = staging / target.name
    try:
        saved = _post(url, f"/slots/{_SLOT}?action=save", {"filename": target.name})
        # Another request may have reached the slot in between: save only the prefix itself.
        if saved.get("n_saved") != len(tokens):
            return "unsaved"
        _publish(staged, target)
    except (OSError, ValueError):
        return "unsaved"
    finally:
        staged.unlink(missing_ok=True)
    prune(target.parent)
    # Run from the saved state itself, as every later run will: the first run's completions are
    # then the later runs' to the last bit (a restored slot resumes from one of its checkpoints,
    # a few tokens short of the prefix, and a batch of another length rounds differently).
    _restore(url, staging, target, len(tokens))
    return "computed"


def warm_prefix(
    url: str, staging: Path, identity: Mapping[str, Any], system: str, cache_dir: Path | None
) -> WarmResult:
    """Make the slot of the server at `url` hold the prefix of every first prompt with system
    message `system`: restored from `cache_dir` when saved there for the same `identity` and
    tokens, else processed (and saved there). `staging` is the server's `slot_save_path`.
    `cache_dir` None: processed, nothing read or written. Never raises: a failure is a result."""
    started = time.perf_counter()

    def result(how: How, n: int, file: Path | None = None) -> WarmResult:
        return WarmResult(how, n, time.perf_counter() - started, file)

    try:
        tokens = prefix_tokens(url, system)
    except (OSError, ValueError, KeyError, TypeError):
        return result("failed", 0)
    if cache_dir is None:
        try:
            _post(
                url,
                "/completion",
                {"prompt": tokens, "n_predict": 1, "temperature": 0.0, "cache_prompt": True},
            )
        except (OSError, ValueError):
            return result("failed", len(tokens))
        return result("unsaved", len(tokens))
    target = slot_file(cache_dir, state_key(identity, tokens))
    if target.is_file() and _restore(url, staging, target, len(tokens)):
        return result("restored", len(tokens), target)
    how = _compute_and_save(url, staging, tokens, target)
    return result(how, len(tokens), target if how == "computed" else None)
