"""Served rollouts (`--rollout-engine openai|sglang|llama.cpp`): the OpenAI protocol, SGLang's
native one, the LoRA adapter sync, the server's log-probabilities and the truncated
importance-sampling (TIS) correction.

vLLM does not run here (no GPU). Its path is checked through the same HTTP protocol against a
stand-in (`StandIn`: a stdlib `http.server`) that accepts vLLM's `/v1/load_lora_adapter` and
`/v1/unload_lora_adapter` and answers `/v1/completions` in the layout of `vllm_completion.json`:
a `/v1/completions` answer written by hand with the fields of vLLM's `CompletionResponse`
(`token_ids`, `logprobs.tokens` as `token_id:N` under `return_tokens_as_token_ids`,
`token_logprobs`, `finish_reason`, `stop_reason`, ...), its ids SmolLM2's. The stand-in fills
that layout with a scripted reply in the tiny model's vocabulary and log-probabilities chosen by
the test, so the importance weights the step log reports can be checked. The llama.cpp path runs
the real embedded server (`test_grpo_loop.py`: snapshots, and two steps whose samples carry
llama.cpp's log-probabilities).

SGLang does not run here either. `StandIn(flavour="sglang")` serves its adapter routes at the
root (`/load_lora_adapter`, `/unload_lora_adapter`, answered with `LoadLoRAAdapterReqOutput`'s
fields) and answers `/generate` in the layout of its native answer (`output_ids`, and
`meta_info` with `finish_reason` and `output_token_logprobs`), written by hand from SGLang's
docs and tests, not captured from a running server."""

from __future__ import annotations

import hashlib
import json
import math
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from evu_programs.errors import EvuError

HERE = Path(__file__).parent
VARIANT = "nothinking+dbi"
GOOD = "Belief State: my belief state for this turn\nAction: take lamp"  # the light env's gold first step
BAD = "Belief State: my belief state for this turn\nAction: fly away"  # not an action of the env


def recorded() -> dict:
    return json.loads((HERE / "vllm_completion.json").read_text())


# -- reading an answer ---------------------------------------------------------------------------
def test_a_recorded_vllm_answer_gives_ids_logprobs_and_its_end():
    from evu_programs.train.rollout_openai import read_completion

    reply = recorded()
    choice = reply["choices"][0]
    done = read_completion(reply, {2}, 2)
    assert done.ids == choice["token_ids"] and done.ids[-1] == 2  # vLLM keeps the EOS it sampled
    assert done.logprobs == choice["logprobs"]["token_logprobs"] and done.finished

    # without `token_ids` (vLLM before return_token_ids), from the `token_id:N` tokens
    del choice["token_ids"]
    assert read_completion(reply, {2}, 2).ids == done.ids
    # cut at max_tokens: not finished, nothing appended
    choice.update(finish_reason="length", token_ids=done.ids[:5])
    choice["logprobs"] = {**choice["logprobs"], "tokens": choice["logprobs"]["tokens"][:5],
                          "token_logprobs": choice["logprobs"]["token_logprobs"][:5]}  # fmt: skip
    cut = read_completion(reply, {2}, 2)
    assert cut.ids == done.ids[:5] and len(cut.logprobs) == 5 and not cut.finished


def test_an_answer_without_ids_is_refused_and_an_eos_left_out_is_added():
    from evu_programs.train.rollout_openai import read_completion

    reply = recorded()
    choice = reply["choices"][0]
    del choice["token_ids"]
    choice["logprobs"] = None  # a server that gives only the text
    with pytest.raises(EvuError, match="no token ids"):
        read_completion(reply, {2}, 2)

    # OpenAI's newer `content` layout (llama.cpp's route), EOS not listed: appended, unknown log-prob
    choice["logprobs"] = {"content": [{"id": 9, "logprob": -0.5}, {"id": 8, "logprob": None}]}
    done = read_completion(reply, {2}, 2)
    assert done.ids == [9, 8, 2] and done.logprobs[0] == -0.5
    assert math.isnan(done.logprobs[1]) and math.isnan(done.logprobs[2]) and done.finished


def test_llama_cpp_log_probabilities_line_up_with_its_tokens_by_id():
    """llama.cpp's `/completion` lists no entry for a token that ends inside a UTF-8 character:
    that token's log-probability is unknown (NaN), the others keep their places."""
    from evu_programs.train.rollout_served import read_llama_cpp

    reply = {"tokens": [20, 168, 131, 5], "stop_type": "eos",
             "completion_probabilities": [{"id": 20, "prob": 0.5}, {"id": 5, "prob": 0.25}]}  # fmt: skip
    done = read_llama_cpp(reply, eos=2, limit=8)
    assert done.ids == [20, 168, 131, 5, 2] and done.finished
    assert done.logprobs[0] == pytest.approx(math.log(0.5)) and done.logprobs[3] == pytest.approx(
        math.log(0.25)
    )
    assert [math.isnan(v) for v in done.logprobs] == [False, True, True, False, True]


def test_an_sglang_answer_gives_ids_logprobs_and_its_end():
    """SGLang's `/generate`: ids from `output_ids` (else the log-probability entries), each
    `[logprob, id, text]` entry lined up by id, the end from `finish_reason`; an abort or an
    answer without ids is one line."""
    from evu_programs.train.rollout_sglang import read_sglang

    entries = [[-0.5, 9, None], [-0.25, 8, None], [-0.1, 2, None]]
    meta = {"finish_reason": {"type": "stop", "matched": 2}, "output_token_logprobs": entries}
    reply = {"text": "ab", "output_ids": [9, 8, 2], "meta_info": meta}
    done = read_sglang(reply, {2}, 2)
    assert done.ids == [9, 8, 2] and done.logprobs == [-0.5, -0.25, -0.1] and done.finished
    assert read_sglang([reply], {2}, 2) == done  # a batch answer of one prompt

    # the EOS it matched left out of the ids: appended, its log-probability unknown
    reply.update(output_ids=[9, 8])
    reply["meta_info"]["output_token_logprobs"] = entries[:2]
    done = read_sglang(reply, {2}, 2)
    assert done.ids == [9, 8, 2] and done.logprobs[:2] == [-0.5, -0.25] and math.isnan(done.logprobs[2])
    # a stop string: finished, nothing appended; the ids read from the entries alone
    del reply["output_ids"]
    reply["meta_info"]["finish_reason"] = {"type": "stop", "matched": "\n"}
    assert read_sglang(reply, {2}, 2).ids == [9, 8] and read_sglang(reply, {2}, 2).finished
    # cut at max_new_tokens
    reply["meta_info"]["finish_reason"] = {"type": "length", "length": 2}
    assert not read_sglang(reply, {2}, 2).finished

    reply["meta_info"]["finish_reason"] = {"type": "abort", "message": "the request was aborted"}
    with pytest.raises(EvuError, match="aborted the request: the request was aborted"):
        read_sglang(reply, {2}, 2)
    with pytest.raises(EvuError, match="no token ids") as caught:
        read_sglang({"text": "ab", "meta_info": {}}, {2}, 2)
    assert "\n" not in str(caught.value)


# -- the correction ------------------------------------------------------------------------------
def test_the_truncated_importance_weight():
    """w = min(exp(old - server), C) on the tokens the server reported, 1 on the others; the
    policy-gradient term is multiplied by it, the KL term is not."""
    import torch

    from evu_programs.train.grpo_loss import grpo_loss, tis_weights

    old = torch.tensor([[-1.0, -2.0, -0.1, -0.5]])
    server = torch.tensor([[-1.5, -0.1, -3.0, 0.0]])
    known = torch.tensor([[1, 1, 1, 0]])
    weights, truncated = tis_weights(old, server, known, cap=2.0)
    expected = [math.exp(0.5), math.exp(-1.9), 2.0, 1.0]  # exp(2.9) = 18.2 is truncated at 2
    assert weights[0].tolist() == pytest.approx(expected, rel=1e-6)
    assert truncated[0].tolist() == [0.0, 0.0, 1.0, 0.0]

    logps, ref = old.clone(), old - 0.3
    mask, adv = torch.ones_like(old), torch.tensor([1.5])
    plain = grpo_loss(logps, old, ref, adv, mask, beta=0.1)
    weighted = grpo_loss(logps, old, ref, adv, mask, beta=0.1, is_weights=weights)
    assert plain.pg_loss == pytest.approx(-1.5)  # ratio 1: -A per token
    assert weighted.pg_loss == pytest.approx(-1.5 * sum(expected) / 4, rel=1e-6)
    assert weighted.kl == pytest.approx(plain.kl)
    assert float(weighted.loss - plain.loss) == pytest.approx(weighted.pg_loss - plain.pg_loss, rel=1e-5)


@pytest.fixture(scope="module")
def light_tiny(tmp_path_factory):
    """A tiny base model whose tokenizer was trained on a real light-env gold episode's calls."""
    from tiny_lm import build_tiny_base

    import evu_programs as evu
    from evu_programs.testing.lightenv import LIGHT_SPEC, LightEnv
    from evu_programs.testing.scripted import ScriptedLM, gold_responder

    task = LIGHT_SPEC.tasks("seen")[0]
    root = tmp_path_factory.mktemp("served")
    result = evu.run(VARIANT, env=LIGHT_SPEC, tasks=[task], out=root / "gold", cache_dir=root / "cache",
                     model=ScriptedLM(gold_responder(LightEnv().expert_actions(task))))  # fmt: skip
    calls = [c for s in result.records[0].trajectory for c in s.calls]
    texts = [m["content"] for c in calls for m in c.messages] + [c.completion for c in calls]
    return build_tiny_base(texts, root / "base")


def test_the_torch_engine_is_not_weighted_and_a_served_one_is(light_tiny):
    """The same samples and weights: under the torch engine the sampler's log-probabilities change
    nothing (loss and gradient as without them, no IS figures); under a served engine tokens whose
    server log-probability is far below the trainer's get the capped weight, so the loss moves."""
    import contextlib

    import torch
    from transformers import AutoModelForCausalLM

    from evu_programs.train.grpo_config import GRPOSettings
    from evu_programs.train.grpo_loss import update_step
    from evu_programs.train.grpo_samples import TrainSample

    def run(engine: str, logprobs: list[float] | None) -> dict:
        model = AutoModelForCausalLM.from_pretrained(light_tiny, dtype=torch.float32).eval()
        optimizer = torch.optim.SGD(model.parameters(), lr=0.0)
        settings = GRPOSettings(kl_coef=0.0, keep_zero_advantage=True, rollout_engine=engine)
        samples = [TrainSample([5, 6, 7], [9, 10, 11], 1.0, logprobs), TrainSample([5, 6], [12, 13], -1.0)]
        return update_step(model, None, optimizer, samples, settings, 0, contextlib.nullcontext)

    far = [-40.0, float("nan"), -40.0]  # two tokens with weight C, one the server did not report
    bare, torch_run, served = run("torch", None), run("torch", far), run("openai", far)
    assert torch_run["loss"] == bare["loss"] and torch_run["grad_norm"] == bare["grad_norm"]
    assert torch_run["is_weight"] is None and torch_run["is_truncated"] is None
    assert torch_run["logprob_gap"] > 30  # the gap is still logged, over the two known tokens
    assert served["is_truncated"] == 1.0 and served["is_weight"] == pytest.approx(2.0)
    # sample 1 (A = 1): tokens 1 and 3 weighted 2, token 2 weighted 1 -> pg -(2 + 1 + 2) / 3
    assert served["pg_loss"] == pytest.approx((-(5 / 3) + 1.0) / 2, rel=1e-6)
    assert bare["pg_loss"] == pytest.approx((-1.0 + 1.0) / 2, abs=1e-7)


# -- the settings --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"rollout_engine": "openai", "lora_r": 8}, "needs --rollout-url"),
        ({"rollout_engine": "openai", "rollout_url": "http://h:8000/v1"}, "give --lora-r"),
        ({"rollout_engine": "openai", "rollout_url": "http://h/v1", "lora_r": 8, "rollout_sync": "snapshot"},
         "snapshots are served by the embedded llama.cpp"),
        ({"rollout_engine": "llama.cpp", "rollout_sync": "lora"}, "cannot load a new adapter"),
        ({"rollout_engine": "llama.cpp", "lora_r": 8}, "converts a plain checkpoint"),
        ({"rollout_url": "http://h:8000/v1"}, "not used by --rollout-engine torch"),
        ({"rollout_engine": "sglang", "lora_r": 8}, "sglang needs --rollout-url"),
        ({"rollout_engine": "sglang", "rollout_url": "http://h:30000/v1", "lora_r": 8}, "no /v1"),
        ({"rollout_engine": "sglang", "rollout_url": "http://h:30000"}, "sglang syncs the policy as a LoRA"),
        ({"rollout_engine": "sglang", "rollout_url": "http://h", "lora_r": 8, "rollout_sync": "snapshot"},
         "snapshot with --rollout-engine sglang"),
        ({"rollout_sync": "lora"}, "samples the live model"),
    ],
)  # fmt: skip
def test_a_combination_the_engine_cannot_serve_is_one_line(settings, message):
    from evu_programs.train.grpo_config import GrpoConfig

    with pytest.raises(EvuError, match=message) as caught:
        GrpoConfig(**settings).check()
    assert "\n" not in str(caught.value)


def test_each_engine_has_its_own_sync_route():
    from evu_programs.train.grpo_config import GrpoConfig

    assert GrpoConfig().served_sync() is None
    assert GrpoConfig(rollout_engine="llama.cpp").served_sync() == "snapshot"
    openai = GrpoConfig(rollout_engine="openai", rollout_url="http://127.0.0.1:8000/v1", lora_r=8)
    assert openai.served_sync() == "lora" and openai.rollout_is_cap == 2.0
    sglang = GrpoConfig(rollout_engine="sglang", rollout_url="http://127.0.0.1:30000", lora_r=8)
    assert sglang.served_sync() == "lora"


# -- a stand-in vLLM server ----------------------------------------------------------------------
class StandIn:
    """vLLM's LoRA routes and `/v1/completions` (SGLang's root routes and `/generate` with
    `flavour="sglang"`), answering each request with `GOOD` or `BAD` (by its seed's parity) in
    the server's layout; the server's log-probability of a reply's first
    token is -30 (far below the trainer's: the weight is capped) and 0 for the others (above it:
    the weight is below 1). It refuses a request for an adapter it has not loaded, as both do."""

    def __init__(self, tokenizer, delay: float = 0.15, api_key: str | None = None, flavour: str = "vllm"):
        self.tokenizer, self.delay, self.api_key, self.flavour = tokenizer, delay, api_key, flavour
        self.prefix = "/v1" if flavour == "vllm" else ""  # SGLang serves its routes at the root
        self.loaded: dict[str, str] = {}
        self.loads: list[tuple[str, str, str]] = []  # (name, path, sha256 of the adapter weights)
        self.unloads: list[str] = []
        self.requests: list[tuple[dict, str | None]] = []  # (body, the adapter loaded last then)
        self.in_flight = self.most_in_flight = 0
        self.lock = threading.Lock()
        self.server = ThreadingHTTPServer(("127.0.0.1", 0), self._handler())
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}{self.prefix}"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def __enter__(self) -> StandIn:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.shutdown()
        self.server.server_close()

    def reply_ids(self, text: str) -> list[int]:
        return [*self.tokenizer.encode(text, add_special_tokens=False), self.tokenizer.eos_token_id]

    def answer(self, body: dict) -> tuple[int, dict | str]:
        if body.get("model") not in self.loaded:
            return 404, {"object": "error", "message": f"The model `{body.get('model')}` does not exist.",
                         "type": "NotFoundError", "param": None, "code": 404}  # fmt: skip
        text = GOOD if body["seed"] % 2 == 0 else BAD
        ids = self.reply_ids(text)
        logprobs = [-30.0] + [0.0] * (len(ids) - 1)
        reply = recorded()
        choice = reply["choices"][0]
        reply["model"] = body["model"]
        choice.update(text=text, token_ids=ids, prompt_token_ids=body["prompt"], finish_reason="stop",
                      stop_reason=None)  # fmt: skip
        choice["logprobs"] = {
            "text_offset": [0] * len(ids),
            "token_logprobs": logprobs,
            "tokens": [f"token_id:{i}" for i in ids],
            "top_logprobs": [{f"token_id:{i}": lp} for i, lp in zip(ids, logprobs, strict=True)],
        }
        n = len(body["prompt"])
        reply["usage"] = {"prompt_tokens": n, "completion_tokens": len(ids), "total_tokens": n + len(ids),
                          "prompt_tokens_details": None}  # fmt: skip
        return 200, reply

    def answer_sglang(self, body: dict) -> tuple[int, dict | str]:
        """SGLang's `/generate` answer for one prompt (`GenerateReqInput` with `input_ids` and
        `return_logprob`): `output_ids` with the EOS it ended on, and `meta_info`'s
        `finish_reason` and `output_token_logprobs` as `[logprob, id, text]` entries."""
        if body.get("lora_path") not in self.loaded:
            return 400, {"error": {"message": f"LoRA adapter {body.get('lora_path')!r} is not loaded"}}
        params = body["sampling_params"]
        text = GOOD if params["sampling_seed"] % 2 == 0 else BAD
        ids = self.reply_ids(text)
        logprobs = [-30.0] + [0.0] * (len(ids) - 1)
        meta = {"id": "0f3c", "finish_reason": {"type": "stop", "matched": ids[-1]},
                "prompt_tokens": len(body["input_ids"]), "completion_tokens": len(ids), "cached_tokens": 0,
                "output_token_logprobs": [[lp, i, None] for lp, i in zip(logprobs, ids, strict=True)],
                "e2e_latency": self.delay}  # fmt: skip
        return 200, {"text": text, "output_ids": ids, "meta_info": meta}

    def _handler(self) -> type[BaseHTTPRequestHandler]:
        stand_in = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: object) -> None:  # quiet
                pass

            def do_POST(self) -> None:
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                key = stand_in.api_key
                if key is not None and self.headers.get("Authorization") != f"Bearer {key}":
                    status, out = 401, {"error": "Unauthorized"}  # as vLLM's --api-key answers
                else:
                    status, out = stand_in.route(self.path, body)
                data = (out if isinstance(out, str) else json.dumps(out)).encode()
                self.send_response(status)
                self.send_header("Content-Type", "text/plain" if isinstance(out, str) else "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

        return Handler

    def route(self, path: str, body: dict) -> tuple[int, dict | str]:
        if path == f"{self.prefix}/load_lora_adapter":
            weights = Path(body["lora_path"]) / "adapter_model.safetensors"
            assert (Path(body["lora_path"]) / "adapter_config.json").is_file() and weights.is_file()
            with self.lock:
                self.loaded[body["lora_name"]] = body["lora_path"]
                self.loads.append(
                    (body["lora_name"], body["lora_path"], hashlib.sha256(weights.read_bytes()).hexdigest())
                )
            if self.flavour == "sglang":  # LoadLoRAAdapterReqOutput
                return 200, {"success": True, "error_message": "", "loaded_adapters": dict(self.loaded)}
            return 200, f"Success: LoRA adapter '{body['lora_name']}' added successfully."
        if path == f"{self.prefix}/unload_lora_adapter":
            with self.lock:
                self.loaded.pop(body["lora_name"])
                self.unloads.append(body["lora_name"])
            if self.flavour == "sglang":
                return 200, {"success": True, "error_message": "", "loaded_adapters": dict(self.loaded)}
            return 200, f"Success: LoRA adapter '{body['lora_name']}' removed successfully."
        if path == {"vllm": "/v1/completions", "sglang": "/generate"}[self.flavour]:
            with self.lock:
                self.requests.append((body, self.loads[-1][0] if self.loads else None))
                self.in_flight += 1
                self.most_in_flight = max(self.most_in_flight, self.in_flight)
            try:
                time.sleep(self.delay)  # long enough for the other episodes' requests to arrive
                return self.answer(body) if self.flavour == "vllm" else self.answer_sglang(body)
            finally:
                with self.lock:
                    self.in_flight -= 1
        return 404, {"object": "error", "message": f"no route {path}", "code": 404}


#: Where each flavour's request names the adapter, holds its sampling settings and its prompt ids.
ASKED = {
    "vllm": lambda body: (body["model"], body, body["prompt"]),
    "sglang": lambda body: (body["lora_path"], body["sampling_params"], body["input_ids"]),
}


@pytest.mark.parametrize(("flavour", "engine"), [("vllm", "openai"), ("sglang", "sglang")])
def test_two_steps_on_a_stand_in_server(light_tiny, tmp_path, flavour, engine):
    """`--rollout-engine openai` (vLLM) and `sglang`: the adapter is saved and loaded before the
    first step and after each update (a new name each time, the previous unloaded); every request
    names the adapter loaded last and sends the program's prompt as the chat template's token
    ids; the episodes of a step are in flight together; the server's log-probabilities reach the
    update, whose IS figures follow from them."""
    from transformers import AutoTokenizer

    import evu_programs as evu
    from evu_programs.testing.lightenv import LIGHT_SPEC

    tokenizer = AutoTokenizer.from_pretrained(light_tiny)
    with StandIn(tokenizer, flavour=flavour) as server:
        result = evu.train_grpo(
            LIGHT_SPEC, VARIANT, out=tmp_path / "rl", split="seen", limit=1, base_model=light_tiny,
            steps=2, group=4, workers=4, max_steps=2, max_response=24, learning_rate=1e-2,
            lora_r=4, lora_targets=["q_proj", "v_proj"], keep_zero_advantage=True,
            rollout_engine=engine, rollout_url=server.url,
        )  # fmt: skip

    names = [name for name, _, _ in server.loads]
    assert names == ["policy-rl-v0001", "policy-rl-v0002", "policy-rl-v0003"]
    assert server.unloads == names and not server.loaded  # each replaced one, the last at the end
    assert server.loads[0][2] != server.loads[1][2] != server.loads[2][2]  # the updates reached it
    assert not (result.out / "adapters").exists()

    asked = [ASKED[flavour](body) for body, _ in server.requests]
    assert all(adapter == latest for (adapter, _, _), (_, latest) in zip(asked, server.requests, strict=True))
    assert {adapter for adapter, _, _ in asked} == {"policy-rl-v0001", "policy-rl-v0002"}
    assert all(b["temperature"] == 0.8 and b["top_p"] == 1.0 and b["top_k"] == -1 and b["min_p"] == 0.0
               for _, b, _ in asked)  # fmt: skip
    if flavour == "vllm":
        assert all(b["logprobs"] == 1 and b["return_token_ids"] for b, _ in server.requests)
    else:
        assert all(b["return_logprob"] is True for b, _ in server.requests)
        assert len({b["sampling_seed"] for _, b, _ in asked}) == len(asked)  # each its episode's seed
    assert server.most_in_flight >= 2  # no lock around a request: the step's episodes overlap

    lines = [json.loads(line) for line in (result.out / "rollouts.jsonl").read_text().splitlines()]
    calls = [c for line in lines for s in line["episode"]["trajectory"] for c in s["calls"]]
    assert len(calls) == len(asked) and {c["completion"] for c in calls} <= {GOOD, BAD}
    prompts = [ids for _, _, ids in asked]
    for call in calls:  # the prompt went as the ids the checkpoint's own chat template gives
        ids = tokenizer.apply_chat_template(call["messages"], add_generation_prompt=True, return_dict=True)
        assert list(ids["input_ids"]) in prompts

    for step, point in enumerate(result.points, start=1):
        assert point.episodes == 4 and point.unusable == 0 and point.samples > 0
        mine = [c for line in lines if line["step"] == step for s in line["episode"]["trajectory"]
                for c in s["calls"]]  # fmt: skip
        tokens = sum(len(server.reply_ids(c["completion"])) for c in mine)
        # one capped token (the first, at -30) per sample; the rest have weight exp(trainer) < 1
        assert point.samples == len(mine)
        assert point.is_truncated == pytest.approx(len(mine) / tokens)
        assert 2 * len(mine) / tokens < point.is_weight < 2 * len(mine) / tokens + 1 - len(mine) / tokens
        assert point.logprob_gap is not None and point.logprob_gap > 0
    config = json.loads((result.out / "train_config.json").read_text())
    assert config["settings"]["rollout_engine"] == engine and config["settings"]["rollout_is_cap"] == 2.0


def test_an_unreachable_server_stops_the_run_in_one_line(light_tiny, tmp_path):
    import evu_programs as evu
    from evu_programs.testing.lightenv import LIGHT_SPEC

    with StandIn(None) as server:
        url = server.url
    with pytest.raises(EvuError, match="did not answer") as caught:
        evu.train_grpo(LIGHT_SPEC, VARIANT, out=tmp_path / "rl", split="seen", limit=1, base_model=light_tiny,
                       steps=1, group=2, lora_r=4, rollout_engine="openai", rollout_url=url)  # fmt: skip
    assert "\n" not in str(caught.value)


def test_a_server_with_an_api_key_gets_it_from_the_environment_only(light_tiny, tmp_path, monkeypatch):
    """vLLM started with --api-key: without EVU_ROLLOUT_API_KEY the run stops in one line (401);
    with it every request carries the key, and no file of the run holds it."""
    from transformers import AutoTokenizer

    import evu_programs as evu
    from evu_programs.settings import ROLLOUT_API_KEY
    from evu_programs.testing.lightenv import LIGHT_SPEC

    secret = "sk-rollout-0123456789abcdef"
    settings = dict(split="seen", limit=1, base_model=light_tiny, steps=1, group=2, max_steps=2,
                    max_response=24, lora_r=4, lora_targets=["q_proj"], rollout_engine="openai")  # fmt: skip
    with StandIn(AutoTokenizer.from_pretrained(light_tiny), delay=0.0, api_key=secret) as server:
        monkeypatch.delenv(ROLLOUT_API_KEY.name, raising=False)
        with pytest.raises(EvuError, match="answered 401") as caught:
            evu.train_grpo(LIGHT_SPEC, VARIANT, out=tmp_path / "refused", rollout_url=server.url, **settings)
        assert secret not in str(caught.value)
        monkeypatch.setenv(ROLLOUT_API_KEY.name, secret)
        result = evu.train_grpo(LIGHT_SPEC, VARIANT, out=tmp_path / "rl", rollout_url=server.url, **settings)
    assert server.requests and server.unloads == [name for name, _, _ in server.loads]  # all with the key
    for path in result.out.rglob("*"):
        if path.is_file():
            assert secret.encode() not in path.read_bytes(), path
