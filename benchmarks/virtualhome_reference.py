"""The benchmark's own evaluator of VirtualHome action sequences, run unchanged but watched.

`virtualhome_eval.evaluation.action_sequence.scripts.evaluate_results` prints only totals; to
compare with it program by program (`virtualhome_agreement.py`), `run_evaluator` wraps three of
the functions it calls and records, per program, what they were given and what they answered.
Nothing in its logic is changed.
"""

from __future__ import annotations

import logging
import tempfile
import types
from pathlib import Path

from evu_programs.envs.virtualhome.sim import package_dir

__all__ = ["run_evaluator"]

_PLAN_ERRORS = ("parsing error", "hallucination error", "parameter error")


def run_evaluator(model: str) -> dict[str, dict]:
    """Per program id ("27_2"): the evaluator's verdicts on `model`'s shipped outputs."""
    logging.disable(logging.CRITICAL)
    from virtualhome_eval.evaluation.action_sequence.scripts import evaluate_results as er

    records: dict[str, dict] = {}
    current: dict = {}
    construct, evaluate, names = (
        er.construct_planner,
        er.scene_evaluate_wID,
        er.MotionPlanner.get_symbolic_goal_nl,
    )

    def watch_construct(*args, **kwargs):
        current.update(id=kwargs["script_id"], calls=0)
        return construct(*args, **kwargs)

    def watch_names(self, *args, **kwargs):
        found = names(self, *args, **kwargs)
        records.setdefault(current["id"], {})["names"] = dict(found[5])
        return found

    def watch_evaluate(*args, **kwargs):
        result = evaluate(*args, **kwargs)
        current["calls"] += 1
        record = records.setdefault(current["id"], {})
        if current["calls"] == 1:
            record["gold_ok"] = bool(result[3])
        else:
            record.update(
                success=bool(result[3]),
                history=list(kwargs.get("action_seq", [])),
                action_goals=list(kwargs.get("action_goals", [])),
            )
        return result

    er.construct_planner, er.scene_evaluate_wID = watch_construct, watch_evaluate
    er.MotionPlanner.get_symbolic_goal_nl = watch_names
    try:
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp) / "action_sequence"
            folder.mkdir()
            shipped = package_dir() / "llm_response" / "action_sequence" / f"{model}_outputs.json"
            (folder / shipped.name).symlink_to(shipped)
            args = types.SimpleNamespace(
                dataset="virtualhome",
                llm_response_path=tmp,
                resource_dir=str(package_dir() / "resources"),
                dataset_dir=str(package_dir() / "dataset"),
                output_dir=str(Path(tmp) / "out"),
            )
            summary, info = er.evaluate_results(args)[model]
    finally:
        er.construct_planner, er.scene_evaluate_wID = construct, evaluate
        er.MotionPlanner.get_symbolic_goal_nl = names
    for program, record in records.items():
        verdict = info.get(program)
        if not record.get("gold_ok"):
            record["status"] = "dropped"
        elif verdict is None:  # identical to the gold script: counted executable, never scored
            record.update(status="gold-identical", executable=True, success=False)
        else:
            status = verdict["error_type"] if verdict["error_type"] in _PLAN_ERRORS else "ran"
            record.update(status=status, executable=bool(verdict["executable"]))
            record.setdefault("success", False)
    records["__summary__"] = summary
    return records
