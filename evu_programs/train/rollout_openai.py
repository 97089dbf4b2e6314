"""Rollouts sampled by an OpenAI-compatible server that loads LoRA adapters (`--rollout-engine openai`).

`OpenAIPolicy(model, tokenizer, url=..., adapters=...)` samples from the server at `url` (its
OpenAI base URL, ending in `/v1`, e.g. `vllm serve ... --enable-lora`). The policy is a PEFT
model (`--lora-r`); its weights reach the server as LoRA adapters:

- `sync()` (at the start and after every optimiser step) saves the adapter with
  `save_pretrained` into `adapters/<name>-vNNNN`, asks the server to load it
  (`POST {url}/load_lora_adapter`, `{"lora_name", "lora_path"}`), then unloads the previous one
  (`POST {url}/unload_lora_adapter`) and removes its folder. A fresh name per version, so no
  server ever answers from a stale adapter cached under the same name;
- every request names the adapter loaded last (`"model": "<name>-vNNNN"`).

The server reads the adapter from `lora_path`, so `adapters` must be a folder it sees at the
same path (the same machine, or a shared file system). A server started with an API key (vLLM's
`--api-key`) gets the key from `EVU_ROLLOUT_API_KEY` as a bearer token on every request; the key
is read from the environment only, so it never reaches a config, a log or an error message.

A request (`POST {url}/completions`) sends the prompt as token ids and asks for the sampled
token ids and their log-probabilities (`logprobs: 1`, vLLM's `return_token_ids` and
`return_tokens_as_token_ids`), with every truncation and penalty off and the episode's seed.
The ids are read from the answer's `token_ids`, else from `logprobs.tokens` written as
`token_id:N`, else from `logprobs.content[].id`; an answer with none of them is an error rather
than a guess (re-tokenizing the text could train on tokens the server never sampled). The
log-probabilities are read from `logprobs.token_logprobs` (or `logprobs.content[].logprob`).
vLLM reports the raw model's log-probabilities unless started with
`--logprobs-mode processed_logprobs` (after temperature: the distribution it sampled from,
which the importance-sampling correction needs)."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

from evu_programs.errors import EvuError
from evu_programs.settings import ROLLOUT_API_KEY
from evu_programs.train.rollout_served import UNKNOWN, ServedCompletion, ServedPolicy, post_json, with_eos

__all__ = ["OpenAIPolicy", "read_completion"]


class OpenAIPolicy(ServedPolicy):
    """A LoRA policy sampled by the OpenAI-compatible server at `url`, its adapter saved under
    `adapters` and loaded into the server after every update."""

    engine = "openai"  # the --rollout-engine it is

    def __init__(self, model: Any, tokenizer: Any, *, url: str, adapters: Path, **settings: Any):
        if not hasattr(model, "peft_config"):
            raise EvuError(f"--rollout-engine {self.engine} syncs LoRA adapters: train with --lora-r")
        super().__init__(model, tokenizer, **settings)
        self.url = url.rstrip("/")
        self.adapters = Path(adapters).absolute()
        self.prefix = self.policy_name
        self._key = ROLLOUT_API_KEY.get()  # None when unset; kept on the policy, written nowhere
        self._adapter: str | None = None  # the name requests use: the adapter loaded last
        self._version = 0
        try:
            self.sync()
        except BaseException:
            self._tidy()
            raise

    @property
    def adapter(self) -> str | None:
        """The name of the adapter the server samples from now."""
        return self._adapter

    def sync(self) -> None:
        """Save the live adapter under a new name, load it into the server, unload the last."""
        self._version += 1
        name = f"{self.prefix}-v{self._version:04d}"
        folder = self.adapters / name
        with self.lock:  # the weights do not change while they are written
            self.model.save_pretrained(folder)
        post_json(f"{self.url}/load_lora_adapter", {"lora_name": name, "lora_path": str(folder)},
                  self.timeout, self._key)  # fmt: skip
        previous, self._adapter = self._adapter, name
        if previous is not None:
            self._unload(previous)

    def _unload(self, name: str) -> None:
        post_json(f"{self.url}/unload_lora_adapter", {"lora_name": name}, self.timeout, self._key)
        shutil.rmtree(self.adapters / name, ignore_errors=True)

    def close(self) -> None:
        """Unload the last adapter (if the server still answers) and remove the saved adapters."""
        try:
            if self._adapter is not None:
                self._unload(self._adapter)
        except EvuError:
            pass  # the server is gone: nothing is left loaded
        finally:
            self._adapter = None
            self._tidy()

    def _tidy(self) -> None:
        """Remove this policy's adapter folders, and `adapters` itself once empty (it may be a
        shared folder given by --rollout-adapters: nothing else in it is touched)."""
        for folder in self.adapters.glob(f"{self.prefix}-v*"):
            shutil.rmtree(folder, ignore_errors=True)
        try:
            self.adapters.rmdir()
        except OSError:
            pass  # not empty, or never made

    def complete(self, prompt: list[int], limit: int, temperature: float, stops: list[str],
                 seed: int) -> ServedCompletion:  # fmt: skip
        """One `POST {url}/completions` request, naming the adapter loaded last."""
        body = {
            "model": self._adapter,
            "prompt": prompt,
            "max_tokens": limit,
            "temperature": temperature,
            "top_p": 1.0,
            "top_k": -1,  # off on vLLM (0 too on recent versions), SGLang and llama.cpp
            "min_p": 0.0,
            "repetition_penalty": 1.0,
            "presence_penalty": 0.0,
            "frequency_penalty": 0.0,
            "seed": seed,
            "stop": stops,
            "logprobs": 1,
            "return_token_ids": True,
            "return_tokens_as_token_ids": True,
        }
        reply = json.loads(post_json(f"{self.url}/completions", body, self.timeout, self._key))
        return read_completion(reply, self.eos_ids, self.tokenizer.eos_token_id)


def _token_id(token: Any) -> int | None:
    if isinstance(token, str) and token.startswith("token_id:"):
        try:
            return int(token.removeprefix("token_id:"))
        except ValueError:
            return None
    return None


def read_completion(reply: dict[str, Any], eos: set[int], eos_id: int | None = None) -> ServedCompletion:
    """A `ServedCompletion` from an OpenAI `/v1/completions` answer (its first choice); see the
    module's text for where the ids and log-probabilities are read from. A completion that
    stopped on EOS (finish_reason `stop` without a `stop_reason`) whose ids leave the EOS out
    gets `eos_id` appended, as torch's output keeps it."""
    choices = reply.get("choices") or []
    if not choices:
        raise EvuError(f"the rollout server's answer has no choices: {json.dumps(reply)[:200]}")
    choice = choices[0]
    info = choice.get("logprobs") or {}
    tokens, content = info.get("tokens") or [], info.get("content") or []
    found = [_token_id(t) for t in tokens]
    if isinstance(choice.get("token_ids"), list):
        ids = [int(i) for i in choice["token_ids"]]
    elif tokens and all(i is not None for i in found):
        ids = [int(i) for i in found if i is not None]
    elif content and all("id" in e for e in content):
        ids = [int(e["id"]) for e in content]
    else:
        raise EvuError(
            "the rollout server returned no token ids of its completion (vLLM gives them with "
            "return_token_ids or return_tokens_as_token_ids)"
        )
    values = info.get("token_logprobs") if tokens else [e.get("logprob") for e in content]
    logprobs: list[float] = []
    if values and len(values) == len(ids):
        logprobs = [UNKNOWN if v is None else float(v) for v in values]
        if all(math.isnan(v) for v in logprobs):
            logprobs = []
    reason = choice.get("finish_reason")
    if reason == "stop" and choice.get("stop_reason") is None and eos_id is not None:
        if not ids or ids[-1] not in eos:
            ids, logprobs = with_eos(ids, logprobs, eos_id)
    finished = reason == "stop" or (bool(ids) and ids[-1] in eos)
    return ServedCompletion(ids, logprobs, finished)
