"""A transformers Llama checkpoint -> one GGUF file the embedded llama.cpp server runs (`gguf:PATH`).

`hf_to_gguf(DIR, OUT)` writes the checkpoint's hyperparameters, tokenizer (byte-level BPE as
llama.cpp's `gpt2` model: tokens, token types, merges, special ids, chat template) and weights
(f16 by default; f32, or q8_0, q5_0 or q4_0 blocks for the 2-D matrices) with the `gguf`
package. `gguf_of(DIR)` keeps that file next to the checkpoint (`DIR/model-f16.gguf`) and
rewrites it only when the weights are newer.

Two layout facts matter. transformers applies rotary embeddings to the two halves of each head
("rotate half") while llama.cpp's llama graph rotates adjacent pairs, so the rows of every head
of the Q and K projections are reordered on the way out (`_pairs_from_halves`; transformers'
own GGUF reader undoes exactly this). A model whose `lm_head` is tied to its embeddings gets no
`output.weight`: llama.cpp then reuses `token_embd.weight`.

Only `LlamaForCausalLM` (SmolLM2, the tests' tiny model) is supported; anything else is refused
in one line. The pre-tokenizer name llama.cpp needs (`tokenizer.ggml.pre`) is read off the
tokenizer's own pre-tokenizer: plain GPT-2 byte-level splitting is `gpt-2`, SmolLM2's hub
tokenizer (single digits split off first) is `smollm`; another one is refused rather than
tokenized differently from transformers."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from evu_programs.errors import EvuError, MissingDataError, MissingDependencyError
from evu_programs.fileio import atomic_target, claim_output

__all__ = ["DTYPES", "GGUF_MARK", "gguf_of", "hf_to_gguf", "written_by_us"]

DTYPES = ("f16", "f32", "q8_0", "q5_0", "q4_0")
#: The note every GGUF file of ours carries (key `general.generated_by`; `written_by_us` reads it).
GGUF_MARK = "evu_programs.gguf_export"
_MARK_KEY = "general.generated_by"
_ARCHS = ("LlamaForCausalLM",)
_WEIGHTS = ("*.safetensors", "*.bin")


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise MissingDataError(f"{path.parent} is not a transformers checkpoint (no {path.name})") from None
    except (OSError, ValueError) as exc:
        raise MissingDataError(f"{path} cannot be read: {exc}") from None


def _check_config(config: dict[str, Any], root: Path) -> None:
    archs = config.get("architectures") or [config.get("model_type", "?")]
    if not any(a in _ARCHS for a in archs):
        raise EvuError(
            f"{root}: GGUF export supports {', '.join(_ARCHS)} only, not {', '.join(map(str, archs))}"
        )
    if config.get("attention_bias") or config.get("mlp_bias"):
        raise EvuError(f"{root}: GGUF export supports Llama without attention or MLP biases")
    rope = config.get("rope_parameters") or config.get("rope_scaling") or {}
    kind = rope.get("rope_type") or rope.get("type") or "default"
    if kind != "default":
        raise EvuError(f"{root}: GGUF export supports plain rotary embeddings, not rope_type {kind!r}")


def _rope_theta(config: dict[str, Any]) -> float:
    rope = config.get("rope_parameters") or {}
    return float(rope.get("rope_theta") or config.get("rope_theta") or 10000.0)


def _pre_tokenizer(root: Path) -> str:
    """llama.cpp's name for the tokenizer's pre-tokenizer (see the module docstring)."""
    spec = _read_json(root / "tokenizer.json").get("pre_tokenizer") or {}
    steps = spec.get("pretokenizers", []) if spec.get("type") == "Sequence" else [spec]
    kinds = [s.get("type") for s in steps]
    if kinds == ["ByteLevel"] and steps[0].get("use_regex", True):
        return "gpt-2"
    if (
        kinds == ["Digits", "ByteLevel"]
        and steps[0].get("individual_digits")
        and steps[1].get("use_regex", True)
    ):
        return "smollm"
    raise EvuError(f"{root}: GGUF export knows no llama.cpp pre-tokenizer for {kinds or 'none'}")


def _pairs_from_halves(weight: Any, heads: int) -> Any:
    """Reorder each head's rows from transformers' rotate-half order (first half, second half)
    to llama.cpp's adjacent pairs: row i of the first half and row i of the second half become
    rows 2i and 2i+1."""
    rows, cols = weight.shape
    half = rows // heads // 2
    return weight.reshape(heads, 2, half, cols).swapaxes(1, 2).reshape(rows, cols)


def _state_dict(root: Path) -> Iterator[tuple[str, Any]]:
    """(name, float32 numpy array) of every weight file in `root`, one tensor at a time."""
    import torch

    files = sorted(f for pattern in _WEIGHTS for f in root.glob(pattern))
    if not files:
        raise MissingDataError(f"{root} holds no weights (*.safetensors or *.bin)")
    if any(f.suffix == ".safetensors" for f in files):
        from safetensors import safe_open

        for file in (f for f in files if f.suffix == ".safetensors"):
            with safe_open(str(file), framework="pt") as handle:
                for name in handle.keys():
                    yield name, handle.get_tensor(name).to(torch.float32).numpy()
        return
    for file in files:
        for name, tensor in torch.load(file, map_location="cpu", weights_only=True).items():
            yield name, tensor.to(torch.float32).numpy()


def _vocab(root: Path, n_vocab: int) -> tuple[list[str], list[int], dict[str, bool], str | None]:
    """Tokens in id order, their GGUF token types, whether transformers adds BOS / EOS to a text
    it encodes, and the chat template."""
    import gguf
    from transformers import AutoTokenizer

    tokenizer = AutoTokenizer.from_pretrained(root, local_files_only=True)
    by_id = {i: t for t, i in tokenizer.get_vocab().items()}
    added = tokenizer.added_tokens_decoder
    tokens, types = [], []
    for i in range(n_vocab):
        if i not in by_id:  # the embedding matrix is wider than the vocabulary
            tokens.append(f"[PAD{i}]")
            types.append(int(gguf.TokenType.UNUSED))
        elif i in added:
            tokens.append(by_id[i])
            kind = gguf.TokenType.CONTROL if added[i].special else gguf.TokenType.USER_DEFINED
            types.append(int(kind))
        else:
            tokens.append(by_id[i])
            types.append(int(gguf.TokenType.NORMAL))
    probe = tokenizer("a b")["input_ids"]
    adds = {
        "bos": bool(probe) and tokenizer.bos_token_id is not None and probe[0] == tokenizer.bos_token_id,
        "eos": bool(probe) and tokenizer.eos_token_id is not None and probe[-1] == tokenizer.eos_token_id,
    }
    template = tokenizer.chat_template if isinstance(tokenizer.chat_template, str) else None
    return tokens, types, adds, template


def _target_type(array: Any, dtype: str) -> tuple[Any, Any]:
    """(data, raw GGML type or None) for one tensor: 1-D tensors (norms) stay f32."""
    import gguf
    import numpy as np

    if array.ndim < 2 or dtype == "f32":
        return array.astype(np.float32), None
    if dtype.startswith("q"):
        qtype = getattr(gguf.GGMLQuantizationType, dtype.upper())
        if array.shape[-1] % gguf.GGML_QUANT_SIZES[qtype][0] == 0:  # whole blocks, as gguf sizes them
            return gguf.quants.quantize(array.astype(np.float32), qtype), qtype
    return array.astype(np.float16), None


def _file_type(dtype: str) -> int:
    import gguf

    return int({"f32": gguf.LlamaFileType.ALL_F32, "f16": gguf.LlamaFileType.MOSTLY_F16,
                "q8_0": gguf.LlamaFileType.MOSTLY_Q8_0, "q5_0": gguf.LlamaFileType.MOSTLY_Q5_0,
                "q4_0": gguf.LlamaFileType.MOSTLY_Q4_0}[dtype])  # fmt: skip


def written_by_us(path: str | Path) -> bool:
    """True when `path` is a GGUF file this module wrote (it carries `GGUF_MARK`)."""
    try:
        import gguf

        field = gguf.GGUFReader(str(path)).fields.get(_MARK_KEY)
        return field is not None and field.contents() == GGUF_MARK
    except Exception:  # not a GGUF file, unreadable, or no gguf package: not ours
        return False


def hf_to_gguf(hf_dir: str | Path, out: Path, *, dtype: str = "f16", overwrite: bool = False) -> Path:
    """Write the Llama checkpoint in `hf_dir` as the GGUF file `out` and return `out`.

    `dtype`: f16 (default), f32, or q8_0, q5_0, q4_0 (2-D weights in 8-, 5- or 4-bit blocks of
    32; norms stay f32; 4 bits change some greedy choices of a 135M model). A file
    already at `out` is replaced only when this function wrote it (or `overwrite`). Raises
    `EvuError` (one line) for a missing checkpoint, another architecture or tokenizer, or a
    file it must not replace; `MissingDependencyError` without the `train` extra."""
    if dtype not in DTYPES:
        raise EvuError(f"unknown GGUF dtype {dtype!r}; valid: {', '.join(DTYPES)}")
    root = Path(hf_dir).expanduser().resolve()
    if not root.is_dir():
        raise MissingDataError(f"{root} is not a transformers checkpoint folder")
    out = Path(out).expanduser()
    claim_output(out, overwrite=overwrite, ours=written_by_us)
    config = _read_json(root / "config.json")
    _check_config(config, root)
    pre = _pre_tokenizer(root)
    try:
        import gguf
    except ImportError as exc:
        raise MissingDependencyError(
            f'GGUF export needs the gguf package: pip install -e ".[train]" ({exc})'
        ) from exc

    blocks = int(config["num_hidden_layers"])
    heads = int(config["num_attention_heads"])
    kv_heads = int(config.get("num_key_value_heads") or heads)
    hidden = int(config["hidden_size"])
    head_dim = int(config.get("head_dim") or hidden // heads)
    n_vocab = int(config["vocab_size"])
    tied = bool(config.get("tie_word_embeddings", False))
    tokens, types, adds, template = _vocab(root, n_vocab)
    names = gguf.get_tensor_name_map(gguf.MODEL_ARCH.LLAMA, blocks)
    special = gguf.SpecialVocab(root, load_merges=True, n_vocab=n_vocab)
    special.add_special_token = {}  # written below from what transformers does
    special.chat_template = None  # the tokenizer's own template, written below
    if not special.merges:
        raise EvuError(f"{root}: the tokenizer has no BPE merges (GGUF export needs a byte-level BPE)")

    with atomic_target(out) as tmp:
        writer = gguf.GGUFWriter(str(tmp), gguf.MODEL_ARCH_NAMES[gguf.MODEL_ARCH.LLAMA])
        writer.add_string(_MARK_KEY, GGUF_MARK)
        writer.add_name(root.name)
        writer.add_context_length(int(config.get("max_position_embeddings") or 2048))
        writer.add_embedding_length(hidden)
        writer.add_block_count(blocks)
        writer.add_feed_forward_length(int(config["intermediate_size"]))
        writer.add_head_count(heads)
        writer.add_head_count_kv(kv_heads)
        writer.add_rope_dimension_count(head_dim)
        if head_dim * heads != hidden:
            writer.add_key_length(head_dim)
            writer.add_value_length(head_dim)
        writer.add_rope_freq_base(_rope_theta(config))
        writer.add_layer_norm_rms_eps(float(config.get("rms_norm_eps") or 1e-6))
        writer.add_vocab_size(n_vocab)
        writer.add_file_type(_file_type(dtype))
        writer.add_tokenizer_model("gpt2")
        writer.add_tokenizer_pre(pre)
        writer.add_token_list(tokens)
        writer.add_token_types(types)
        special.add_to_gguf(writer, quiet=True)
        writer.add_add_bos_token(adds["bos"])
        writer.add_add_eos_token(adds["eos"])
        if template:
            writer.add_chat_template(template)
        for name, array in _state_dict(root):
            if name.endswith("rotary_emb.inv_freq") or (tied and name == "lm_head.weight"):
                continue
            if name.endswith("self_attn.q_proj.weight"):
                array = _pairs_from_halves(array, heads)
            elif name.endswith("self_attn.k_proj.weight"):
                array = _pairs_from_halves(array, kv_heads)
            target = names.get_name(name, try_suffixes=(".weight", ".bias"))
            if target is None:
                raise EvuError(f"{root}: no GGUF name for tensor {name!r}")
            data, raw = _target_type(array, dtype)
            writer.add_tensor(target, data, raw_dtype=raw)
        writer.write_header_to_file()
        writer.write_kv_data_to_file()
        writer.write_tensors_to_file()
        writer.close()
    return out


def _newest_weights(root: Path) -> float:
    files = [root / "config.json", *(f for pattern in _WEIGHTS for f in root.glob(pattern))]
    return max((f.stat().st_mtime for f in files if f.is_file()), default=0.0)


def gguf_of(hf_dir: str | Path, *, dtype: str = "f16") -> Path:
    """The GGUF file of checkpoint `hf_dir`, kept in it as `model-<dtype>.gguf`: written on the
    first call, rewritten when the config or weights are newer than it, else reused as it is.
    Serve it with `--model gguf:<path>`."""
    root = Path(hf_dir).expanduser().resolve()
    target = root / f"model-{dtype}.gguf"
    if target.is_file() and written_by_us(target) and target.stat().st_mtime >= _newest_weights(root):
        return target
    return hf_to_gguf(root, target, dtype=dtype)
