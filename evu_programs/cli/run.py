"""`evu run`: one variant on one split, with progress, into a run directory."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from evu_programs.cli.errors import EXIT_EPISODE_ERRORS, user_errors

__all__ = ["run_command"]


@user_errors
def run_command(
    variant: Annotated[str, typer.Option(help="e.g. react+evu; see `evu variants`")] = "react+evu",
    env: Annotated[str, typer.Option(help="see `evu envs`")] = "scienceworld",
    split: Annotated[str, typer.Option(help="train, seen or unseen")] = "unseen",
    split_file: Annotated[Path | None, typer.Option(help="JSON list of [task, variation] pairs")] = None,
    mode: Annotated[str, typer.Option(help="fused (one call per step) or chained")] = "fused",
    limit: Annotated[int | None, typer.Option(help="run only the first N tasks")] = None,
    max_steps: Annotated[int | None, typer.Option(help="cap every task's step limit")] = None,
    history: Annotated[int | None, typer.Option(help="past turns kept in the prompt (default: all)")] = None,
    model: Annotated[str, typer.Option(help="'local' (embedded) or a LiteLLM model string")] = "local",
    constrain: Annotated[str | None, typer.Option(help="none, format or actions")] = None,
    adapter: Annotated[str, typer.Option(help="text, chat or json")] = "text",
    engine: Annotated[str | None, typer.Option(help="DSPy transport: auto or litellm")] = None,
    workers: Annotated[int, typer.Option(help="episodes played in parallel")] = 1,
    resume: Annotated[bool, typer.Option(help="keep finished episodes, redo errored ones")] = False,
    cache_dir: Annotated[Path | None, typer.Option(envvar="EVU_CACHE_DIR", help="DSPy disk cache")] = None,
    out: Annotated[Path, typer.Option(help="run directory")] = Path("runs/latest"),
    env_option: Annotated[
        list[str] | None, typer.Option(help="KEY=VALUE passed to the env, repeatable (e.g. goals=derived)")
    ] = None,
) -> None:
    """Run a variant on a split and write OUT/manifest.json and OUT/episodes.jsonl."""
    from evu_programs.errors import EvuError
    from evu_programs.runs.metrics import format_summary, summarize
    from evu_programs.runs.runner import run

    bad = [o for o in env_option or [] if "=" not in o]
    if bad:
        raise EvuError(f"--env-option takes KEY=VALUE; got {bad[0]!r}")
    env_options = dict(o.split("=", 1) for o in env_option or [])

    console = Console(stderr=True)
    progress = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=False,
    )
    bar = None

    def started(total: int, already: int) -> None:
        nonlocal bar
        bar = progress.add_task(f"{variant} on {env}/{split}", total=total, completed=already)

    def finished(record) -> None:
        mark = "error" if record.error else ("success" if record.success else "failure")
        progress.console.print(
            f"  {record.episode_id}: {mark}, score {record.score:g}, {record.steps} steps"
            + (f" ({record.error})" if record.error else "")
        )
        progress.advance(bar)

    with progress:
        result = run(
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
            adapter=adapter,
            constrain=constrain,
            engine=engine,
            env_options=env_options or None,
            on_episode=finished,
            on_start=started,
        )
    print(format_summary(summarize(result.records)))
    print(f"run directory: {result.out}")
    if result.errors:
        raise typer.Exit(EXIT_EPISODE_ERRORS)
