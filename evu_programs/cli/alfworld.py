"""`evu alfworld ...`: ALFWorld data tools (offline game generation)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Annotated

import typer

from evu_programs.cli.errors import user_errors
from evu_programs.envs.alfworld.layout import SPLIT_DIRS

__all__ = ["app", "generate", "sample_difficulty"]

app = typer.Typer(help="ALFWorld data tools.", no_args_is_help=True)


@app.callback()
def _group() -> None:
    """ALFWorld data tools."""  # a callback keeps `generate` a subcommand even when run alone


@app.command()
@user_errors
def generate(
    out: Annotated[Path, typer.Option("--out", help="Folder to write json_2.1.1/<split>/... into.")],
    per_type: Annotated[int, typer.Option("--per-type", help="Games per task type (6 types).")] = 1,
    seed: Annotated[int, typer.Option("--seed", help="Seed; the same arguments write the same games.")] = 0,
    split: Annotated[
        str, typer.Option("--split", help="train, seen, unseen, or all (each of the three).")
    ] = "all",
) -> None:
    """Write planner-checked ALFWorld games offline, laid out like `alfworld-download`'s data.

    By default every split gets --per-type games of each task type, so `evu run --env alfworld
    --split S` finds games for any S. They are generated games in the alfred domain, not the
    benchmark; runs on them are labelled as generated. Use them with ALFWORLD_DATA=OUT.
    """
    from evu_programs.envs.alfworld.generate import generate_games  # EvuError on bad input

    files = generate_games(out, per_type, seed, split)
    names = {folder: name for name, folder in SPLIT_DIRS.items()}
    by_split = Counter(f.parents[2].name for f in files)  # json_2.1.1/<split dir>/<task>/<trial>/file
    for folder, count in by_split.items():
        types = len({f.parent.parent.name.split("-", 1)[0] for f in files if f.parents[2].name == folder})
        typer.echo(f"{names.get(folder, folder)}: {count} games of {types} task types ({folder}/)")
    root = Path(out).expanduser().resolve()
    typer.echo(f"wrote {len(files)} generated games under {root}; use them with ALFWORLD_DATA={root}")


@app.command("sample-difficulty")
@user_errors
def sample_difficulty(
    out: Annotated[Path, typer.Option("--out", help="The split file to write (a JSON list of task ids).")],
    split: Annotated[str, typer.Option("--split", help="The split to draw from.")] = "unseen",
    n: Annotated[int, typer.Option("--n", help="Tasks in all, spread evenly over the four buckets.")] = 200,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the draw.")] = 0,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace OUT if it exists.")] = False,
) -> None:
    """Draw the paper's difficulty sample: N tasks of SPLIT stratified over the subgoal buckets
    0-4, 5-8, 9-12 and 13-16 (the paper: 200), as a split file for `--split-file`."""
    import json

    from evu_programs.envs.alfworld.difficulty import stratified_sample
    from evu_programs.envs.registry import get_spec
    from evu_programs.errors import EvuError
    from evu_programs.fileio import claim_output, write_atomic

    if n < 1:
        raise EvuError(f"--n must be at least 1, got {n}")
    claim_output(out, overwrite=overwrite, what="--out")
    tasks = get_spec("alfworld").tasks(split)
    chosen, took = stratified_sample(tasks, n, seed)
    write_atomic(out, json.dumps([t.id for t in chosen], indent=1) + "\n")
    generated = sum(t.generated for t in chosen)
    spread = ", ".join(f"{level}: {k}" for level, k in took.items())
    note = f"; {generated} of them generated games" if generated else ""
    typer.echo(f"wrote {len(chosen)} of {len(tasks)} {split} tasks to {out} ({spread}){note}")
