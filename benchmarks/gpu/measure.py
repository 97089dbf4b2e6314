"""One row of the GPU check, in the process that runs it (`check.py` starts one per row).

`sft SETTING`: `evu_programs.train.train_sft` on a synthetic `messages` file, twice: a short
run at `--short` tokens a sample, then a longer one at `--long` tokens a sample (the batch the
same). Each run's peak memory is taken above what the process held before it (CUDA: the
allocator's `max_memory_allocated`, reset before the run; CPU: the peak RSS, which only grows,
so the short run comes first); steps/s and tokens/s come from the long run's step times, the
first two steps (warm-up, the first optimiser state) left out.

`grpo`: one step of `evu_programs.train.train_grpo` on the light env, the paper's recipe with
G=6 and LoRA r16, one task, and its peak memory, timings and token counts.

`generate`: `--model hf:DIR` as the SFT comparison plays and probes a checkpoint: `hf_lm` on the
checkpoint at `--device`'s placement (`lm.hf.hf_placement`: CUDA in bf16 where a GPU is visible),
`--steps` greedy calls of `--max-response` tokens on a light-env prompt, each asking for the top-5
log-probabilities the probes read; its placement, model string, generated tokens a second and peak
memory (on CUDA, what shows the weights went to the GPU).

Prints one JSON line, the row's figures."""

from __future__ import annotations

import argparse
import gc
import importlib
import json
import os
import resource
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")
sys.path.insert(0, str(Path(__file__).resolve().parent))

from offline_lm import conversation

#: setting name -> (LoRA rank, gradient checkpointing)
SETTINGS: dict[str, tuple[int, bool]] = {
    "full": (0, False),
    "full + checkpointing": (0, True),
    "LoRA r16": (16, False),
    "LoRA r16 + checkpointing": (16, True),
}
GRPO = "GRPO LoRA r16, G=6"
WARMUP = 2  # steps left out of the rates
#: imported before a run is measured, per row kind
PRELOAD = {
    "sft": ("trl", "datasets", "peft", "evu_programs.train.sft"),
    "grpo": ("peft", "evu_programs.train.grpo"),
    "generate": ("transformers", "dspy", "evu_programs.lm.hf"),
}
GENERATE = "hf:DIR generation"


class Peak:
    """Peak memory above the start of a block, in bytes: CUDA's allocator or the process's RSS."""

    def __init__(self, device: str):
        self.device = device

    def __enter__(self) -> Peak:
        gc.collect()
        if self.device == "cuda":
            import torch

            torch.cuda.empty_cache()
            torch.cuda.reset_peak_memory_stats()
            self.start = torch.cuda.memory_allocated()
        else:
            self.start = _rss(now=True)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.device == "cuda":
            import torch

            torch.cuda.synchronize()
            self.bytes = torch.cuda.max_memory_allocated() - self.start
        else:
            self.bytes = max(0, _rss() - self.start)


def _rss(now: bool = False) -> int:
    """The process's peak resident set so far, in bytes, or with `now` its present one."""
    if now and Path("/proc/self/statm").is_file():
        return int(Path("/proc/self/statm").read_text().split()[1]) * resource.getpagesize()
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # KiB on Linux


def _data(args: argparse.Namespace, tokens: int, work: Path) -> tuple[Path, int]:
    """A `messages` file of 2 x batch identical samples of about `tokens` tokens, and their length."""
    from transformers import AutoTokenizer

    tokenizer = AutoTokenizer.from_pretrained(args.base, local_files_only=True)
    words = (Path(args.base) / "corpus.txt").read_text(encoding="utf-8").split()
    sample, length = conversation(tokenizer, words, tokens)
    path = work / f"sft-{tokens}.jsonl"
    path.write_text((json.dumps(sample) + "\n") * (2 * args.batch), encoding="utf-8")
    return path, length


def _sft_run(args: argparse.Namespace, tokens: int, steps: int, work: Path) -> dict[str, Any]:
    """One `train_sft` call: its peak memory, its tokens a sample and its step times."""
    from evu_programs.train import train_sft

    lora_r, checkpointing = SETTINGS[args.setting]
    data, length = _data(args, tokens, work)
    times: list[float] = []
    with Peak(args.device) as peak:
        train_sft(
            data, out=work / f"out-{tokens}", base_model=args.base, steps=steps, batch_size=args.batch,
            max_length=tokens, learning_rate=1e-5, device=args.device, precision=args.precision,
            lora_r=lora_r, gradient_checkpointing=checkpointing, on_step=lambda p: times.append(p.seconds),
        )  # fmt: skip
    shutil.rmtree(work / f"out-{tokens}", ignore_errors=True)
    return {"peak_bytes": peak.bytes, "tokens": length, "times": times}


def sft_row(args: argparse.Namespace, work: Path) -> dict[str, Any]:
    """The short run, then the long run (whose step times give the rates)."""
    short = _sft_run(args, args.short, WARMUP + 1, work)
    long = _sft_run(args, args.long, args.steps, work)
    times = long["times"]
    if len(times) <= WARMUP:
        raise SystemExit(f"--steps {args.steps} leaves no step after the {WARMUP} warm-up steps")
    steps_per_s = (len(times) - WARMUP) / (times[-1] - times[WARMUP - 1])
    return {
        "run": f"SFT {args.setting}",
        "batch": args.batch,
        "tokens_per_step": args.batch * long["tokens"],
        "steps_per_s": steps_per_s,
        "tokens_per_s": steps_per_s * args.batch * long["tokens"],
        "peak_bytes": long["peak_bytes"],
        "short": {"tokens_per_step": args.batch * short["tokens"], "peak_bytes": short["peak_bytes"]},
    }


def grpo_row(args: argparse.Namespace, work: Path) -> dict[str, Any]:
    """One GRPO step on the light env: the paper's recipe, G=6, LoRA r16, one task of two steps."""
    from evu_programs.testing.lightenv import LIGHT_SPEC
    from evu_programs.train import train_grpo

    with Peak(args.device) as peak:
        result = train_grpo(
            LIGHT_SPEC, "react+evu", out=work / "grpo", split="seen", limit=1, base_model=args.base,
            recipe="paper", steps=1, tasks_per_step=1, group=6, max_steps=2, max_response=args.max_response,
            lora_r=16, keep_zero_advantage=True, device=args.device, precision=args.precision,
        )  # fmt: skip
    point = result.points[0]
    lines = (work / "grpo" / "rollouts.jsonl").read_text(encoding="utf-8").splitlines()
    calls = [c for line in lines for s in json.loads(line)["episode"]["trajectory"] for c in s["calls"]]
    generated = sum(c["completion_tokens"] for c in calls)
    trained = sum(c["prompt_tokens"] + c["completion_tokens"] for c in calls)
    shutil.rmtree(work / "grpo", ignore_errors=True)
    return {
        "run": GRPO,
        "batch": point.samples,
        "tokens_per_step": trained,
        "steps_per_s": 1 / point.step_s,
        "tokens_per_s": generated / point.rollout_s,
        "peak_bytes": peak.bytes,
        "grpo": {"episodes": point.episodes, "samples": point.samples, "generated": generated,
                 "rollout_s": point.rollout_s, "update_s": point.update_s},
    }  # fmt: skip


def generate_row(args: argparse.Namespace, work: Path) -> dict[str, Any]:
    """`--steps` greedy calls through `hf_lm(--base)` on `--device`, the first one (which loads
    the weights) left out of the rate, each with the top-5 log-probabilities."""
    import time

    from evu_programs.lm.hf import hf_lm, hf_placement

    words = (Path(args.base) / "corpus.txt").read_text(encoding="utf-8").split()
    placement = hf_placement(args.device)
    times, generated = [], []
    with Peak(args.device) as peak:
        lm = hf_lm(args.base, device=args.device, cache=False)
        for step in range(args.steps):
            prompt = " ".join(words[step : step + 200])  # a new prompt each call
            start = time.perf_counter()
            out = lm(messages=[{"role": "user", "content": prompt}], max_tokens=args.max_response,
                     logprobs=True, top_logprobs=5)[0]  # fmt: skip
            times.append(time.perf_counter() - start)
            generated.append(len(out["logprobs"]["content"]))
    rated = slice(1, None) if len(times) > 1 else slice(None)
    return {
        "run": GENERATE,
        "placement": placement,
        "model": lm.model,
        "calls": len(times),
        "tokens_per_step": sum(generated) // len(generated),
        "steps_per_s": len(times[rated]) / sum(times[rated]),
        "tokens_per_s": sum(generated[rated]) / sum(times[rated]),
        "peak_bytes": peak.bytes,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=list(PRELOAD))
    parser.add_argument("--setting", default="full", choices=list(SETTINGS))
    parser.add_argument("--base", required=True, help="the checkpoint folder (offline_lm.build_base)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--precision", default="bf16")
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--short", type=int, default=128, help="tokens a sample, short run")
    parser.add_argument("--long", type=int, default=1024, help="tokens a sample, long run")
    parser.add_argument("--steps", type=int, default=8, help="steps of the long run")
    parser.add_argument("--max-response", type=int, default=48, help="GRPO, generate: tokens per LM call")
    parser.add_argument("--work", default=None, help="scratch folder (default: a new temporary one)")
    args = parser.parse_args()
    for module in PRELOAD[args.what]:  # their import is not the run's memory
        importlib.import_module(module)

    work = Path(tempfile.mkdtemp(prefix="evu-gpu-check-", dir=args.work))
    try:
        rows = {"grpo": grpo_row, "generate": generate_row, "sft": sft_row}
        row = rows[args.what](args, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
