"""Per-call accounting of LM use (messages, completion, tokens, cache hits, latency).

A `CallMeter` is a DSPy callback installed with `dspy.context` around one decision, so
it sees only that thread's calls; fresh-call tokens come from DSPy's usage tracker, and a
call that added no usage was served from the cache. DSPy's cache keeps no usage, so the
meter files each fresh call's usage in that same cache under a key of its own, and a cached
call reports the tokens of the call it replays (flagged `cached`, never as zero)."""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import dspy
from dspy.utils.callback import BaseCallback
from dspy.utils.usage_tracker import UsageTracker

from evu_programs.records import LMCall

__all__ = ["CallMeter"]


def _usage_count(tracker: UsageTracker) -> int:
    return sum(len(v) for v in tracker.usage_data.values())


def _usage_key(instance: Any, messages: list[dict[str, Any]], kwargs: dict[str, Any]) -> dict[str, str]:
    settings = {**getattr(instance, "kwargs", {}), **kwargs}
    settings = {k: v for k, v in settings.items() if not k.startswith("api_") and k != "base_url"}
    blob = json.dumps([getattr(instance, "model", ""), messages, settings], sort_keys=True, default=str)
    return {"evu_usage_of": hashlib.sha256(blob.encode()).hexdigest()}


def _reasoning(usage: dict[str, Any]) -> int:
    details = usage.get("completion_tokens_details") or {}
    return int((details.get("reasoning_tokens") if isinstance(details, dict) else 0) or 0)


def _completion_text(outputs: Any) -> str:
    if isinstance(outputs, list) and outputs:
        first = outputs[0]
        return (first.get("text") or "") if isinstance(first, dict) else str(first)
    return ""


class CallMeter(BaseCallback):
    """Records every LM call made inside `meter.scope(step, constraint)`."""

    def __init__(self) -> None:
        self.calls: list[LMCall] = []
        self._tracker = UsageTracker()
        self._open: dict[str, tuple[float, int, list[dict[str, Any]]]] = {}
        self._step = ""
        self._constraint = "none"

    @contextmanager
    def scope(self, step: str, constraint: str = "none") -> Iterator[CallMeter]:
        """Meter the calls made in this block under the name `step`."""
        self._step, self._constraint = step, constraint
        callbacks = [*dspy.settings.get("callbacks", []), self]
        with dspy.context(callbacks=callbacks, usage_tracker=self._tracker):
            yield self

    def on_lm_start(self, call_id: str, instance: Any, inputs: dict[str, Any]) -> None:
        messages = inputs.get("messages") or [{"role": "user", "content": inputs.get("prompt") or ""}]
        cached_lm = getattr(instance, "cache", False)  # usage is filed only where replays can happen
        key = _usage_key(instance, list(messages), dict(inputs.get("kwargs") or {})) if cached_lm else None
        self._open[call_id] = (time.perf_counter(), _usage_count(self._tracker), list(messages), key)

    def on_lm_end(self, call_id: str, outputs: Any | None, exception: Exception | None = None) -> None:
        started, before, messages, key = self._open.pop(call_id, (time.perf_counter(), 0, [], None))
        fresh = [u for entries in self._tracker.usage_data.values() for u in entries]
        fresh = fresh[before:] if len(fresh) > before else []
        usage = fresh[-1] if fresh else {}
        if key is not None and exception is None and dspy.cache is not None:
            if fresh:
                dspy.cache.put(
                    key,
                    {
                        "prompt_tokens": usage.get("prompt_tokens"),
                        "completion_tokens": usage.get("completion_tokens"),
                        "reasoning_tokens": _reasoning(usage),
                    },
                )
            else:
                usage = dspy.cache.get(key) or {}
        self.calls.append(
            LMCall(
                step=self._step,
                messages=[{"role": m.get("role", ""), "content": m.get("content", "")} for m in messages],
                completion=_completion_text(outputs),
                prompt_tokens=int(usage.get("prompt_tokens") or 0),
                completion_tokens=int(usage.get("completion_tokens") or 0),
                reasoning_tokens=int(usage.get("reasoning_tokens") or _reasoning(usage)),
                cached=exception is None and not fresh,
                latency_s=time.perf_counter() - started,
                constraint=self._constraint,
            )
        )

    def take(self) -> list[LMCall]:
        """The calls recorded since the last take()."""
        calls, self.calls = self.calls, []
        return calls
