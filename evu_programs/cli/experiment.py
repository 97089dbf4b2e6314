"""`evu experiment ...`: experiments made of the product's own stages (today: sft-compare)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from evu_programs.cli.errors import user_errors
from evu_programs.cli.options import takes_config
from evu_programs.experiment.config import SftCompareConfig

__all__ = ["experiment_app"]

experiment_app = typer.Typer(
    no_args_is_help=True, help="Experiments that chain annotate, export, train, run and probe."
)


@experiment_app.command("sft-compare")
@user_errors
@takes_config(SftCompareConfig)
def sft_compare_command(
    *,
    given: dict[str, Any],
    config: Annotated[
        Path | None, typer.Option("--config", help="a TOML file of the same settings (options win)")
    ] = None,
    out: Annotated[Path, typer.Option(help="the experiment's folder")] = Path("runs/sft-compare"),
    overwrite: Annotated[
        bool, typer.Option(help="write into a folder that holds other files (they stay)")
    ] = False,
) -> None:
    """ReAct-SFT against EVU-SFT on the same expert data: annotate each variant's expert
    trajectories, export them, train the same base model on each, play the base and the trained
    models on held-out tasks with and without the action grammar, and write OUT/report.md.

    A stage that finished with the same settings is reused, so a killed experiment resumes.
    `--dry-run` lists the stages and runs nothing."""
    from evu_programs.experiment.config import load_config
    from evu_programs.experiment.sft_compare import sft_compare

    settings = load_config(config, **given)
    result = sft_compare(
        settings, out=out, overwrite=overwrite, on_event=lambda line: typer.echo(line, err=True)
    )
    if settings.dry_run:
        plan = result.stages["plan"]
        typer.echo("\n".join(plan))
        typer.echo(f"{len(plan)} stages (dry run: nothing was run or written)")
        return
    typer.echo(result.report.read_text(encoding="utf-8"))
    typer.echo(f"report: {result.report}")
