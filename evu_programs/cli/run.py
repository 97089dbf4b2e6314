"""`evu run`: one variant on one split, with progress, into a run directory."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from evu_programs.cli.errors import EXIT_EPISODE_ERRORS, check_out_dir, user_errors
from evu_programs.cli.imports import import_dspy
from evu_programs.cli.options import takes_config
from evu_programs.program.config import validated
from evu_programs.runs.config import RunConfig
from evu_programs.runs.phases import start_envs_early, start_model_early
from evu_programs.runs.progress import ProgressDisplay

__all__ = ["run_command"]


@user_errors
@takes_config(RunConfig, exclude=("program_hash",))
def run_command(
    *,
    given: dict[str, Any],
    resume: Annotated[bool, typer.Option(help="keep finished episodes, redo errored ones")] = False,
    out: Annotated[Path, typer.Option(help="run directory")] = Path("runs/latest"),
) -> None:
    """Run a variant on a split and write OUT/manifest.json and OUT/episodes.jsonl.

    Exit code 0 when every episode finished (success or failure), 1 when some episode was
    recorded as an error (rerun with --resume to redo those), 2 on bad input."""
    config = validated(RunConfig, **given)
    check_out_dir(out)
    start_model_early(config)  # the embedded model's weights load in a child process from now
    start_envs_early(config)  # the JVMs start while the runner's imports load
    title = f"{config.variant} on {config.env}/{config.split}"
    with ProgressDisplay(title) as shown:
        import_dspy()  # before the runner, which needs it: without the notebook display
        from evu_programs.results.metrics import format_summary, summarize
        from evu_programs.runs.runner import run

        result = run(
            config=config,
            out=out,
            resume=resume,
            on_start=shown.start,
            on_step=shown.step,
            on_episode=shown.episode,
            on_phase=shown.phase,
        )
    print(format_summary(summarize(result.records)))
    print(f"run directory: {result.out}")
    if result.errors:
        raise typer.Exit(EXIT_EPISODE_ERRORS)
