"""SFT rows made from a run directory, for the training tests (a module of its own: a name
imported from `conftest` would resolve to another folder's conftest when pytest collects several
folders in one invocation)."""

from __future__ import annotations

import json


def calls_of(run_dir):
    """Every LMCall of a run directory, in order."""
    from evu_programs.records import EpisodeRecord

    lines = (run_dir / "episodes.jsonl").read_text().splitlines()
    records = [EpisodeRecord.model_validate_json(line) for line in lines if line.strip()]
    return [call for r in records for step in r.trajectory for call in step.calls]


def write_sft(run_dir, path, fmt):
    """TRL conversational JSONL from a run's calls: the exact messages sent, the raw completion."""
    with path.open("w") as handle:
        for call in calls_of(run_dir):
            target = [{"role": "assistant", "content": call.completion}]
            row = (
                {"messages": [*call.messages, *target]}
                if fmt == "messages"
                else {"prompt": call.messages, "completion": target}
            )
            handle.write(json.dumps(row) + "\n")
    return path
