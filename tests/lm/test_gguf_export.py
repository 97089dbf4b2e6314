"""A transformers checkpoint written as GGUF (`hf_to_gguf`) and served by the embedded llama.cpp
(`gguf:PATH`): same tokens, same greedy text, same log-probabilities, same chat prompt as the
transformers engine; grammars reach it; bad input fails in one line; no foreign file is replaced.

The checkpoint is the tests' tiny offline Llama (byte-level BPE, SmolLM2's special tokens and chat
template). Freshly initialised, its logits are nearly flat and every position predicts the same
token, which would hide a wrong Q/K layout; its matrices are therefore redrawn with a larger
spread (seeded), so the greedy continuation changes token by token and depends on attention."""

from __future__ import annotations

import json
import os
import urllib.request
from pathlib import Path

import dspy
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("gguf")
transformers = pytest.importorskip("transformers")

import evu_programs as evu  # noqa: E402
from evu_programs.errors import EvuError, MissingDataError  # noqa: E402
from evu_programs.fileio import OutputExistsError  # noqa: E402
from evu_programs.lm.backends import check_backend, constraint_kwargs, is_gguf, is_local  # noqa: E402
from evu_programs.lm.gguf_export import gguf_of, hf_to_gguf, written_by_us  # noqa: E402
from evu_programs.lm.local_models import gguf_served_name  # noqa: E402
from evu_programs.prompting.gbnf.builder import FieldFormat, build_gbnf  # noqa: E402
from evu_programs.prompting.gbnf.matcher import gbnf_accepts  # noqa: E402
from evu_programs.prompting.parsing import parse_labelled  # noqa: E402
from evu_programs.testing.lightenv import LIGHT_SPEC, make_tasks  # noqa: E402
from tests.helpers import build_tiny_base, evu_in_process  # noqa: E402

TEXTS = [
    "You are in the hallway. The door to the kitchen is closed. Goal: reach the kitchen.",
    "Thought: I should open the door first.\nAction: open door to kitchen",
    "look around, go north, take apple 2 from table 13, put it in fridge 1",
] * 10
MESSAGES = [
    [
        {"role": "system", "content": "You play a text game."},
        {"role": "user", "content": "Goal: open door 12."},
    ],
    [{"role": "user", "content": "look around"}],  # no system message: the template adds its own
    [
        {"role": "system", "content": "Reply with a Thought line, then an Action line."},
        {"role": "user", "content": "You are in the hallway."},
        {"role": "assistant", "content": "Thought: go.\nAction: look around"},
        {"role": "user", "content": "The door to the kitchen is closed."},
    ],
]
ACTIONS = ["look around", "open door to kitchen"]
NEW_TOKENS = 20


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    root = build_tiny_base(TEXTS, tmp_path_factory.mktemp("tiny") / "base")
    model = transformers.AutoModelForCausalLM.from_pretrained(root, dtype=torch.float32)
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for parameter in model.parameters():
            if parameter.ndim == 2:
                parameter.copy_(torch.randn(parameter.shape, generator=generator) * 0.25)
    model.save_pretrained(root)
    return root


@pytest.fixture(scope="module")
def hf(checkpoint):
    tokenizer = transformers.AutoTokenizer.from_pretrained(checkpoint)
    model = transformers.AutoModelForCausalLM.from_pretrained(checkpoint, dtype=torch.float32).eval()
    return model, tokenizer


@pytest.fixture(scope="module")
def gguf_file(checkpoint, tmp_path_factory) -> Path:
    return hf_to_gguf(checkpoint, tmp_path_factory.mktemp("gguf") / "tiny-f32.gguf", dtype="f32")


@pytest.fixture(scope="module")
def served(gguf_file):
    """The DSPy LM on the gguf file, and its server's base URL."""
    from evu_programs.lm.configure import make_lm

    lm = make_lm(f"gguf:{gguf_file}", max_tokens=32, cache=False)
    return lm, lm.engine.url


def _post(base: str, endpoint: str, body: dict) -> dict:
    request = urllib.request.Request(
        base + endpoint, json.dumps(body).encode(), {"Content-Type": "application/json"}
    )
    with urllib.request.urlopen(request, timeout=300) as answer:
        return json.loads(answer.read())


def _greedy(hf, ids: list[int]) -> tuple[list[int], list]:
    model, tokenizer = hf
    with torch.inference_mode():
        out = model.generate(
            torch.tensor([ids]), max_new_tokens=NEW_TOKENS, do_sample=False, output_logits=True,
            return_dict_in_generate=True, pad_token_id=tokenizer.pad_token_id,
        )  # fmt: skip
    return out.sequences[0, len(ids) :].tolist(), [torch.log_softmax(s[0], -1) for s in out.logits]


def test_the_file_holds_the_hyperparameters_and_the_tokenizer(checkpoint, gguf_file, hf):
    import gguf

    fields = gguf.GGUFReader(str(gguf_file)).fields
    value = {name: fields[name].contents() for name in fields if not name.startswith("tokenizer.ggml.t")}
    config = hf[0].config
    assert value["llama.block_count"] == config.num_hidden_layers
    assert value["llama.attention.head_count"] == 4 and value["llama.attention.head_count_kv"] == 2
    assert value["llama.embedding_length"] == 64 and value["llama.feed_forward_length"] == 128
    assert value["llama.context_length"] == 8192 and value["llama.vocab_size"] == config.vocab_size
    assert value["tokenizer.ggml.model"] == "gpt2" and value["tokenizer.ggml.pre"] == "gpt-2"
    assert value["tokenizer.ggml.eos_token_id"] == hf[1].eos_token_id
    assert value["tokenizer.chat_template"] == hf[1].chat_template
    tensors = {t.name for t in gguf.GGUFReader(str(gguf_file)).tensors}
    assert "token_embd.weight" in tensors and "output.weight" not in tensors  # tied: llama.cpp reuses it
    assert written_by_us(gguf_file)


@pytest.mark.local_model
def test_the_chat_prompt_and_its_tokens_equal_the_transformers_ones(served, hf):
    _, base = served
    tokenizer = hf[1]
    for messages in MESSAGES:
        ours = tokenizer.apply_chat_template(messages, tokenize=False, add_generation_prompt=True)
        assert _post(base, "/apply-template", {"messages": messages})["prompt"] == ours
        tokens = _post(base, "/tokenize", {"content": ours, "add_special": True, "parse_special": True})
        assert tokens["tokens"] == tokenizer(ours, add_special_tokens=False)["input_ids"]


@pytest.mark.local_model
def test_greedy_tokens_and_top_logprobs_equal_the_transformers_ones(served, hf):
    _, base = served
    tokenizer = hf[1]
    for messages in MESSAGES:
        ids = tokenizer.apply_chat_template(messages, add_generation_prompt=True, return_dict=True)[
            "input_ids"
        ]
        want, logps = _greedy(hf, ids)
        assert len(set(want)) > 3  # the continuation moves: a wrong attention layout would show
        body = {"prompt": ids, "n_predict": len(want), "temperature": 0, "top_k": 1, "n_probs": 3,
                "return_tokens": True, "cache_prompt": False}  # fmt: skip
        got = _post(base, "/completion", body)
        assert got["tokens"] == want
        # llama.cpp leaves out the entries of tokens that end inside a UTF-8 character: align by id
        position, compared = 0, 0
        for step in got["completion_probabilities"]:
            while want[position] != step["id"]:
                position += 1
            top, (values, _) = step["top_logprobs"], torch.topk(logps[position], 3)
            # the same three values (tokens within rounding of each other may swap places)
            assert [e["logprob"] for e in top] == pytest.approx(values.tolist(), abs=0.05), position
            for entry in top:
                assert entry["logprob"] == pytest.approx(float(logps[position][entry["id"]]), abs=0.05)
            position, compared = position + 1, compared + 1
        assert compared >= len(want) // 2


@pytest.mark.local_model
def test_the_lm_names_the_weights_and_returns_logprobs(served, gguf_file):
    lm, _ = served
    assert lm.model == f"openai/{gguf_served_name(gguf_file)}" and is_gguf(lm.model) and is_local(lm.model)
    out = lm("Goal: open door 12.", logprobs=True, top_logprobs=3, max_tokens=4)
    assert out[0]["logprobs"] is not None


@pytest.mark.local_model
def test_an_action_grammar_reaches_llama_cpp(served):
    lm, _ = served
    assert check_backend(lm.model) == "embedded" and check_backend("gguf:x.gguf") == "embedded"
    fields = [FieldFormat("thought", "Thought", max_chars=40), FieldFormat("action", "Action")]
    grammar = build_gbnf(fields, mode="actions", actions=ACTIONS)
    kwargs = constraint_kwargs(lm.model, grammar)
    assert kwargs["metadata"] == {"grammar": grammar}  # the embedded engine sends it as `grammar`
    text = lm("You are in the hallway. Act.", **kwargs)[0]
    assert gbnf_accepts(grammar, text), text
    values, missing = parse_labelled(text, ["thought", "action"])
    assert not missing and values["action"] in ACTIONS


@pytest.mark.local_model
def test_constrained_steps_of_a_real_episode_are_valid_actions(served):
    lm, _ = served
    program = evu.build("react", env=LIGHT_SPEC, max_steps=2, constrain="actions", lm=lm)
    with dspy.context(lm=lm):
        pred = program(task=make_tasks(1)[0])
    assert len(pred.trajectory) == 2
    assert all(r.action and r.valid for r in pred.trajectory)
    assert all(c.constraint == "actions" for r in pred.trajectory for c in r.calls)


def test_missing_or_foreign_files_fail_in_one_line(tmp_path):
    from evu_programs.lm.configure import make_lm

    with pytest.raises(MissingDataError) as missing:
        make_lm(f"gguf:{tmp_path / 'nope.gguf'}")
    assert "nope.gguf" in str(missing.value) and "\n" not in str(missing.value)
    text = tmp_path / "notes.gguf"
    text.write_text("not weights")
    with pytest.raises(MissingDataError, match="not a GGUF file"):
        make_lm(f"gguf:{text}")
    result = evu_in_process("run", "--env", "scienceworld", "--model", f"gguf:{tmp_path / 'nope.gguf'}",
                            "--out", str(tmp_path / "run"), "--limit", "1")  # fmt: skip
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip().count("\n") == 0 and "nope.gguf" in result.stderr
    assert "Traceback" not in result.stderr


def test_another_architecture_is_refused_in_one_line(checkpoint, tmp_path):
    other = tmp_path / "gpt2"
    other.mkdir()
    for file in checkpoint.iterdir():
        (other / file.name).write_bytes(file.read_bytes())
    config = json.loads((other / "config.json").read_text())
    config["architectures"] = ["GPT2LMHeadModel"]
    (other / "config.json").write_text(json.dumps(config))
    with pytest.raises(EvuError, match="LlamaForCausalLM only, not GPT2LMHeadModel"):
        hf_to_gguf(other, tmp_path / "x.gguf")
    result = evu_in_process("export-gguf", str(other), "--out", str(tmp_path / "x.gguf"))
    assert result.returncode == 2 and "GPT2LMHeadModel" in result.stderr
    assert result.stderr.strip().count("\n") == 0
    assert not (tmp_path / "x.gguf").exists()
    result = evu_in_process("export-gguf", str(tmp_path / "absent"), "--out", str(tmp_path / "x.gguf"))
    assert result.returncode == 2 and "absent" in result.stderr and "Traceback" not in result.stderr


def test_a_foreign_file_is_never_replaced_and_ours_is(checkpoint, tmp_path):
    foreign = tmp_path / "mine.gguf"
    foreign.write_text("a user's file")
    with pytest.raises(OutputExistsError):
        hf_to_gguf(checkpoint, foreign)
    result = evu_in_process("export-gguf", str(checkpoint), "--out", str(foreign))
    assert result.returncode == 2 and "already there" in result.stderr
    assert foreign.read_text() == "a user's file"
    ours = hf_to_gguf(checkpoint, tmp_path / "ours.gguf", dtype="q8_0")
    first = gguf_served_name(ours)
    result = evu_in_process("export-gguf", str(checkpoint), "--out", str(ours), "--dtype", "f16")
    assert result.returncode == 0, result.stderr
    assert gguf_served_name(ours) != first  # a rewritten file gets another name: no stale cache hits
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary file left


def test_gguf_of_writes_once_and_again_when_the_weights_change(checkpoint, tmp_path):
    folder = tmp_path / "ckpt"
    folder.mkdir()
    for file in checkpoint.iterdir():
        (folder / file.name).write_bytes(file.read_bytes())
    made = gguf_of(folder)
    assert made == folder.resolve() / "model-f16.gguf" and written_by_us(made)
    stamp = made.stat().st_mtime_ns
    assert gguf_of(folder) == made and made.stat().st_mtime_ns == stamp  # reused
    later = made.stat().st_mtime + 10
    os.utime(folder / "model.safetensors", (later, later))
    gguf_of(folder)
    assert made.stat().st_mtime_ns != stamp  # the newer weights were written again


@pytest.mark.local_model
@pytest.mark.parametrize("dtype", ["q8_0", "q4_0"])
def test_a_quantized_file_serves_and_its_server_stops(checkpoint, tmp_path, hf, dtype):
    import gguf

    from evu_programs.lm.local import local_server_url, stop_local_server
    from evu_programs.lm.local_models import gguf_model

    file = hf_to_gguf(checkpoint, tmp_path / f"tiny-{dtype}.gguf", dtype=dtype)
    kinds = {t.name: t.tensor_type.name for t in gguf.GGUFReader(str(file)).tensors}
    assert kinds["blk.0.attn_q.weight"] == dtype.upper() and kinds["output_norm.weight"] == "F32"
    served = gguf_model(file)
    url = local_server_url(served)
    ids = hf[1]("look around", add_special_tokens=False)["input_ids"]
    got = _post(url, "/completion", {"prompt": ids, "n_predict": 4, "temperature": 0, "return_tokens": True})
    assert len(got["tokens"]) == 4
    assert stop_local_server(served) and not stop_local_server(served)
    with pytest.raises(OSError):
        _post(url, "/completion", {"prompt": ids, "n_predict": 1})


@pytest.mark.local_model
def test_a_tokenizer_that_splits_digits_is_served_as_smollm(checkpoint, tmp_path):
    """SmolLM2's hub tokenizer splits digits one by one before byte-level BPE: `smollm` in
    llama.cpp, and the same tokens as transformers on text full of numbers."""
    import gguf

    from evu_programs.lm.local import local_server_url, stop_local_server
    from evu_programs.lm.local_models import gguf_model

    folder = tmp_path / "digits"
    folder.mkdir()
    for file in checkpoint.iterdir():
        (folder / file.name).write_bytes(file.read_bytes())
    spec = json.loads((folder / "tokenizer.json").read_text())
    spec["pre_tokenizer"] = {
        "type": "Sequence",
        "pretokenizers": [{"type": "Digits", "individual_digits": True}, spec["pre_tokenizer"]],
    }
    (folder / "tokenizer.json").write_text(json.dumps(spec))
    file = hf_to_gguf(folder, tmp_path / "digits.gguf", dtype="f32")
    assert gguf.GGUFReader(str(file)).fields["tokenizer.ggml.pre"].contents() == "smollm"
    tokenizer = transformers.AutoTokenizer.from_pretrained(folder)
    text = "take apple 213 from table 13, then go to 4005 and say 'it's 12:30'"
    want = tokenizer(text, add_special_tokens=False)["input_ids"]
    assert len(tokenizer("4005", add_special_tokens=False)["input_ids"]) == 4  # one token a digit
    served = gguf_model(file)
    try:
        got = _post(local_server_url(served), "/tokenize", {"content": text, "add_special": True})
    finally:
        stop_local_server(served)
    assert got["tokens"] == want
