"""`evu bench CONFIG --model M`: run a reproduction grid (resumable) and write its report."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from evu_programs.cli.errors import EXIT_EPISODE_ERRORS, user_errors
from evu_programs.cli.options import split_list
from evu_programs.settings import CACHE_DIR

__all__ = ["bench"]


@user_errors
def bench(
    config: Annotated[Path, typer.Argument(help="A grid config, e.g. benchmarks/paper/table1.toml")],
    model: Annotated[
        str | None, typer.Option(help="'local' or a LiteLLM model string (default: the config's, else local)")
    ] = None,
    out: Annotated[Path, typer.Option(help="folder for the runs and the report")] = Path("runs/bench"),
    env: Annotated[
        list[str] | None, typer.Option(help="only these envs of the grid (repeatable, or comma-separated)")
    ] = None,
    workers: Annotated[int | None, typer.Option(help="episodes in parallel (overrides the config)")] = None,
    limit: Annotated[int | None, typer.Option(help="first N tasks of each split (quick runs)")] = None,
    max_steps: Annotated[int | None, typer.Option(help="cap every task's step limit")] = None,
    cache_dir: Annotated[Path | None, typer.Option(envvar=CACHE_DIR.name, help="DSPy disk cache")] = None,
    dry_run: Annotated[bool, typer.Option(help="list the runs and stop")] = False,
) -> None:
    """Run every env x split x variant of CONFIG into OUT/<env>-<split>-<variant>/ and report them."""
    from evu_programs.experiment.bench import expand, load_config, run_bench

    grid = load_config(config)
    env = split_list(env)
    overrides: dict[str, Any] = {"workers": workers, "limit": limit, "max_steps": max_steps,
                                 "cache_dir": str(cache_dir) if cache_dir else None}  # fmt: skip
    if dry_run:
        for spec in expand(grid, env, **overrides):
            typer.echo(f"{out / spec.dirname}  {spec.options}")
        return
    total = len(expand(grid, env, **overrides))
    done = 0

    def started(spec, run_dir: Path) -> None:
        nonlocal done
        done += 1
        typer.echo(f"[{done}/{total}] {spec.variant} on {spec.env}/{spec.split} -> {run_dir}", err=True)

    outcome = run_bench(grid, out, model=model, envs=env, on_run=started, **overrides)
    for name, reason in outcome.failed.items():
        typer.echo(f"skipped {name}: {reason}", err=True)
    for path in outcome.report:
        typer.echo(f"wrote {path}")
    if not outcome.runs:
        typer.echo("no run finished: nothing to report", err=True)
    if outcome.failed or outcome.episode_errors:
        raise typer.Exit(EXIT_EPISODE_ERRORS)
