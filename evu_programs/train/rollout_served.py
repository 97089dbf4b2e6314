"""Rollouts sampled by a server instead of the live torch model (`--rollout-engine llama.cpp|openai|sglang`).

`ServedPolicy` is a `PolicyLM` whose completions come from an HTTP server: `generate` renders the
prompt with the checkpoint's own chat template (`PolicyLM.prompt_ids`), sends it as token ids,
reads back the sampled token ids and, where the server reports them, their log-probabilities,
and decodes the text from those ids with the same tokenizer, so the program sees, and the
update trains on, exactly the tokens the server sampled. Sampling draws from the whole tempered
distribution (top-k, top-p and min-p off, no penalties), as the torch engine does. A subclass
says how one request is made (`complete`) and how the live weights reach the server (`sync`,
called at the start and after every optimiser step).

No lock is held around a request: the episodes of a step (`--workers` threads) each wait on
their own HTTP call, and the server interleaves or batches them as it can. The weights change
only between steps (`grpo._train_step` plays every episode, then updates, then syncs).

Log-probabilities: `Sample.logprobs` has one entry per completion token, NaN where the server
reported none for that token (llama.cpp reports none for a token that ends inside a UTF-8
character); an empty list when it reported none at all. The loss corrects for the gap between
the server's and the trainer's log-probabilities (`grpo_loss.tis_weights`).

`LlamaCppPolicy` (`--rollout-engine llama.cpp`) is the snapshot route: after each optimiser step
`sync()` writes the live weights as a GGUF (`evu_programs.lm.gguf_export`) and serves it on the
embedded llama.cpp server, stopping the previous one. It uses llama.cpp's native `/completion`
route, the one that returns every sampled token id (its OpenAI route names only the tokens it
reports log-probabilities for), and asks for the post-sampling probabilities (`n_probs`,
`post_sampling_probs`): with the truncations off they are the tempered distribution's, the one
the trainer computes. The OpenAI-compatible engine with LoRA adapter sync is
`rollout_openai.OpenAIPolicy`; SGLang's, with the same sync, is `rollout_sglang.SGLangPolicy`."""

from __future__ import annotations

import json
import math
import shutil
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from evu_programs.errors import EvuError
from evu_programs.train.rollout_lm import PolicyLM, Sample

__all__ = [
    "ServedCompletion",
    "ServedPolicy",
    "LlamaCppPolicy",
    "post_json",
    "align_logprobs",
    "with_eos",
    "read_llama_cpp",
]

UNKNOWN = float("nan")  # a token the server reported no log-probability for


@dataclass(frozen=True)
class ServedCompletion:
    """What a server sampled for one request."""

    ids: list[int]  # the completion's token ids, EOS included when it ended on one
    logprobs: list[float]  # one per id (NaN: not reported), or [] when none was reported
    finished: bool  # ended on EOS or a stop string, not cut at the token limit


def post_json(url: str, body: dict[str, Any], timeout: float = 900.0, api_key: str | None = None) -> bytes:
    """POST `body` as JSON to `url` and return the answer's bytes; one-line `EvuError`s for an
    unreachable server and for an error status (with the server's own message). `api_key` is
    sent as a bearer token (never in an error message)."""
    headers = {"Content-Type": "application/json"}
    if api_key:
        headers["Authorization"] = f"Bearer {api_key}"
    request = urllib.request.Request(url, json.dumps(body).encode(), headers)
    try:
        with urllib.request.urlopen(request, timeout=timeout) as answer:
            return bytes(answer.read())
    except urllib.error.HTTPError as exc:
        detail = exc.read().decode(errors="replace").strip().replace("\n", " ")[:300]
        raise EvuError(f"the rollout server answered {exc.code} to {url}: {detail}") from None
    except OSError as exc:
        raise EvuError(f"the rollout server at {url} did not answer ({exc})") from None


def align_logprobs(ids: list[int], reported: list[tuple[int, float]]) -> list[float]:
    """One log-probability per id of `ids` from the server's `(id, logprob)` entries, which are
    in order but may skip tokens (NaN there); [] when nothing lines up."""
    out, at = [UNKNOWN] * len(ids), 0
    for token, logprob in reported:
        while at < len(ids) and ids[at] != token:
            at += 1
        if at == len(ids):
            break
        out[at], at = logprob, at + 1
    return out if any(not math.isnan(v) for v in out) else []


def with_eos(ids: list[int], logprobs: list[float], eos_id: int) -> tuple[list[int], list[float]]:
    """`ids` with the EOS a server stopped on but left out appended (torch's output keeps it),
    and `logprobs` with an unknown entry for it (still [] when none was reported)."""
    return [*ids, int(eos_id)], [*logprobs, UNKNOWN] if logprobs else []


class ServedPolicy(PolicyLM):
    """A `PolicyLM` sampled by a server: subclasses implement `complete` and `sync` (and `close`)."""

    timeout = 900.0  # seconds one request may take (a long completion on a busy CPU server)

    def complete(self, prompt: list[int], limit: int, temperature: float, stops: list[str],
                 seed: int) -> ServedCompletion:  # fmt: skip
        """Ask the server for one completion of `prompt` (token ids)."""
        raise NotImplementedError

    def generate(
        self, messages: list[dict[str, str]], limit: int, temperature: float, stops: list[str] | None = None
    ) -> Sample:
        """Sample one completion from the server (greedy when `temperature` is 0), with the
        log-probabilities it reported. Holds no lock: requests of several threads overlap."""
        prompt = self.prompt_ids(messages)
        done = self.complete(prompt, limit, temperature, list(stops or []), self.next_seed())
        text = self.tokenizer.decode(done.ids, skip_special_tokens=True)
        return Sample(prompt, done.ids, done.logprobs, text, temperature, done.finished)

    @property
    def eos_ids(self) -> set[int]:
        """The checkpoint's end-of-sequence token ids."""
        return set(self._eos)


class LlamaCppPolicy(ServedPolicy):
    """Sampled by the embedded llama.cpp server from GGUF snapshots of the live weights (in
    `snapshots`, written as `dtype`: f16, or f32 to serve the weights unrounded)."""

    def __init__(self, model: Any, tokenizer: Any, *, snapshots: Path, dtype: str = "f16", **settings: Any):
        super().__init__(model, tokenizer, **settings)
        self.snapshots, self.dtype = Path(snapshots), dtype
        self._served: Any = None  # the LocalModel of the snapshot being served
        self._url = ""
        self._version = 0
        try:
            self.sync()
        except BaseException:
            shutil.rmtree(self.snapshots, ignore_errors=True)
            raise

    def sync(self) -> None:
        """Serve the live weights: write them as a GGUF snapshot, start its server, stop the last."""
        from evu_programs.lm.gguf_export import hf_to_gguf
        from evu_programs.lm.local import local_server_url, stop_local_server
        from evu_programs.lm.local_models import gguf_model

        with self.lock:
            self._version += 1
            folder = self.snapshots / "weights"
            if folder.exists():
                shutil.rmtree(folder)
            self.model.save_pretrained(folder)
            self.tokenizer.save_pretrained(folder)
            gguf = hf_to_gguf(folder, self.snapshots / f"policy-{self._version:04d}.gguf", dtype=self.dtype)
            served, previous = gguf_model(gguf), self._served
            self._url = local_server_url(served)
            self._served = served
            if previous is not None:
                stop_local_server(previous)
                Path(previous.locate()).unlink(missing_ok=True)

    def close(self) -> None:
        """Stop the snapshot's server and remove the snapshots folder."""
        from evu_programs.lm.local import stop_local_server

        if self._served is not None:
            stop_local_server(self._served)
            self._served = None
        shutil.rmtree(self.snapshots, ignore_errors=True)

    def complete(self, prompt: list[int], limit: int, temperature: float, stops: list[str],
                 seed: int) -> ServedCompletion:  # fmt: skip
        """One request to llama.cpp's native `/completion` route."""
        body = {
            "prompt": prompt,
            "n_predict": limit,
            "temperature": temperature,
            "top_k": 0,
            "top_p": 1.0,
            "min_p": 0.0,
            "seed": seed,
            "stop": stops,
            "return_tokens": True,
            "cache_prompt": True,
            "n_probs": 1,
            "post_sampling_probs": True,  # after the sampler chain: the tempered distribution
        }
        reply = json.loads(post_json(f"{self._url}/completion", body, self.timeout))
        return read_llama_cpp(reply, self.tokenizer.eos_token_id, limit)


def read_llama_cpp(reply: dict[str, Any], eos: int | None, limit: int) -> ServedCompletion:
    """A `ServedCompletion` from llama.cpp's `/completion` answer: its `tokens` (EOS added when it
    stopped on one: llama.cpp leaves it out, torch's output keeps it), `completion_probabilities`
    aligned with them by id."""
    ids = [int(i) for i in reply.get("tokens") or []]
    reported = []
    for entry in reply.get("completion_probabilities") or []:
        prob = entry.get("prob")
        if prob is not None and "id" in entry:
            reported.append((int(entry["id"]), math.log(prob) if prob > 0 else UNKNOWN))
        elif entry.get("logprob") is not None and "id" in entry:
            reported.append((int(entry["id"]), float(entry["logprob"])))
    logprobs = align_logprobs(ids, reported)
    if reply.get("stop_type") == "eos" and eos is not None:
        ids, logprobs = with_eos(ids, logprobs, eos)
    finished = reply.get("stop_type") != "limit" and len(ids) < limit
    return ServedCompletion(ids, logprobs, finished)
