"""The static HTML trajectory viewer: one self-contained file from one or more run directories.

from evu_programs.view import write_report
write_report(["runs/react", "runs/react+evu"], "report.html")
"""

from evu_programs.view.align import Alignment, align_runs, first_divergence
from evu_programs.view.marks import StepMarks, is_contradiction, mark_steps
from evu_programs.view.page import render_report, write_report
from evu_programs.view.payload import decode_body, episode_body

__all__ = [
    "Alignment",
    "StepMarks",
    "align_runs",
    "decode_body",
    "episode_body",
    "first_divergence",
    "is_contradiction",
    "mark_steps",
    "render_report",
    "write_report",
]
