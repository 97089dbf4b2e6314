"""One checkpoint on two engines: transformers in-process (`hf:DIR`) vs llama.cpp (`gguf:FILE`),
and where a llama.cpp step's time goes.

    ALFWORLD_DATA=... python benchmarks/gguf_engine.py [--base smollm2-135m] [--dtypes f16,q8_0]
        [--env alfworld] [--variant react+evu] [--max-steps 6] [--limit 1] [--no-hf]
        [--adapters text,brief] [--history N]

The checkpoint is `evu_programs.train.base.prepare_base_model(--base)` (a transformers folder;
what `evu train-sft` starts from) and each GGUF is `evu_programs.lm.gguf_export.gguf_of(DIR,
dtype=...)` (`DIR/model-<dtype>.gguf`, written once). Each engine plays the same `evu run`
command (`--split unseen --constrain actions`) in its own process, with a fresh DSPy cache, so
every step is a real call; with several `--adapters` each engine plays once per prompt form
(`brief`: the reply format alone, as a model trained by the SFT comparison's `--adapter brief`
is prompted). Printed per engine and adapter: steps, actions the env accepted, seconds per step
(wall, env included), LM seconds per step, tokens per step, and the actions each GGUF shares
with the hf run.

Then the breakdown: the calls of each GGUF run are sent again, in order, to a fresh server of
that file (started in this process and timed), once with their grammar and once without, and
llama.cpp's own timings are summed: prompt tokens found in the prompt cache, prompt tokens
processed and their rate, tokens generated and their rate. The figures depend on the machine's
load: the load average is printed too.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

_KEYS = ("steps", "valid", "s_per_step", "lm_s_per_step", "completion_tok_per_step", "prompt_tok_per_step")


def _play(model: str, adapter: str, args: argparse.Namespace, out: Path, cache: Path) -> dict[str, Any]:
    command = [
        sys.executable, "-m", "evu_programs",
        "run", "--env", args.env, "--variant", args.variant, "--adapter", adapter,
        "--split", "unseen", "--limit", str(args.limit), "--max-steps", str(args.max_steps),
        "--constrain", "actions", "--model", model, "--out", str(out), "--cache-dir", str(cache),
    ]  # fmt: skip
    if args.history is not None:
        command += ["--history", str(args.history)]
    started = time.perf_counter()
    done = subprocess.run(command, check=False, env={**os.environ, "EVU_CACHE_DIR": str(cache)})
    elapsed = time.perf_counter() - started
    if not (out / "episodes.jsonl").is_file():  # the run's own one-line error is printed above
        raise SystemExit(f"the {model} run wrote no episodes (exit {done.returncode}); nothing to compare")
    records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines() if line.strip()]
    steps = sum(r["steps"] for r in records) or 1
    return {
        "out": out,
        "actions": [s.get("action") for r in records for s in r["trajectory"]],
        "steps": steps,
        "valid": sum(1 for r in records for s in r["trajectory"] if s.get("valid")),
        "s_per_step": sum(r["wall_time_s"] for r in records) / steps,
        "lm_s_per_step": sum(r["lm_latency_s"] for r in records) / steps,
        "completion_tok_per_step": sum(r["completion_tokens"] for r in records) / steps,
        "prompt_tok_per_step": sum(r["prompt_tokens"] for r in records) / steps,
        "process_s": elapsed,
    }


def _calls(run: Path) -> list[dict[str, Any]]:
    """The LM calls of a run directory in order, each with its grammar's text (or None)."""
    grammars: dict[str, str] = {}
    if (run / "grammars.jsonl").exists():
        for line in (run / "grammars.jsonl").read_text().splitlines():
            if line.strip():
                entry = json.loads(line)
                grammars[entry["sha256"]] = entry["grammar"]
    calls = []
    for line in (run / "episodes.jsonl").read_text().splitlines():
        for step in json.loads(line)["trajectory"] if line.strip() else []:
            for call in step.get("calls", []):
                limit = call.get("lm_kwargs", {}).get("max_tokens", 256)
                grammar = grammars.get(call.get("grammar") or "")
                calls.append({"messages": call["messages"], "grammar": grammar, "max_tokens": limit})
    return calls


def _replay(url: str, calls: list[dict[str, Any]], grammar: bool) -> dict[str, float]:
    """Send `calls` in order; llama.cpp's timings summed over them, and the wall time."""
    total = {"wall_s": 0.0, "cached": 0.0, "prompt_n": 0.0, "prompt_ms": 0.0, "gen_n": 0.0, "gen_ms": 0.0}
    for call in calls:
        body = {"messages": call["messages"], "temperature": 0.0, "max_tokens": call["max_tokens"]}
        if grammar and call["grammar"]:
            body["grammar"] = call["grammar"]
        request = urllib.request.Request(
            f"{url}/v1/chat/completions", json.dumps(body).encode(), {"Content-Type": "application/json"}
        )
        started = time.perf_counter()
        with urllib.request.urlopen(request, timeout=600) as answer:
            timings = json.loads(answer.read())["timings"]
        total["wall_s"] += time.perf_counter() - started
        total["cached"] += timings.get("cache_n", 0)
        total["prompt_n"] += timings["prompt_n"]
        total["prompt_ms"] += timings["prompt_ms"]
        total["gen_n"] += timings["predicted_n"]
        total["gen_ms"] += timings["predicted_ms"]
    return total


def _breakdown(file: Path, calls: list[dict[str, Any]]) -> None:
    from evu_programs.lm.local import local_server_url, stop_local_server
    from evu_programs.lm.local_models import gguf_model

    model = gguf_model(file)
    started = time.perf_counter()
    url = local_server_url(model)
    print(f"  {file.name}: server start {time.perf_counter() - started:.2f} s; {len(calls)} calls replayed")
    n = max(len(calls), 1)
    for grammar in (True, False):
        t = _replay(url, calls, grammar)
        prompt_rate = t["prompt_n"] / max(t["prompt_ms"], 1e-9) * 1000
        gen_rate = t["gen_n"] / max(t["gen_ms"], 1e-9) * 1000
        print(f"    grammar {'on ' if grammar else 'off'}: {t['wall_s'] / n:5.2f} s/call; prompt: "
              f"{t['cached'] / n:6.0f} cached + {t['prompt_n'] / n:5.0f} processed at "
              f"{prompt_rate:5.0f} tok/s ({t['prompt_ms'] / n / 1000:.2f} s); "
              f"generated {t['gen_n'] / n:4.0f} at {gen_rate:4.0f} tok/s "
              f"({t['gen_ms'] / n / 1000:.2f} s)")  # fmt: skip
    stop_local_server(model)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", default="smollm2-135m")
    parser.add_argument("--dtypes", default="f16,q8_0", help="GGUF dtypes: f16, f32, q8_0, q5_0, q4_0")
    parser.add_argument("--env", default="alfworld")
    parser.add_argument("--variant", default="react+evu")
    parser.add_argument("--max-steps", type=int, default=6)
    parser.add_argument("--limit", type=int, default=1)
    parser.add_argument("--no-hf", action="store_true", help="play the GGUF files only")
    parser.add_argument("--adapters", default="text", help="prompt forms to play: text and/or brief")
    parser.add_argument("--history", type=int, default=None, help="past turns each prompt keeps")
    args = parser.parse_args()
    adapters = [a.strip() for a in args.adapters.split(",") if a.strip()]
    dtypes = [d.strip() for d in args.dtypes.split(",") if d.strip()]

    from evu_programs.lm.gguf_export import DTYPES, gguf_of
    from evu_programs.train.base import prepare_base_model

    if not dtypes or any(d not in DTYPES for d in dtypes):
        raise SystemExit(f"--dtypes: give some of {', '.join(DTYPES)} (got {args.dtypes!r})")
    folder = prepare_base_model(args.base)
    files = {d: gguf_of(folder, dtype=d) for d in dtypes}
    print(f"checkpoint {folder}; GGUF files: {', '.join(str(f) for f in files.values())}")
    print(f"load average before: {os.getloadavg()}")
    rows: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="evu-gguf-bench-") as tmp:
        # (name, model string, the GGUF file a breakdown replays or None)
        models: list[tuple[str, str, Path | None]] = [] if args.no_hf else [("hf", f"hf:{folder}", None)]
        models += [(f"gguf {d}", f"gguf:{f}", f) for d, f in files.items()]
        gguf_of_row: dict[str, Path] = {}
        for engine, model, file in models:
            for adapter in adapters:
                name = engine if len(adapters) == 1 else f"{engine} {adapter}"
                label = name.replace(" ", "-")
                rows[name] = _play(model, adapter, args, Path(tmp) / label, Path(tmp) / f"cache-{label}")
                if file is not None:
                    gguf_of_row[name] = file
        print(f"load average after the runs: {os.getloadavg()}")
        print(f"{'engine':16}" + "".join(f"{k:>24}" for k in _KEYS))
        for name, row in rows.items():
            print(f"{name:16}" + "".join(f"{row[k]:>24.2f}" for k in _KEYS))
        first = next(iter(rows.values()))
        for name, row in list(rows.items())[1:]:
            same = sum(a == b for a, b in zip(first["actions"], row["actions"], strict=False))
            print(f"{name}: the same action as {next(iter(rows))} on {same} of "
                  f"{min(len(first['actions']), len(row['actions']))} steps; s/step "
                  f"{first['s_per_step'] / row['s_per_step']:.2f}x faster")  # fmt: skip
        print("where a llama.cpp call's time goes (the runs' own calls, replayed):")
        for name, file in gguf_of_row.items():
            print(f"  {name}:")
            _breakdown(file, _calls(rows[name]["out"]))
    print(f"load average at the end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
