"""GRPO, GiGPO and PPO on generated ALFWorld games, from an SFT checkpoint, on one CPU.

The light-env loop (`grpo_loop.py`) shows the machinery; this one runs it where the paper does,
on ALFWorld, starting from a model that already writes the variant's format: the `react+evu`
checkpoint the SFT comparison trained (`benchmarks/sft_compare.py --work W` leaves it at
`W/experiment/train/react+evu/seed-0/model`), or any `hf:DIR`.

1. `--train-per-type` and `--eval-per-type` planner-checked games per task type (the six, or
   `--task-types`) are generated under `WORK/alfworld-data`; a `--data` folder that already holds
   generated games of a split (e.g. the SFT comparison's) is used as it is, whatever the counts
   say, so the held-out games are the ones it evaluated on and none of its games is replaced;
2. for each of `--estimators` (default: grpo, gigpo, ppo), one run of
   `evu.train_grpo("alfworld", VARIANT, base_model=SFT, recipe=...)` in `WORK/<estimator>`:
   `--recipe paper` (the default) is verl-agent's reward (10 x won on every step's sample, the
   0.1 penalty on the invalid step's own sample), its group normalisation and token-mean loss;
   the settings given here (steps, group, tasks per step, step cap, response length, gradient
   checkpointing off unless `--gradient-checkpointing`) are the reduction to this machine, and
   `summary.json` lists every departure from the paper. The
   held-out unseen games are played greedily before the first step and after the last;
3. each run checkpoints after its first held-out evaluation and after every step. An
   invocation stops a run once its next step would pass `--budget-min` minutes (counted from
   the invocation's start) and goes on to nothing else; the
   next invocation with the same `--work` resumes it from that checkpoint (the settings must be
   the same), then runs the estimators after it. A finished run is not played again.
4. a checkpoint is played with the prompts it was trained on: `--adapter brief --history 2` for
   the SFT comparison's CPU-scale checkpoints (its `--adapter brief --history 2`).

Every step prints reward, success, invalid rate, KL, loss and s/step split into rollout and
update; the end prints one row per finished estimator: reward over the first and last third of
the steps, the invalid rate, and the held-out success before and after with Wilson 95% intervals.

    HF_HUB_OFFLINE=1 python benchmarks/grpo_alfworld.py --sft hf:DIR --work W [--data DIR]
        [--estimators grpo,gigpo,ppo] [--recipe paper|none] [--variant react+evu] [--steps 10]
        [--group 4] [--tasks-per-step 2] [--max-steps 8] [--max-response 160] [--lr 1e-6]
        [--heldout 12] [--workers 1] [--task-types pick_and_place_simple,...]
        [--rollout-engine torch|llama.cpp] [--budget-min 90] [--adapter text|brief] [--history N]

Threads: EVU_LOCAL_THREADS (default here 1, so that another job can use the second core)."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("EVU_LOCAL_THREADS", "1")
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from grpo_loop import say, stepped  # noqa: E402
from sft_compare import _games  # noqa: E402

ESTIMATORS = ("grpo", "gigpo", "ppo")


class OutOfTime(Exception):
    """Raised from a step's callback when the next step would pass the invocation's budget."""


def interval(point: Any) -> str:
    """`k/n = p% (lo-hi%)`: the held-out success of an evaluation with its Wilson 95% interval."""
    from evu_programs.results.metrics import proportion_text

    n = point.episodes - point.errors
    return proportion_text(round(point.success * n), n)


def row(estimator: str, summary: dict[str, Any]) -> str:
    """The report's line of one finished run."""
    return (
        f"| {estimator} | {summary['steps']} | {summary['reward_first_third']:+.2f} -> "
        f"{summary['reward_last_third']:+.2f} | {summary['invalid_first_third']:.2f} -> "
        f"{summary['invalid_last_third']:.2f} | {summary['heldout_before']} | {summary['heldout_after']} | "
        f"{summary['s_per_step']:.0f} ({summary['rollout_s_per_step']:.0f} + "
        f"{summary['update_s_per_step']:.0f}) |"
    )


def summarise(result: Any, base: str) -> dict[str, Any]:
    """What `summary.json` holds for one finished run."""
    points, evals = result.points, result.evaluations
    third = max(1, len(points) // 3)

    def mean(xs: list[Any], key: str) -> float:
        return round(sum(getattr(p, key) for p in xs) / len(xs), 4)

    return {
        "base": base,
        "steps": len(points),
        "settings": result.config["settings"],
        "paper_departures": result.config.get("paper_departures"),
        "reward_curve": [round(p.reward, 4) for p in points],
        "reward_first_third": mean(points[:third], "reward"),
        "reward_last_third": mean(points[-third:], "reward"),
        "invalid_first_third": mean(points[:third], "invalid_rate"),
        "invalid_last_third": mean(points[-third:], "invalid_rate"),
        "heldout_before": interval(evals[0]),
        "heldout_after": interval(evals[-1]),
        "s_per_step": mean(points, "step_s"),
        "rollout_s_per_step": mean(points, "rollout_s"),
        "update_s_per_step": mean(points, "update_s"),
        "load_avg_end": round(os.getloadavg()[0], 1),
    }


def play(args: argparse.Namespace, estimator: str, work: Path, deadline: float) -> dict[str, Any] | None:
    """Run (or resume) one estimator's run; its summary, or None when the budget stopped it."""
    import evu_programs as evu
    from evu_programs.envs.registry import get_spec, tasks
    from evu_programs.train.grpo_checkpoint import latest

    out = work / estimator
    done = out / "summary.json"
    if done.is_file():
        say(f"{estimator}: finished before, in {out}")
        return json.loads(done.read_text(encoding="utf-8"))
    resume = out.is_dir() and latest(out) is not None
    if out.is_dir() and not resume:  # started, but killed before its first checkpoint
        import shutil

        shutil.rmtree(out)
    spec = get_spec("alfworld")
    train = tasks(spec, "train", limit=args.train_tasks)
    held = tasks(spec, "unseen", limit=args.heldout)
    seconds: list[float] = []

    def on_step(point: Any) -> None:
        stepped(point)
        seconds.append(point.step_s)
        if time.perf_counter() + 1.5 * max(seconds) > deadline and point.step < args.steps:
            raise OutOfTime

    def on_eval(point: Any) -> None:
        say(f"{estimator}: held-out after {point.step} steps: {interval(point)}, invalid "
            f"{point.invalid_rate:.2f} ({point.seconds:.0f} s)")  # fmt: skip

    say(f"{estimator}: {'resuming' if resume else 'starting'} in {out}")
    try:
        result = evu.train_grpo(
            spec, args.variant, out=out, tasks=train, eval_tasks=held, base_model=args.sft,
            recipe=args.recipe, estimator=estimator, steps=args.steps, group=args.group,
            tasks_per_step=args.tasks_per_step, max_steps=args.max_steps, max_response=args.max_response,
            learning_rate=args.lr, workers=args.workers, rollout_engine=args.rollout_engine,
            adapter=args.adapter, history=args.history,
            gradient_checkpointing=args.gradient_checkpointing, checkpoint_every=1,
            on_step=on_step, on_eval=on_eval, resume=resume,
        )  # fmt: skip
    except OutOfTime:
        say(f"{estimator}: stopped at the budget after a checkpoint; run again with --work {work}")
        return None
    summary = summarise(result, args.sft)
    done.write_text(json.dumps(summary, indent=2), encoding="utf-8")
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sft", required=True, help="hf:DIR of the starting checkpoint")
    parser.add_argument("--work", type=Path, required=True, help="runs and data; a rerun resumes")
    parser.add_argument("--data", type=Path, default=None, help="ALFWORLD_DATA to reuse or fill")
    parser.add_argument("--estimators", default=",".join(ESTIMATORS), help="comma-separated, run in order")
    parser.add_argument("--recipe", default="paper", help="paper (verl-agent's reward and loss) or none")
    parser.add_argument("--variant", default="react+evu")
    parser.add_argument("--adapter", default="text", help="prompt form: text, or brief for a checkpoint "
                        "trained on it (the SFT comparison's --adapter brief)")  # fmt: skip
    parser.add_argument("--history", type=int, default=None, help="past turns each prompt keeps")
    parser.add_argument("--task-types", default=None, help="ALFWorld task types (default: all)")
    parser.add_argument("--train-per-type", type=int, default=17)
    parser.add_argument("--eval-per-type", type=int, default=2)
    parser.add_argument("--train-tasks", type=int, default=None, help="first N train games (default all)")
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--group", type=int, default=4)
    parser.add_argument("--tasks-per-step", type=int, default=2, help="the paper's recipe: 16")
    parser.add_argument("--max-steps", type=int, default=8, help="episode step cap")
    parser.add_argument("--max-response", type=int, default=160)
    parser.add_argument("--lr", type=float, default=1e-6)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--heldout", type=int, default=12, help="first N unseen games")
    parser.add_argument("--rollout-engine", default="torch", help="torch or llama.cpp")
    parser.add_argument(
        "--gradient-checkpointing",
        action="store_true",
        help="the paper recipe's memory saver (off here: a 135M model fits, and it slows the update)",
    )
    parser.add_argument("--budget-min", type=float, default=90, help="this invocation's wall budget")
    args = parser.parse_args()
    estimators = [e for e in args.estimators.split(",") if e]
    unknown = [e for e in estimators if e not in ESTIMATORS]
    if unknown:
        parser.error(f"unknown estimator {unknown[0]!r}; valid: {', '.join(ESTIMATORS)}")
    started = time.perf_counter()
    deadline = started + args.budget_min * 60
    work = args.work
    work.mkdir(parents=True, exist_ok=True)
    data = args.data or work / "alfworld-data"
    data.mkdir(parents=True, exist_ok=True)
    types = args.task_types.split(",") if args.task_types else None
    keep = args.data is not None  # a folder given to reuse: its games are never replaced
    n_train = _games(data, args.train_per_type, "train", seed=1, types=types, keep=keep)
    n_eval = _games(data, args.eval_per_type, "unseen", seed=2, types=types, keep=keep)
    os.environ["ALFWORLD_DATA"] = str(data)
    say(
        f"work dir: {work}  data: {data} ({n_train} train, {n_eval} unseen games)  "
        f"threads: {os.environ['EVU_LOCAL_THREADS']}  load: {os.getloadavg()[0]:.1f}"
    )
    finished: dict[str, dict[str, Any]] = {}
    for estimator in estimators:
        summary = play(args, estimator, work, deadline)
        if summary is None:
            break
        finished[estimator] = summary
    say(f"wall time {time.perf_counter() - started:.0f} s; {os.cpu_count()} cores; variant {args.variant}; "
        f"recipe {args.recipe}")  # fmt: skip
    say(f"command: {' '.join([Path(sys.executable).name, *sys.argv])}")
    say("| estimator | steps | reward first -> last third | invalid first -> last third | held-out before "
        "| held-out after | s/step (rollout + update) |")  # fmt: skip
    say("|---|---|---|---|---|---|---|")
    for estimator, summary in finished.items():
        say(row(estimator, summary))
    left = [e for e in estimators if e not in finished]
    if left:
        say(f"not finished yet: {', '.join(left)} (run the same command again to continue)")


if __name__ == "__main__":
    main()
