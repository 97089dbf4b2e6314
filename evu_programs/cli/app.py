"""The `evu` application: mounts one command per file."""

from __future__ import annotations

import importlib
import os

os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

import typer  # noqa: E402

from evu_programs.cli.listing import envs_command, variants_command  # noqa: E402
from evu_programs.cli.run import run_command  # noqa: E402

__all__ = ["app", "main"]

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="EVU programs: Estimate-Verify-Update agents as DSPy programs.",
)
app.command("run")(run_command)
app.command("variants")(variants_command)
app.command("envs")(envs_command)

# Commands whose modules are optional: mounted when present.
for module, attr, name, kind in [
    ("evu_programs.cli.report", "report", "report", "command"),
    ("evu_programs.cli.bench", "bench", "bench", "command"),
    ("evu_programs.cli.alfworld", "app", "alfworld", "group"),
    ("evu_programs.cli.train", "train_sft_command", "train-sft", "command"),
]:
    try:
        target = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError):
        continue
    if kind == "group":
        app.add_typer(target, name=name)
    else:
        app.command(name)(target)


def main() -> None:
    """Console-script entry point."""
    app()
