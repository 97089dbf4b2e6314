"""A transformers checkpoint as a DSPy LM, generating in-process (`--model hf:DIR`).

`hf_lm(DIR)` returns a `dspy.LM` whose engine renders the request with the checkpoint's own
chat template, decodes greedily with `model.generate`, and reports the token counts. Everything
above the engine is DSPy's: the disk cache, callbacks, usage tracking and history.

Placement (`hf_placement`, `EVU_HF_DEVICE`): on the CPU the weights are fp32; on CUDA (the
default where a GPU is visible) they are bf16 where the GPU computes it, else fp16. The two read
different log-probabilities, so they never share a cache entry: the model string is
`hf/<folder name>@<fingerprint>` on the CPU and `hf/<folder name>@<fingerprint>~cuda-bf16` (or
`~cuda-fp16`) on a GPU. The fingerprint is a hash of the checkpoint's config and weight files, so
a retrained checkpoint in the same folder never replays cache entries of the old one either.

Each checkpoint is loaded once per process per placement and shared by every LM built on it;
one lock serialises generation (torch already uses every core, or the GPU, for one request).
Decoding is greedy whatever the temperature, so the same prompt always gets the same answer.
CPU threads: `EVU_LOCAL_THREADS`, else all cores but one, as for the embedded llama.cpp server
(on 2 busy cores, threads that wait on a descheduled peer make every step many times slower).

A request may carry a GBNF grammar (`--constrain format|actions`; `lm.backends.grammar_request`
puts it in the request's `metadata`): generation is then masked token by token by xgrammar
(`evu_programs.lm.hf_grammar`), so the completion is one the grammar admits and ends there."""

from __future__ import annotations

import hashlib
import threading
from pathlib import Path
from typing import Any

from evu_programs.errors import EvuError, MissingDataError, MissingDependencyError
from evu_programs.lm.engine_io import request_grammar, request_messages, text_response
from evu_programs.lm.ref import HF_PREFIX, HF_SERVED_PREFIX
from evu_programs.settings import HF_DEVICE
from evu_programs.util.dtypes import cuda_bf16, torch_dtype
from evu_programs.util.threads import compute_threads  # the embedded server's rule

__all__ = [
    "hf_lm",
    "hf_placement",
    "placement_suffix",
    "checkpoint_fingerprint",
    "CPU_PLACEMENT",
    "HF_PREFIX",
    "DEFAULT_MAX_TOKENS",
]

DEFAULT_MAX_TOKENS = 256
_WEIGHTS = ("*.safetensors", "*.bin")
_DEVICES = ("auto", "cpu", "cuda")
#: The placement whose model string carries no suffix: what every CPU run and cache before it read.
CPU_PLACEMENT = "cpu-fp32"
_loaded: dict[tuple[Path, str], tuple[Any, Any, threading.Lock]] = {}
_load_lock = threading.Lock()


def checkpoint_fingerprint(path: str | Path) -> str:
    """The first 12 hex digits of a sha256 over the checkpoint's config and weight files."""
    root = Path(path)
    digest = hashlib.sha256()
    files = [root / "config.json", *sorted(f for pattern in _WEIGHTS for f in root.glob(pattern))]
    for file in files:
        digest.update(file.name.encode())
        with file.open("rb") as handle:
            digest.update(hashlib.file_digest(handle, "sha256").digest())
    return digest.hexdigest()[:12]


def _check_checkpoint(path: Path) -> None:
    if not (path / "config.json").is_file():
        raise MissingDataError(f"{path} is not a transformers checkpoint (no config.json)")
    if not any(any(path.glob(pattern)) for pattern in _WEIGHTS):
        raise MissingDataError(f"{path} holds no weights (*.safetensors or *.bin)")


def hf_placement(device: str | None = None) -> str:
    """Where and in what dtype a checkpoint generates, as `<device>-<dtype>`: `device` (default
    `EVU_HF_DEVICE`) is `cpu`, `cuda` or `auto` (CUDA when torch sees a GPU, else the CPU; the
    CPU too when torch is missing, whose absence the first call then reports). The CPU computes
    in fp32, CUDA in bf16 where the GPU supports it, else fp16. An unknown device, or `cuda`
    with no GPU visible, is a one-line `EvuError`."""
    chosen = (device or str(HF_DEVICE.get())).strip().lower()
    if chosen not in _DEVICES:
        valid = ", ".join(_DEVICES)
        raise EvuError(f"unknown device {chosen!r} for --model hf:DIR (EVU_HF_DEVICE); valid: {valid}")
    if chosen == "cpu":
        return CPU_PLACEMENT
    try:
        import torch
    except ImportError:
        if chosen == "cuda":
            raise EvuError("EVU_HF_DEVICE=cuda needs torch with CUDA: it is not installed") from None
        return CPU_PLACEMENT
    if not torch.cuda.is_available():
        if chosen == "cuda":
            raise EvuError("EVU_HF_DEVICE=cuda, but torch sees no GPU (`auto` falls back to the CPU)")
        return CPU_PLACEMENT
    return f"cuda-{'bf16' if cuda_bf16() else 'fp16'}"


def placement_suffix(placement: str) -> str:
    """What `placement` adds to a model string or a stage identity: nothing for the CPU's fp32
    (so the names and cache entries made before placements existed stay valid), else `~<placement>`."""
    return "" if placement == CPU_PLACEMENT else f"~{placement}"


def _load(path: Path, name: str, placement: str) -> tuple[Any, Any, threading.Lock]:
    """The model, tokenizer and generation lock of checkpoint `path` as fingerprinted in `name`,
    on the device and in the dtype of `placement` (`hf_placement`)."""
    with _load_lock:
        if (path, name) not in _loaded:
            try:
                import torch
                from transformers import AutoModelForCausalLM, AutoTokenizer
            except ImportError as exc:
                raise MissingDependencyError(
                    f'--model hf:DIR needs torch and transformers: pip install -e ".[train]" ({exc})'
                ) from exc
            tokenizer = AutoTokenizer.from_pretrained(path, local_files_only=True)
            device, dtype = placement.split("-")
            weights = torch_dtype(dtype)
            model = AutoModelForCausalLM.from_pretrained(path, local_files_only=True, dtype=weights)
            model.to(device).eval()
            if device == "cpu":
                torch.set_num_threads(compute_threads())
            _loaded[(path, name)] = (model, tokenizer, threading.Lock())
        return _loaded[(path, name)]


class TransformersEngine:
    """A DSPy engine (`complete(Request) -> Response`) over a local transformers checkpoint."""

    def __init__(self, path: str | Path, name: str, placement: str = CPU_PLACEMENT):
        self.path = Path(path).resolve()
        self.name = name
        self.placement = placement

    def complete(self, request: Any) -> Any:
        """Greedy generation for one canonical DSPy request."""
        import torch

        messages = request_messages(request)
        model, tokenizer, lock = _load(self.path, self.name, self.placement)
        limit = request.config.max_tokens or DEFAULT_MAX_TOKENS
        ids = tokenizer.apply_chat_template(
            messages, add_generation_prompt=True, return_tensors="pt", return_dict=True
        ).to(model.device)
        stops = list(request.config.stop or ())
        eos = model.generation_config.eos_token_id
        eos = set(eos if isinstance(eos, list) else [eos]) - {None}
        grammar = request_grammar(request)
        processors = None
        if grammar is not None:
            from transformers import LogitsProcessorList

            from evu_programs.lm.hf_grammar import grammar_processor

            width = getattr(model.config, "vocab_size", None) or len(tokenizer)
            processors = LogitsProcessorList(
                [grammar_processor(tokenizer, grammar, vocab_size=width, stop_token_ids=sorted(eos) or None)]
            )
        top_k = request.config.logprobs  # None: no log-probabilities asked for
        with lock, torch.inference_mode():
            output = model.generate(
                **ids,
                logits_processor=processors,
                max_new_tokens=limit,
                do_sample=False,
                stop_strings=stops or None,
                tokenizer=tokenizer if stops else None,
                pad_token_id=tokenizer.pad_token_id or tokenizer.eos_token_id,
                return_dict_in_generate=True,
                output_logits=top_k is not None,
            )
        new = output.sequences[0, ids["input_ids"].shape[1] :]
        text = tokenizer.decode(new, skip_special_tokens=True)
        finished = len(new) < limit or (len(new) > 0 and int(new[-1]) in eos)
        logprobs = token_logprobs(tokenizer, new, output.logits, top_k) if top_k is not None else None
        return text_response(text, self.name, int(ids["input_ids"].shape[1]), len(new), finished, logprobs)

    def close(self) -> None:
        """Nothing to release per LM: the loaded checkpoint is shared by the process."""


def token_logprobs(tokenizer: Any, tokens: Any, logits: Any, top_k: int) -> tuple[Any, ...]:
    """Each generated token's log-probability and the `top_k` most likely tokens at its position,
    from the model's own next-token distribution (before any grammar mask), as DSPy's
    `TokenLogprob`s: what the logit probes read (`evu probe --model hf:DIR`)."""
    import torch
    from dspy.lm15 import TokenLogprob, TopLogprob

    found = []
    for token, step_logits in zip(tokens.tolist(), logits, strict=False):
        logp = torch.log_softmax(step_logits[0].float(), dim=-1)
        values, indices = torch.topk(logp, max(1, min(int(top_k), logp.shape[-1])))
        top = tuple(
            TopLogprob(token=tokenizer.decode([i]), logprob=float(v), token_id=int(i))
            for v, i in zip(values.tolist(), indices.tolist(), strict=True)
        )
        found.append(
            TokenLogprob(
                token=tokenizer.decode([token]), logprob=float(logp[token]), token_id=int(token), top=top
            )
        )
    return tuple(found)


def hf_lm(path: str | Path, *, device: str | None = None, **lm_kwargs: Any) -> Any:
    """A `dspy.LM` generating with the transformers checkpoint in `path` (greedy, cached), on
    `device` (`hf_placement`; default `EVU_HF_DEVICE`, i.e. a GPU where one is visible).

    Defaults: temperature 0, `max_tokens` 256, DSPy cache on; `lm_kwargs` override them.
    Raises `MissingDataError` when `path` is not a checkpoint, `EvuError` for a device it cannot
    use, and `MissingDependencyError` (on the first call) when torch or transformers is missing."""
    import dspy

    root = Path(path).expanduser().resolve()
    _check_checkpoint(root)
    placement = hf_placement(device)
    name = f"{HF_SERVED_PREFIX}{root.name}@{checkpoint_fingerprint(root)}{placement_suffix(placement)}"
    kwargs: dict[str, Any] = {"temperature": 0.0, "max_tokens": DEFAULT_MAX_TOKENS, "cache": True}
    kwargs.update(lm_kwargs)
    return dspy.LM(name, engine=TransformersEngine(root, name, placement), **kwargs)
