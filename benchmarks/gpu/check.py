"""The GPU check: SFT and GRPO through the product's own trainers on Qwen2-shaped random models,
their speed and peak memory, compared with the memory arithmetic of `benchmarks/train_memory.py`.

    python benchmarks/gpu/check.py --device cuda                 # 0.5b and 1.5b (run by check.sh)
    python benchmarks/gpu/check.py --device cpu --size tiny      # the CPU half (CI)

For every size: `train_sft` with full fine-tuning and LoRA r16, each with and without gradient
checkpointing, in bf16 on CUDA; then one `train_grpo` step (the paper's recipe, G=6, LoRA r16)
on the light env at the last size; then, at the last size too, generation through `--model hf:DIR`
(the way the SFT comparison plays and probes its checkpoints), on the GPU in bf16 where one is
visible. Each row runs in a fresh process (`measure.py`). Nothing is
downloaded: the models and their tokenizer are made here (`offline_lm.py`), the tokenizer trained
on the prompts of a scripted light-env episode.

Memory: the arithmetic counts weights, gradients and optimiser states, not activations. Each SFT
row is run at two sample lengths (the same batch); the line through the two peaks, taken back to
zero tokens, is the row's `states`, and that is compared with the arithmetic (the GRPO row, whose
lengths the episodes set, compares its peak). On CUDA the check fails when one is more than
`--tolerance` (20%) off, or a row fails; on the CPU (peak RSS) only the table's columns and that
every row ran are checked. The generation row fails the check on CUDA when it did not run on the
GPU (its placement is not `cuda-*`, or its peak is below the weights' bf16 bytes). Prints a
markdown table and a generation line; `--json FILE` also writes the rows."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))  # benchmarks/: train_memory's arithmetic

from measure import GENERATE, GRPO, SETTINGS  # noqa: E402
from offline_lm import SHAPES, build_base, build_tokenizer  # noqa: E402
from train_memory import state_gb  # noqa: E402

__all__ = ["COLUMNS", "generation_line", "generation_problems", "judge", "main", "table", "verdict"]

COLUMNS = ["model", "run", "params", "trained", "tokens/step", "steps/s", "tokens/s", "peak GB",
           "states GB", "table GB", "off"]  # fmt: skip
LORA_RANK = 16
LORA_TARGETS = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")
DEFAULTS = {  # per device: sizes, batch, short and long tokens a sample, steps of the long run
    "cuda": {"size": ["0.5b", "1.5b"], "batch": 4, "short": 128, "long": 1024, "steps": 10},
    "cpu": {"size": ["tiny"], "batch": 2, "short": 48, "long": 128, "steps": 4},
}


def corpus() -> list[str]:
    """The texts of a scripted gold episode of the light env under ReAct+EVU (its prompts and
    replies): what the tokenizer is trained on, so the GRPO row's prompts tokenise as words."""
    import evu_programs as evu
    from evu_programs.testing.lightenv import LIGHT_SPEC, LightEnv
    from evu_programs.testing.scripted import ScriptedLM, gold_responder

    task = LIGHT_SPEC.tasks("seen")[0]
    with tempfile.TemporaryDirectory(prefix="evu-gpu-corpus-") as scratch:
        lm = ScriptedLM(gold_responder(LightEnv().expert_actions(task)))
        result = evu.run("react+evu", env=LIGHT_SPEC, tasks=[task], out=Path(scratch) / "gold", model=lm,
                         cache_dir=Path(scratch) / "cache", progress=False)  # fmt: skip
    calls = [c for step in result.records[0].trajectory for c in step.calls]
    return [m["content"] for c in calls for m in c.messages] + [c.completion for c in calls]


def parameters(base: Path) -> tuple[int, int]:
    """(all parameters, those a rank-16 adapter on `LORA_TARGETS` trains) of the checkpoint at
    `base`, counted on a model without storage."""
    import torch
    from transformers import AutoConfig, AutoModelForCausalLM

    with torch.device("meta"):
        model = AutoModelForCausalLM.from_config(AutoConfig.from_pretrained(base))
    total = sum(p.numel() for p in model.parameters())
    adapter = sum(
        LORA_RANK * (m.in_features + m.out_features)
        for name, m in model.named_modules()
        if name.rsplit(".", 1)[-1] in LORA_TARGETS
    )
    return total, adapter


def prepare(sizes: list[str], device: str, work: Path) -> dict[str, Path]:
    """A checkpoint folder per size (random weights, the shared tokenizer, `corpus.txt`)."""
    texts = corpus()
    tokenizer = build_tokenizer(texts)
    bases = {}
    for size in sizes:
        base = build_base(size, tokenizer, work / f"base-{size}", device=device)
        (base / "corpus.txt").write_text("\n".join(texts), encoding="utf-8")
        bases[size] = base
    if device == "cuda":
        import torch

        torch.cuda.empty_cache()
    return bases


def run_row(what: str, setting: str, base: Path, args: argparse.Namespace) -> dict[str, Any]:
    """One row in a fresh process; its figures, or `error` with the process's last line."""
    chosen = ["--setting", setting] if what == "sft" else []
    sizes = ["--batch", str(args.batch), "--short", str(args.short), "--long", str(args.long),
             "--steps", str(args.steps)]  # fmt: skip
    where = ["--base", str(base), "--device", args.device, "--precision", args.precision,
             "--work", str(args.work)]  # fmt: skip
    command = [sys.executable, str(HERE / "measure.py"), what, *chosen, *where, *sizes]
    threads = {"OMP_NUM_THREADS": "1", "EVU_LOCAL_THREADS": "1"} if args.device == "cpu" else {}
    env = {**os.environ, **threads}  # the CPU half's tiny model: one thread each, rows side by side
    done = subprocess.run(command, capture_output=True, text=True, timeout=args.row_timeout, env=env)
    lines = done.stdout.strip().splitlines()
    if done.returncode != 0 or not lines:
        tail = (done.stderr.strip() or done.stdout.strip() or f"exit {done.returncode}").splitlines()
        named = {"grpo": GRPO, "generate": GENERATE}
        return {"run": named.get(what, f"SFT {setting}"), "error": tail[-1][:200]}
    return json.loads(lines[-1])


def judge(row: dict[str, Any], params: int, adapter: int) -> dict[str, Any]:
    """The row with its parameters, its `states` (SFT: the peaks taken back to zero tokens), the
    arithmetic it is held to and how far off it is (`off`, a fraction)."""
    lora = "LoRA" in row["run"]
    row = {**row, "params": params, "trained": adapter if lora else params}
    row["table_gb"] = state_gb(params, lora=lora, lora_share=adapter / params)
    if "error" in row:
        return row
    if "short" in row:  # the straight line through (tokens, peak) of the two runs, at 0 tokens
        t0, p0 = row["short"]["tokens_per_step"], row["short"]["peak_bytes"]
        t1, p1 = row["tokens_per_step"], row["peak_bytes"]
        row["states_gb"] = (p0 - (p1 - p0) * t0 / (t1 - t0)) / 1e9 if t1 > t0 else p0 / 1e9
    compared = row.get("states_gb", row["peak_bytes"] / 1e9)
    row["off"] = compared / row["table_gb"] - 1
    return row


def _cells(size: str, row: dict[str, Any]) -> list[str]:
    """A row's cells, in `COLUMNS` order."""
    head = [size, row["run"], f"{row['params'] / 1e6:.1f}M", f"{row['trained'] / 1e6:.2f}M"]
    if "error" in row:
        blank = [""] * (len(COLUMNS) - len(head) - 3)
        return [*head, f"failed: {row['error']}", *blank, f"{row['table_gb']:.2f}", ""]
    states = f"{row['states_gb']:.2f}" if "states_gb" in row else "-"
    rates = [f"{row['steps_per_s']:.2f}", f"{row['tokens_per_s']:.0f}"]
    memory = [f"{row['peak_bytes'] / 1e9:.2f}", states, f"{row['table_gb']:.2f}", f"{row['off']:+.0%}"]
    return [*head, str(row["tokens_per_step"]), *rates, *memory]


def table(rows: list[tuple[str, dict[str, Any]]]) -> str:
    """The markdown table of `rows` ((size, judged row) pairs)."""
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(_cells(size, row)) + " |" for size, row in rows]
    return "\n".join(lines)


def generation_line(row: dict[str, Any], size: str) -> str:
    """The generation row as one line of the report."""
    if "error" in row:
        return f"{GENERATE} ({size}): failed: {row['error']}"
    return (f"{GENERATE} ({size}, `{row['model']}`): placement {row['placement']}, {row['calls']} calls of "
            f"~{row['tokens_per_step']} tokens with top-5 log-probabilities, {row['tokens_per_s']:.0f} "
            f"tokens/s after the first call, peak {row['peak_bytes'] / 1e9:.2f} GB")  # fmt: skip


def generation_problems(row: dict[str, Any], device: str, params: int) -> list[str]:
    """What fails the check in the generation row: it did not run; on CUDA, it did not run on
    the GPU (placement not `cuda-*`, or a peak below 90% of the weights' 2 bytes a parameter)."""
    if "error" in row:
        return [f"failed rows: {GENERATE}"]
    if device != "cuda":
        return []
    weights = 2 * params * 0.9
    if not row["placement"].startswith("cuda-") or row["peak_bytes"] < weights:
        gb = row["peak_bytes"] / 1e9
        return [f"{GENERATE} did not run on the GPU: placement {row['placement']}, peak {gb:.2f} GB"]
    return []


def machine(device: str) -> str:
    """The device's name and the versions the trainers ran on."""
    import importlib.metadata as metadata

    import torch

    name = torch.cuda.get_device_name(0) if device == "cuda" else "CPU"
    found = []
    for dist in ("torch", "transformers", "trl", "peft", "accelerate", "dspy"):
        try:
            found.append(f"{dist} {metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            found.append(f"{dist} (not installed)")
    return f"{name}; {', '.join(found)}"


def _arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", choices=["cuda", "cpu"], default="cuda")
    parser.add_argument("--size", action="append", choices=list(SHAPES), help="repeatable")
    parser.add_argument("--precision", default=None, help="default: bf16 on CUDA, fp32 on the CPU")
    parser.add_argument("--batch", type=int, help="samples per SFT step")
    parser.add_argument("--short", type=int, help="tokens a sample, the short SFT run")
    parser.add_argument("--long", type=int, help="tokens a sample, the long SFT run (gives the rates)")
    parser.add_argument("--steps", type=int, help="steps of the long SFT run (2 of them warm up)")
    parser.add_argument("--tolerance", type=float, default=0.2, help="CUDA: how far off the arithmetic")
    parser.add_argument("--no-grpo", action="store_true", help="leave the GRPO row out")
    parser.add_argument(
        "--jobs", type=int, default=1, help="rows at a time (CUDA: keep 1, or the rows share the card)"
    )
    parser.add_argument("--row-timeout", type=int, default=300, help="seconds per row")
    parser.add_argument("--work", type=Path, default=None, help="scratch folder (default: see scratch())")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows to this file")
    args = parser.parse_args()
    for key, value in DEFAULTS[args.device].items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    args.precision = args.precision or ("bf16" if args.device == "cuda" else "fp32")
    return args


def measure_all(args: argparse.Namespace, bases: dict[str, Path]) -> list[tuple[str, dict[str, Any]]]:
    """Every row, judged, in `--jobs` processes at a time; each is named on stderr as it ends."""
    plan = [(size, "sft", setting) for size in bases for setting in SETTINGS]
    if not args.no_grpo:  # started first (the longest row, when rows run side by side), listed last
        plan.insert(0, (list(bases)[-1], "grpo", ""))

    def one(size: str, what: str, setting: str) -> tuple[str, dict[str, Any]]:
        row = judge(run_row(what, setting, bases[size], args), *parameters(bases[size]))
        print(f"{size} {row['run']}: {row.get('error') or 'done'}", file=sys.stderr, flush=True)
        return size, row

    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        rows = list(pool.map(lambda planned: one(*planned), plan))
    return rows[1:] + rows[:1] if not args.no_grpo else rows


def scratch(device: str) -> Path | None:
    """Where the checkpoints go by default: on CUDA a RAM disk with room for them (every row
    writes its trained checkpoint, 6 GB at 1.5b in fp32), else the system's temporary folder."""
    shm = Path("/dev/shm")
    if device == "cuda" and shm.is_dir() and shutil.disk_usage(shm).free > 30e9:
        return shm
    return None


def main() -> int:
    """Run the check; 0 when every row ran (and, on CUDA, every memory figure is within the
    tolerance of the arithmetic and the generation ran on the GPU), else 1."""
    args = _arguments()
    import torch

    if args.device == "cuda" and not torch.cuda.is_available():
        print("--device cuda: torch sees no GPU", file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory(prefix="evu-gpu-check-", dir=args.work or scratch(args.device)) as work:
        args.work = Path(work)
        bases = prepare(args.size, args.device, args.work)
        rows = measure_all(args, bases)
        size = list(bases)[-1]
        generated = run_row("generate", "", bases[size], args)
        params = parameters(bases[size])[0]
    print(f"device: {machine(args.device)}\n")
    print(table(rows))
    print(f"\n{generation_line(generated, size)}")
    print(f"\nSFT: batch {args.batch}, {args.short} and {args.long} tokens a sample, {args.precision}; "
          "steps/s and tokens/s at the longer length; states: the two peaks taken back to 0 tokens. "
          "GRPO: tokens/step = prompt + completion tokens of its samples, tokens/s = generated tokens "
          "per rollout second, compared by its peak.")  # fmt: skip
    if args.json:
        kept = [{"model": s, **r} for s, r in rows] + [{"size": size, **generated}]
        args.json.write_text(json.dumps(kept, indent=2))
    problems = verdict(rows, args.device, args.tolerance)
    problems += generation_problems(generated, args.device, params)
    for line in problems:
        print(f"\n{line}")
    return 1 if problems else 0


def verdict(rows: list[tuple[str, dict[str, Any]]], device: str, tolerance: float) -> list[str]:
    """What fails the check: rows that did not run; on CUDA, memory figures more than
    `tolerance` off the arithmetic (on the CPU the peak RSS is not held to it)."""
    problems = []
    failed = [f"{s} {r['run']}" for s, r in rows if "error" in r]
    if failed:
        problems.append(f"failed rows: {', '.join(failed)}")
    off = [f"{s} {r['run']} ({r['off']:+.0%})" for s, r in rows if "off" in r and abs(r["off"]) > tolerance]
    if off and device == "cuda":
        problems.append(f"more than {tolerance:.0%} off the arithmetic: {', '.join(off)}")
    return problems


if __name__ == "__main__":
    sys.exit(main())
