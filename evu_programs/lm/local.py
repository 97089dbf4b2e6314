"""The embedded local model: a llama.cpp server (xllamacpp) behind a `dspy.LM`.

`local_lm()` starts one server per model per process on first use (thread-safe), in a child
process (`lm.server_process`: the weights load off this process's GIL), on 127.0.0.1 with a port
the server picks itself, and returns a `dspy.LM` that talks to it
through DSPy's own OpenAI-compatible client (`EmbeddedEngine`; no LiteLLM, whose import costs
about 5 s). The server is reused by every later call and stopped at exit (or by
`shutdown_local_servers()`).

The LM's model string is `openai/<key>` with `<key>` from `LOCAL_MODELS` (e.g.
`openai/gemma3-270m`), or `openai/gguf-<stem>-<hash>` for a GGUF file given as `gguf:PATH`
(`gguf_lm`; the hash covers the file's size, time and ends): it names the weights, so DSPy
cache entries differ per model, while the port (held by the engine, which DSPy leaves out of
cache keys) may change from run to run. A call's grammar travels in `metadata` and reaches the
server as llama.cpp's `grammar` field (`lm.embedded_engine`).

The server keeps llama.cpp's prompt cache on (a step's prompt shares its long prefix with the
last one), serves usage counts (`prompt_tokens`, `completion_tokens`) with every response and
logprobs when a call asks for them (`logprobs=True`, optionally `top_logprobs`).
`warm_prompt_cache` fills its slot with the instructions prefix before the first episode: from
a slot file in the run's cache dir when an earlier run saved one, else by processing it (and
saving it there); see `evu_programs.lm.slots`.
Threads: `EVU_LOCAL_THREADS` (default: all cores but one). Model: `EVU_LOCAL_MODEL` or the
`name` argument (default `DEFAULT_LOCAL_MODEL`).
"""

from __future__ import annotations

import atexit
import os
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from evu_programs.lm.embedded_engine import LOCAL_API_KEY, EmbeddedEngine
from evu_programs.lm.local_models import LocalModel, content_key, gguf_model, resolve_local
from evu_programs.lm.server_process import ServerProcess, ServerSpec, spec_for, take_early
from evu_programs.lm.slots import WarmResult, warm_prefix

if TYPE_CHECKING:
    import dspy

__all__ = [
    "gguf_lm",
    "local_lm",
    "local_server_url",
    "shutdown_local_servers",
    "stop_local_server",
    "warm_prompt_cache",
    "start_warming",
    "warm_instructions",
    "LOCAL_API_KEY",
]

DEFAULT_MAX_TOKENS = 256


@dataclass
class _Running:
    process: ServerProcess  # the child process that serves the model
    url: str  # http://127.0.0.1:<port>
    pid: int
    model: LocalModel
    staging: Path  # the server's slot_save_path: slot files pass through it, private to this server
    identity: dict[str, Any]  # what a saved slot must have been made with (`_identity`)


_lock = threading.Lock()
_servers: dict[str, _Running] = {}
# Servers inherited through fork() belong to the parent: a child must never stop them.
_inherited: list[_Running] = []


def _identity(model: LocalModel, spec: ServerSpec) -> dict[str, Any]:
    """What a saved slot of `model` must have been made with: the weights' content, the chat
    template, the llama.cpp build and the settings that shape the cache (the thread count too:
    llama.cpp's sums differ with it, and so did 3-4 of 12 greedy completions, measured here)."""
    from importlib import metadata

    return {
        "model": model.name,
        "weights": content_key(Path(spec.weights)),
        "template": "<the file's own>" if model.jinja else model.chat_template,
        "xllamacpp": metadata.version("xllamacpp"),
        "n_ctx": model.n_ctx,
        "n_parallel": 1,
        "n_threads": spec.threads,
    }


def _start(model: LocalModel) -> _Running:
    """Serve `model` from a child process: the one `evu run` spawned early for the same
    settings, else a new one; returns once it listens."""
    spec = spec_for(model)
    process = take_early(spec) or ServerProcess(spec)
    url, staging = process.ready()
    return _Running(
        process=process,
        url=url,
        pid=os.getpid(),
        model=model,
        staging=staging,
        identity=_identity(model, spec),
    )


def local_server_url(name: str | LocalModel | None = None) -> str:
    """Start (once per process) the server for local model `name` (a `LOCAL_MODELS` key, or a
    `LocalModel` such as `gguf_model(path)`) and return its base URL."""
    model = resolve_local(name)
    with _lock:
        running = _servers.get(model.name)
        if running is None or running.pid != os.getpid():  # a forked child starts its own
            if running is not None:
                _inherited.append(running)
            running = _servers[model.name] = _start(model)
        return running.url


def local_lm(name: str | LocalModel | None = None, **lm_kwargs: Any) -> dspy.LM:
    """A `dspy.LM` for the embedded local model `name` (default `DEFAULT_LOCAL_MODEL`).

    Starts the model's server on first use and reuses it afterwards. Defaults: temperature 0,
    `max_tokens` 256, DSPy cache on; `lm_kwargs` override them or add LM arguments.
    Raises `MissingDependencyError` (message: the install command) when xllamacpp or the
    weights are missing, `UnknownNameError` for a name not in `LOCAL_MODELS`."""
    model = resolve_local(name)
    url = local_server_url(model)
    os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")
    import dspy

    kwargs: dict[str, Any] = {"temperature": 0.0, "max_tokens": DEFAULT_MAX_TOKENS, "cache": True}
    kwargs.update(lm_kwargs)
    engine = EmbeddedEngine(url, timeout=kwargs.pop("timeout", None))  # a client setting: the engine's
    return dspy.LM(f"openai/{model.name}", engine=engine, **kwargs)


def gguf_lm(path: str | Path, **lm_kwargs: Any) -> dspy.LM:
    """A `dspy.LM` for the GGUF file at `path` (`--model gguf:PATH`), served by the embedded
    llama.cpp exactly as the packaged models are (grammar, logprobs, prompt cache), rendering
    prompts with the file's own chat template. Its model string is `openai/gguf-<stem>-<hash>`.
    A missing or unreadable file raises `MissingDataError` (one line)."""
    return local_lm(gguf_model(path), **lm_kwargs)


def _served_url(lm: Any) -> str:
    """The server address `lm` talks to: its `EmbeddedEngine`'s, else its `api_base` (without
    `/v1`), else ""."""
    engine = getattr(lm, "engine", None)
    if isinstance(engine, EmbeddedEngine):
        return engine.url
    return str(getattr(lm, "kwargs", {}).get("api_base") or "").removesuffix("/v1").rstrip("/")


def _running_behind(lm: Any) -> _Running | None:
    """The server this process started that `lm` (a `dspy.LM` of `local_lm`) talks to, if any."""
    base = _served_url(lm)
    with _lock:
        for running in _servers.values():
            if running.url == base and running.pid == os.getpid():
                return running
    return None


def _run_cache_dir() -> Path | None:
    """The DSPy disk cache's folder of this process (the run's `--cache-dir` once the run set it
    up), or None when DSPy is not loaded or keeps no disk cache."""
    cache = getattr(sys.modules.get("dspy"), "cache", None)
    directory = getattr(getattr(cache, "disk_cache", None), "directory", None)
    return Path(directory) if directory else None


def warm_instructions(
    lm: Any, system: str, cache_dir: str | Path | None = None, *, persist: bool = True
) -> WarmResult | None:
    """Fill the slot of the embedded server behind `lm` with the prefix every first prompt with
    system message `system` starts with (`slots.warm_prefix`): restored from the slot file saved
    in `cache_dir`'s `slots/` folder for the same model, template and prefix tokens, else
    processed and saved there. `cache_dir` defaults to DSPy's disk cache folder (the run's);
    `persist=False` processes the prefix and reads or writes no file. None when `lm` is not
    served by this process; a failure is a `WarmResult`, never raised."""
    running = _running_behind(lm)
    if running is None:
        return None
    folder = None if not persist else Path(cache_dir) if cache_dir is not None else _run_cache_dir()
    return warm_prefix(running.url, running.staging, running.identity, system, folder)


def warm_prompt_cache(lm: Any, system: str, cache_dir: str | Path | None = None) -> bool:
    """Have the embedded server behind `lm` hold `system`'s prefix in its prompt cache before the
    first real request (`warm_instructions` when this process serves `lm`; otherwise one request
    of one generated token, outside DSPy's cache). Returns False when `lm` is not an embedded
    model or warming failed (warming is optional)."""
    import json
    import urllib.request

    done = warm_instructions(lm, system, cache_dir)
    if done is not None:
        return done.how != "failed"
    base = _served_url(lm)
    if not base.startswith("http://127.0.0.1"):
        return False
    body = {"messages": [{"role": "system", "content": system}, {"role": "user", "content": "."}],
            "max_tokens": 1, "temperature": 0.0}  # fmt: skip
    request = urllib.request.Request(
        f"{base}/v1/chat/completions", json.dumps(body).encode(), {"Content-Type": "application/json"}
    )
    try:
        with urllib.request.urlopen(request, timeout=300) as answer:
            return answer.status == 200
    except OSError:
        return False


def start_warming(lm: Any, system: str, cache_dir: str | Path | None = None) -> threading.Thread:
    """`warm_prompt_cache(lm, system, cache_dir)` in a daemon thread, started now; its thread.
    The calls of `lm`'s embedded engine wait until it has ended (one that raced it would take
    the server's only slot and leave the warm-up no prefix to save or restore into)."""
    done = threading.Event()
    engine = getattr(lm, "engine", None)
    if isinstance(engine, EmbeddedEngine):
        engine.hold_until(done)

    def work() -> None:
        try:
            warm_prompt_cache(lm, system, cache_dir)
        finally:
            done.set()

    thread = threading.Thread(target=work, name="evu-warm-prompt-cache", daemon=True)
    thread.start()
    return thread


def stop_local_server(name: str | LocalModel) -> bool:
    """Stop the server this process started for `name` (a `LOCAL_MODELS` key or a `LocalModel`,
    e.g. a GGUF snapshot replaced by a newer one); False when none was running. A later
    `local_server_url` for it starts anew."""
    key = name.name if isinstance(name, LocalModel) else name
    with _lock:
        running = _servers.get(key)
        if running is None or running.pid != os.getpid():
            return False
        del _servers[key]
    running.process.stop()
    return True


def shutdown_local_servers() -> None:
    """Stop every embedded server this process started; later `local_lm()` calls start anew."""
    with _lock:
        running = [r for r in _servers.values() if r.pid == os.getpid()]
        _inherited.extend(r for r in _servers.values() if r.pid != os.getpid())
        _servers.clear()
    for r in running:
        r.process.stop()
    running.clear()


atexit.register(shutdown_local_servers)
