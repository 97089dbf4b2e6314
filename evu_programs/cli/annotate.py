"""`evu annotate`: expert trajectories with the variant's other fields written by the LM."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from evu_programs.cli.errors import EXIT_EPISODE_ERRORS, user_errors

__all__ = ["annotate_command"]


@user_errors
def annotate_command(
    variant: Annotated[str, typer.Option(help="e.g. react+evu; see `evu variants`")] = "react+evu",
    env: Annotated[str, typer.Option(help="see `evu envs`")] = "scienceworld",
    split: Annotated[str, typer.Option(help="train, seen or unseen")] = "train",
    split_file: Annotated[Path | None, typer.Option(help="JSON list of [task, variation] pairs")] = None,
    mode: Annotated[str, typer.Option(help="fused (one call per step) or chained")] = "fused",
    limit: Annotated[int | None, typer.Option(help="annotate only the first N tasks")] = None,
    max_steps: Annotated[int | None, typer.Option(help="cap the expert path's length")] = None,
    history: Annotated[int | None, typer.Option(help="past turns kept in the prompt (default: all)")] = None,
    model: Annotated[str, typer.Option(help="'local' (embedded) or a LiteLLM model string")] = "local",
    constrain: Annotated[str | None, typer.Option(help="none, format or actions")] = None,
    engine: Annotated[str | None, typer.Option(help="DSPy transport: auto or litellm")] = None,
    workers: Annotated[int, typer.Option(help="episodes played in parallel")] = 1,
    resume: Annotated[bool, typer.Option(help="keep annotated episodes, redo the others")] = False,
    cache_dir: Annotated[Path | None, typer.Option(envvar="EVU_CACHE_DIR", help="DSPy disk cache")] = None,
    out: Annotated[Path, typer.Option(help="run directory")] = Path("runs/annotated"),
) -> None:
    """Play each task's expert path; the LM writes the variant's other fields for each action.

    The result is a run directory (export it with `evu export`); episodes whose expert path does
    not reach success are dropped and counted in OUT/annotation.json."""
    from evu_programs.export.annotate import DROPPED, annotate

    def finished(record) -> None:
        mark = "error" if record.error else ("kept" if record.success else "dropped")
        typer.echo(f"  {record.episode_id}: {mark}, {record.steps} steps", err=True)

    result = annotate(
        variant,
        env,
        split,
        out=out,
        model=model,
        mode=mode,
        split_file=split_file,
        limit=limit,
        max_steps=max_steps,
        history=history,
        workers=workers,
        resume=resume,
        cache_dir=cache_dir,
        constrain=constrain,
        engine=engine,
        on_episode=finished,
    )
    dropped = ", ".join(f"{DROPPED[k]}: {len(v)}" for k, v in result.dropped.items()) or "none"
    typer.echo(f"{len(result.kept)} annotated episodes kept; dropped: {dropped}")
    typer.echo(f"run directory: {result.out}")
    if "error" in result.dropped:
        raise typer.Exit(EXIT_EPISODE_ERRORS)
