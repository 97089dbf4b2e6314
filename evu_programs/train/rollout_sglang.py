"""Rollouts sampled by an SGLang server that loads LoRA adapters (`--rollout-engine sglang`).

`SGLangPolicy(model, tokenizer, url=..., adapters=...)` samples from the SGLang server whose root
is `url` (`http://HOST:PORT`, no `/v1`: SGLang serves its adapter routes and its native
`/generate` at the root). The weights reach it as `OpenAIPolicy` sends them to vLLM: a LoRA
adapter saved under a new name after every update, loaded with `POST {url}/load_lora_adapter`
(`{"lora_name", "lora_path"}`), the previous one unloaded with `POST {url}/unload_lora_adapter`.

A request goes to the native `POST {url}/generate` route rather than the OpenAI one, because that
route takes the prompt as token ids (`input_ids`), names the adapter per request (`lora_path`
takes a loaded adapter's name) and returns every sampled token id with its log-probability
(`return_logprob`: `meta_info.output_token_logprobs`, one `[logprob, id, text]` per token). By
default SGLang reports the log-probabilities after the temperature (the distribution it drew
from, which the importance-sampling correction needs); the server variable
`SGLANG_RETURN_ORIGINAL_LOGPROB=1` would make them the raw model's, so leave it unset. The seed
goes as `sampling_seed`, which SGLang honours only when started with
`--enable-deterministic-inference`.

`read_sglang` reads an answer: the ids from `output_ids`, else from the log-probability entries;
`meta_info.finish_reason` says how it ended (`stop`, with the EOS id or the stop string it
matched, or `length`); an `abort` is an error in one line."""

from __future__ import annotations

import json
from typing import Any

from evu_programs.errors import EvuError
from evu_programs.train.rollout_openai import OpenAIPolicy
from evu_programs.train.rollout_served import ServedCompletion, align_logprobs, post_json, with_eos

__all__ = ["SGLangPolicy", "read_sglang"]


class SGLangPolicy(OpenAIPolicy):
    """A LoRA policy sampled by the SGLang server at `url` (its root), the adapter synced as for
    vLLM and each completion asked of SGLang's native `/generate`."""

    engine = "sglang"

    def complete(self, prompt: list[int], limit: int, temperature: float, stops: list[str],
                 seed: int) -> ServedCompletion:  # fmt: skip
        """One `POST {url}/generate` request, naming the adapter loaded last."""
        body = {
            "input_ids": prompt,
            "lora_path": self.adapter,
            "return_logprob": True,
            "sampling_params": {
                "max_new_tokens": limit,
                "temperature": temperature,
                "top_p": 1.0,
                "top_k": -1,  # the whole vocabulary
                "min_p": 0.0,
                "repetition_penalty": 1.0,
                "presence_penalty": 0.0,
                "frequency_penalty": 0.0,
                "stop": stops,
                "sampling_seed": seed,
                "skip_special_tokens": False,
                "no_stop_trim": True,
            },
        }
        reply = json.loads(post_json(f"{self.url}/generate", body, self.timeout, self._key))
        return read_sglang(reply, self.eos_ids, self.tokenizer.eos_token_id)


def read_sglang(reply: Any, eos: set[int], eos_id: int | None = None) -> ServedCompletion:
    """A `ServedCompletion` from SGLang's `/generate` answer for one prompt (see the module's
    text). A completion that stopped on EOS whose ids leave the EOS out gets `eos_id` appended,
    as torch's output keeps it."""
    if isinstance(reply, list):  # a batch answer: ours holds one prompt
        reply = reply[0] if reply else {}
    meta = reply.get("meta_info") or {}
    entries = meta.get("output_token_logprobs") or []
    if isinstance(reply.get("output_ids"), list):
        ids = [int(i) for i in reply["output_ids"]]
    elif entries and all(isinstance(e, (list, tuple)) and len(e) > 1 for e in entries):
        ids = [int(e[1]) for e in entries]
    else:
        raise EvuError(
            "the SGLang server returned no token ids of its completion (asked with return_logprob: "
            f"{json.dumps(reply)[:200]})"
        )
    reported = [(int(e[1]), float(e[0])) for e in entries if e and e[0] is not None]
    logprobs = align_logprobs(ids, reported)
    finish = meta.get("finish_reason") or {}
    kind = finish.get("type") if isinstance(finish, dict) else finish
    if kind == "abort":
        detail = finish.get("message") if isinstance(finish, dict) else None
        raise EvuError(f"the SGLang server aborted the request: {detail or json.dumps(finish)[:200]}")
    matched = finish.get("matched") if isinstance(finish, dict) else None
    if kind == "stop" and isinstance(matched, int) and matched in eos and eos_id is not None:
        if not ids or ids[-1] not in eos:
            ids, logprobs = with_eos(ids, logprobs, eos_id)
    finished = kind == "stop" or (bool(ids) and ids[-1] in eos)
    return ServedCompletion(ids, logprobs, finished)
