"""`evu probe RUN_DIR...`: yes/no logit probes of the agents' beliefs in finished runs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from evu_programs.cli.errors import user_errors
from evu_programs.errors import EvuError
from evu_programs.settings import CACHE_DIR

__all__ = ["probe_command"]


@user_errors
def probe_command(
    run_dirs: Annotated[
        list[Path], typer.Argument(help="Run directories, e.g. a react and a react+evu run.")
    ],
    model: Annotated[
        str | None, typer.Option(help="'local' or a LiteLLM model that serves logprobs (default: the run's)")
    ] = None,
    cases: Annotated[str, typer.Option(help="neglect (observational-neglect steps) or all")] = "neglect",
    max_cases: Annotated[
        int | None, typer.Option(help="at most N cases per run, spread over its episodes")
    ] = None,
    per_case: Annotated[int, typer.Option(help="generated questions per case")] = 4,
    questions: Annotated[Path | None, typer.Option(help="JSON list of your own questions")] = None,
    top_k: Annotated[int, typer.Option(help="top logprobs read per probe (1-20)")] = 20,
    oracle: Annotated[bool, typer.Option(help="measure the oracle belief intervention")] = True,
    consistency: Annotated[bool, typer.Option(help="check probes against the agent's text")] = True,
    cache_dir: Annotated[Path | None, typer.Option(envvar=CACHE_DIR.name, help="DSPy disk cache")] = None,
    history: Annotated[
        int | None,
        typer.Option(help="the short-context control: probe the cases again with the last K turns only"),
    ] = None,
    out: Annotated[Path, typer.Option(help="output directory")] = Path("probes/latest"),
    overwrite: Annotated[
        bool, typer.Option(help="write into OUT even if it holds files other than a probe's")
    ] = False,
) -> None:
    """Probe beliefs at each stage of the chosen steps; write tables, a confusion matrix and two plots."""
    from evu_programs.fileio import claim_output
    from evu_programs.lm.configure import configure_cache
    from evu_programs.probing.model import probe_lm
    from evu_programs.probing.questions import load_questions
    from evu_programs.probing.run import check_options, load_run, probe_runs
    from evu_programs.probing.tables import consistency_table, oracle_table, stage_table, to_markdown
    from evu_programs.probing.write import is_probe_folder

    if not run_dirs:
        raise typer.BadParameter("give at least one run directory")
    check_options(cases, max_cases)
    if history is not None and history < 0:
        raise EvuError(f"--history must be >= 0, got {history}")
    if out.exists() and not out.is_dir():
        raise EvuError(f"--out {out} is a file: give a folder for the probe's files")
    claim_output(out, overwrite=overwrite, ours=is_probe_folder)  # before any model starts
    for run_dir in run_dirs:
        load_run(run_dir)  # one line and exit 2 for a directory that holds no run, before any model starts
    user = load_questions(questions) if questions else []
    configure_cache(cache_dir)
    lm = probe_lm(run_dirs, model)
    report = probe_runs(
        run_dirs,
        lm,
        out=out,
        top_k=top_k,
        cases=cases,
        max_cases=max_cases,
        questions=user,
        per_case=per_case,
        oracle=oracle,
        consistency=consistency,
        on_case=lambda case: typer.echo(f"  probed {case.episode_id} t={case.t} ({case.kind})", err=True),
    )
    typer.echo(to_markdown(stage_table(report.rows)), nl=False)
    for line in oracle_table(report.oracle, report.actions):
        extra = f", valid next actions {line['valid_share']:.2f}" if "valid_share" in line else ""
        typer.echo(
            f"oracle {line['variant']} {line['stage']}: mean A {line['mean_A']:+.2f} (n={line['n']}){extra}"
        )
    for variant, entry in consistency_table(report.consistency).items():
        matrix = "; ".join(
            f"probe {p}: " + ", ".join(f"{s} {n}" for s, n in row.items())
            for p, row in entry["matrix"].items()
        )
        typer.echo(f"consistency {variant}: {matrix}")
    skipped = ", ".join(f"{why}: {n}" for why, n in report.skipped.items()) or "none"
    typer.echo(f"{report.cases} cases, {len(report.rows)} readings; skipped: {skipped}")
    if history is not None:
        from evu_programs.fileio import write_atomic
        from evu_programs.probing.short_context import short_context_rows
        from evu_programs.probing.short_context import to_markdown as short_markdown

        typer.echo(f"the short-context control: the same cases with the last {history} turn(s)", err=True)
        cut = probe_runs(
            run_dirs, lm, top_k=top_k, cases=cases, max_cases=max_cases, questions=user,
            per_case=per_case, oracle=False, consistency=False, history=history,
        )  # fmt: skip
        table = short_markdown(short_context_rows(report.rows, cut.rows, history))
        report.files.append(write_atomic(out / "short_context.md", table))
        typer.echo(table, nl=False)
    typer.echo(f"wrote {len(report.files)} files to {out}")
