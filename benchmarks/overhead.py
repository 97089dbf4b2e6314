"""Framework overhead per env step, with env and LM time taken out.

Plays real ScienceWorld episodes with an instant scripted LM, times every env call and every
responder call, and prints the framework's own milliseconds per step next to the env's step
time and the time of one bare `dspy.Predict` call on the same LM and signature.

    python benchmarks/overhead.py [--episodes 3] [--variant react+evu] [--mode fused]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

import dspy  # noqa: E402

import evu_programs as evu  # noqa: E402
from evu_programs.envs.scienceworld.spec import ScienceWorldSpec  # noqa: E402
from evu_programs.lm.scripted import ScriptedLM, gold_responder  # noqa: E402
from evu_programs.prompting.adapter import TextAdapter  # noqa: E402


class _Timed:
    """Proxy that adds the time spent inside the env's methods to a shared counter."""

    def __init__(self, env, clock: dict[str, float]):
        self._env, self._clock = env, clock

    def __getattr__(self, name):
        attr = getattr(self._env, name)
        if name not in ("reset", "step", "valid_actions") or not callable(attr):
            return attr

        def timed(*args, **kwargs):
            started = time.perf_counter()
            try:
                return attr(*args, **kwargs)
            finally:
                self._clock["env"] += time.perf_counter() - started
                self._clock["env_steps"] += name == "step"

        return timed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--variant", default="react+evu")
    parser.add_argument("--mode", default="fused")
    args = parser.parse_args()

    clock = {"env": 0.0, "env_steps": 0, "lm": 0.0}
    engine = evu.make_env("scienceworld")

    class TimedSpec(ScienceWorldSpec):
        def make_env(self, **options):
            return _Timed(engine, clock)

    spec = TimedSpec()
    tasks = [t for t in spec.tasks("unseen") if t.name in ("find-plant", "find-animal")][: args.episodes]
    golds = {t.id: engine.expert_actions(t) for t in tasks}
    program = evu.build(args.variant, env=spec, mode=args.mode)

    def instant(actions):
        respond = gold_responder(actions)

        def timed(messages):
            started = time.perf_counter()
            try:
                return respond(messages)
            finally:
                clock["lm"] += time.perf_counter() - started

        return timed

    contexts: list[dict[str, str]] = []  # the real inputs of every step, for the bare Predict below
    decide = program._decide_step

    def recording(t, context, valid, meter):
        contexts.append(dict(context))
        return decide(t, context, valid, meter)

    program._decide_step = recording
    total, steps, calls = 0.0, 0, 0
    for task in tasks:
        lm = ScriptedLM(instant(golds[task.id]))
        started = time.perf_counter()
        with dspy.context(lm=lm):
            pred = program(task=task)
        total += time.perf_counter() - started
        steps += pred.steps
        calls += len(lm.requests)

    # bare Predict calls on the same signature, the same step inputs and LM (DSPy's floor under a step)
    signature = program.decide.signature if args.mode == "fused" else program.act.signature
    bare = dspy.Predict(signature)
    lm = ScriptedLM(gold_responder(["look around"] * len(contexts)))
    times = []
    with dspy.context(lm=lm, adapter=TextAdapter()):
        for context in contexts:
            inputs = {k: context.get(k, "an earlier step's output") for k in signature.input_fields}
            started = time.perf_counter()
            bare(**inputs)
            times.append(time.perf_counter() - started)
    predict_ms = statistics.median(times) * 1000

    framework_ms = (total - clock["env"] - clock["lm"]) / steps * 1000
    env_ms = clock["env"] / steps * 1000
    print(
        f"variant {args.variant} ({args.mode}), {len(tasks)} ScienceWorld episodes, "
        f"{steps} steps, {calls} LM calls"
    )
    print(f"framework per step (env and LM excluded): {framework_ms:.2f} ms")
    print(
        f"  of which DSPy Predict calls:           {predict_ms * calls / steps:.2f} ms "
        f"({calls / steps:.1f} calls x {predict_ms:.2f} ms, median bare Predict call)"
    )
    print(f"  our own code per step:                 {framework_ms - predict_ms * calls / steps:.2f} ms")
    print(f"env per step (reset + step):             {env_ms:.2f} ms")
    print(f"ratio framework / env:                   {framework_ms / env_ms:.2f}x")
    program.close()
    engine.close()


if __name__ == "__main__":
    main()
