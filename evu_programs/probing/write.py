"""Writing a `ProbeReport` into a directory: rows, tables, confusion matrix and plots.

Files: `probes.jsonl` (every reading), `oracle.jsonl`, `actions.jsonl`, `consistency.jsonl`;
`stages.csv` and `stages.md` (mean A per variant and stage); `oracle.csv`; `consistency.json`
(the confusion matrix per variant); `summary.json` (counts and skips); `belief_by_stage.png`
and `oracle_bi.png`. Each file is written whole or not at all. `evu probe` claims the folder
first (`is_probe_folder`): a folder holding only these names is a probe output of ours."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

from pydantic import BaseModel

from evu_programs.fileio import atomic_target, write_atomic
from evu_programs.probing.plots import plot_oracle, plot_stages
from evu_programs.probing.rows import ProbeReport
from evu_programs.probing.tables import consistency_table, oracle_table, stage_table, to_markdown, write_csv

__all__ = ["PROBE_FILES", "is_probe_folder", "write_report"]

#: Every name `write_report` may write.
PROBE_FILES = frozenset(
    {
        "probes.jsonl", "oracle.jsonl", "actions.jsonl", "consistency.jsonl", "stages.csv", "stages.md",
        "oracle.csv", "consistency.json", "summary.json", "belief_by_stage.png", "oracle_bi.png",
        "short_context.md",
    }
)  # fmt: skip


def is_probe_folder(path: Path) -> bool:
    """True for a folder that is empty, or a probe output of ours being redone: it holds the two
    files every probe writes and nothing but files `write_report` writes."""
    path = Path(path)
    if not path.is_dir():
        return False
    entries = list(path.iterdir())
    names = {p.name for p in entries}
    ours = all(p.name in PROBE_FILES and p.is_file() for p in entries)
    return not entries or (ours and {"probes.jsonl", "summary.json"} <= names)


def _jsonl(rows: Sequence[BaseModel], path: Path) -> Path:
    return write_atomic(path, "".join(r.model_dump_json() + "\n" for r in rows))


def _csv(lines: Sequence[BaseModel | dict[str, object]], path: Path) -> Path:
    with atomic_target(path) as tmp:
        write_csv(lines, tmp)
    return path


def _clean(value: object) -> object:
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    return value


def write_report(report: ProbeReport, out: Path) -> list[Path]:
    """Write everything `report` holds into `out` (created); returns the files written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = [_jsonl(report.rows, out / "probes.jsonl")]
    table = stage_table(report.rows)
    files.append(_csv(table, out / "stages.csv"))
    files.append(write_atomic(out / "stages.md", to_markdown(table)))
    if table:
        files.append(plot_stages(table, out / "belief_by_stage.png"))
    if report.oracle:
        files.append(_jsonl(report.oracle, out / "oracle.jsonl"))
        files.append(_jsonl(report.actions, out / "actions.jsonl"))
        lines = oracle_table(report.oracle, report.actions)
        files.append(_csv(lines, out / "oracle.csv"))
        files.append(plot_oracle(lines, out / "oracle_bi.png"))
    if report.consistency:
        files.append(_jsonl(report.consistency, out / "consistency.jsonl"))
        matrix = _clean(consistency_table(report.consistency))
        files.append(write_atomic(out / "consistency.json", json.dumps(matrix, indent=2)))
    summary = {"cases": report.cases, "readings": len(report.rows), "skipped": report.skipped}
    files.append(write_atomic(out / "summary.json", json.dumps(summary, indent=2)))
    return files
