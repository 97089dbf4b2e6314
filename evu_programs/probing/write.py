"""Writing a `ProbeReport` into a directory: rows, tables, confusion matrix and plots.

Files: `probes.jsonl` (every reading), `oracle.jsonl`, `actions.jsonl`, `consistency.jsonl`;
`stages.csv` and `stages.md` (mean A per variant and stage); `oracle.csv`; `consistency.json`
(the confusion matrix per variant); `summary.json` (counts and skips); `belief_by_stage.png`
and `oracle_bi.png`."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from pydantic import BaseModel

from evu_programs.probing.plots import plot_oracle, plot_stages
from evu_programs.probing.tables import consistency_table, oracle_table, stage_table, to_markdown, write_csv

if TYPE_CHECKING:
    from evu_programs.probing.run import ProbeReport

__all__ = ["write_report"]


def _jsonl(rows: Sequence[BaseModel], path: Path) -> Path:
    path.write_text("".join(r.model_dump_json() + "\n" for r in rows), encoding="utf-8")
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
    files.append(write_csv(table, out / "stages.csv"))
    (out / "stages.md").write_text(to_markdown(table), encoding="utf-8")
    files.append(out / "stages.md")
    if table:
        files.append(plot_stages(table, out / "belief_by_stage.png"))
    if report.oracle:
        files.append(_jsonl(report.oracle, out / "oracle.jsonl"))
        files.append(_jsonl(report.actions, out / "actions.jsonl"))
        lines = oracle_table(report.oracle, report.actions)
        files.append(write_csv(lines, out / "oracle.csv"))
        files.append(plot_oracle(lines, out / "oracle_bi.png"))
    if report.consistency:
        files.append(_jsonl(report.consistency, out / "consistency.jsonl"))
        matrix = _clean(consistency_table(report.consistency))
        (out / "consistency.json").write_text(json.dumps(matrix, indent=2), encoding="utf-8")
        files.append(out / "consistency.json")
    summary = {"cases": report.cases, "readings": len(report.rows), "skipped": report.skipped}
    (out / "summary.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    files.append(out / "summary.json")
    return files
