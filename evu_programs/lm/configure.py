"""Model strings -> `dspy.LM` objects, and the DSPy disk cache location.

`local` (or `local:<name>`) is the embedded llama.cpp model; `hf:DIR` a transformers checkpoint
generating in-process (`evu_programs.lm.hf`); anything else is a LiteLLM model string
(`openai/...`, `anthropic/...`, `ollama_chat/...`, `hosted_vllm/...`)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import dspy

from evu_programs.errors import EvuError
from evu_programs.lm.backends import is_local, local_key

__all__ = [
    "check_model",
    "make_lm",
    "configure_cache",
    "default_cache_dir",
    "describe_lm",
    "is_local",
    "public_kwargs",
]

_configured: Path | None = None
_SECRET_KWARGS = {"api_key", "api_base", "base_url", "azure_ad_token", "aws_secret_access_key", "headers"}


def default_cache_dir() -> Path:
    """`EVU_CACHE_DIR`, else ~/.cache/evu_programs/dspy."""
    env = os.environ.get("EVU_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "evu_programs" / "dspy"


def configure_cache(cache_dir: str | Path | None = None) -> Path:
    """Point DSPy's disk cache (diskcache) at `cache_dir` (default: `default_cache_dir()`)."""
    global _configured
    path = (Path(cache_dir) if cache_dir else default_cache_dir()).resolve()
    if path == _configured:  # re-opening DSPy's cache costs ~0.3 s; nothing to change
        return path
    path.mkdir(parents=True, exist_ok=True)
    dspy.configure_cache(enable_disk_cache=True, enable_memory_cache=True, disk_cache_dir=str(path))
    _configured = path
    return path


def quiet_litellm() -> Any:
    """LiteLLM, imported with its own hints (provider lists, "Give Feedback" banners) kept off the
    terminal: the errors they decorate reach the user as one line of ours. Only remote models need
    LiteLLM; the embedded model's calls never import it (about 5 s saved at start)."""
    import litellm

    litellm.suppress_debug_info = True
    litellm.set_verbose = False
    return litellm


def _served_by_dspy(model: str) -> bool:
    """True when DSPy 3.4's own engine (not LiteLLM) would serve `model` with default settings,
    decided offline by DSPy's router; False when unsure (then LiteLLM checks the string)."""
    try:
        from dspy.clients.backend_selection import select_backend

        return bool(select_backend(dspy.LM(model, cache=False)).native)
    except Exception:  # noqa: BLE001 - another DSPy version, or a string its router refuses
        return False


def check_model(model: str) -> None:
    """Refuse a model string LiteLLM cannot route (one line); the embedded model and a trained
    checkpoint (`hf:DIR`, checked when it loads) pass."""
    if is_local(model) or model.startswith("hf:"):
        return
    if _served_by_dspy(model):  # DSPy's own client takes it: LiteLLM's import (~5 s) is not needed
        return
    litellm = quiet_litellm()
    try:
        litellm.get_llm_provider(model)
    except Exception:
        raise EvuError(
            f"unknown model {model!r}: give a LiteLLM model string such as 'openai/gpt-4o-mini', or 'local'"
        ) from None


def make_lm(
    model: str,
    *,
    temperature: float = 0.0,
    max_tokens: int | None = None,
    engine: str | None = None,
    retries: int | None = None,
    timeout: float | None = None,
    **kwargs: Any,
) -> dspy.BaseLM:
    """A DSPy LM for `model`; unknown providers fail here with a one-line `EvuError`.

    `engine` is DSPy's transport choice: None/"auto" lets DSPy pick (its own client for
    OpenAI-compatible endpoints, LiteLLM for the rest); "litellm" sends every call through LiteLLM.
    `retries` and `timeout` are DSPy's / LiteLLM's own (`num_retries`, `timeout` in seconds)."""
    if retries is not None:
        kwargs["num_retries"] = retries
    if timeout is not None:
        kwargs["timeout"] = timeout
    if is_local(model):
        from evu_programs.lm.local import local_lm

        extra = {"max_tokens": max_tokens} if max_tokens else {}
        return local_lm(local_key(model), temperature=temperature, **extra, **kwargs)
    if model.startswith("hf:"):
        from evu_programs.lm.hf import hf_lm

        return hf_lm(model[3:], temperature=temperature, **({"max_tokens": max_tokens} if max_tokens else {}))
    check_model(model)
    if engine not in (None, "auto", "litellm", "lm15"):
        raise EvuError(f"unknown engine {engine!r}; valid: auto, litellm, lm15")
    extra = {"engine": engine} if engine and engine != "auto" else {}
    return dspy.LM(model, temperature=temperature, max_tokens=max_tokens or 1024, **extra, **kwargs)


def public_kwargs(kwargs: dict[str, Any]) -> dict[str, Any]:
    """LM request settings with every credential and endpoint removed (safe to write to disk)."""
    return {
        k: v
        for k, v in kwargs.items()
        if k not in _SECRET_KWARGS and not k.startswith("api_") and v is not None
    }


def describe_lm(lm: dspy.BaseLM) -> tuple[str, dict[str, Any]]:
    """The model name and its request settings with every credential and endpoint removed."""
    kwargs = public_kwargs(getattr(lm, "kwargs", {}))
    engine = getattr(lm, "engine", None)
    if isinstance(engine, str):
        kwargs["engine"] = engine
    return str(getattr(lm, "model", type(lm).__name__)), kwargs
