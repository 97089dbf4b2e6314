"""The SFT comparison's report: `report.md` (one table row per model x decoding, the belief table
with the trivial baselines beside each model, and the Fisher exact tests of success between the
trained arms), `results.json` (the config, the rows, the tests and every stage's summary) and
`results.png` (success with its Wilson interval, belief precision and recall with the baselines
marked, "n/a" where a row has nothing to show; when matplotlib is installed)."""

from __future__ import annotations

import itertools
import json
import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from evu_programs.experiment.config import SftCompareConfig
from evu_programs.experiment.metrics import EvalRow
from evu_programs.fileio import write_atomic
from evu_programs.lm.ref import ModelRef
from evu_programs.results.metrics import fisher_exact, holm_adjust, mcnemar_exact, sign_flip_exact

__all__ = [
    "write_report",
    "markdown_table",
    "belief_table",
    "success_tests",
    "paired",
    "seed_summary",
    "probe_orders",
    "COLUMNS",
    "BELIEF_COLUMNS",
]

COLUMNS = (
    "model",
    "success (95% CI)",
    "mean score",
    "parse rate",
    "grounding",
    "tokens/step",
    "s/step",
    "belief precision / recall",
    "probe A, matched stage (95% CI)",
    "probe A, updated",
)
#: The fact types of the belief table (`export.grounded.check.FACT_TYPES` without progress).
TYPES = ("location", "holding", "object location", "object state")
BELIEF_COLUMNS = ("row", "belief by", "precision", "recall", "F1", "every step P / R", *TYPES)


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.0%}"


def _num(x: float | None, digits: int = 1) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def _finished(row: EvalRow) -> int:
    return row.episodes - row.errors


def _success(row: EvalRow) -> str:
    from evu_programs.results.metrics import proportion_text

    return "n/a" if row.success_rate is None else proportion_text(row.successes, _finished(row))


def _belief(row: EvalRow) -> str:
    if row.belief is None:
        return "n/a (no belief stated)"
    text = f"{_pct(row.belief_precision)} / {_pct(row.belief_recall)}"
    verdict = row.belief_verdict or ""
    return f"{text} ({verdict})" if verdict.startswith("no better") else text


def _interval(value: float, ci: tuple[float, float] | None) -> str:
    return f"{value:+.2f}" + (f" ({ci[0]:+.2f} to {ci[1]:+.2f})" if ci else "")


def _probe(row: EvalRow) -> str:
    if row.probe_A is None:
        return f"n/a ({row.probe_note})" if row.probe_note else "n/a"
    stage = f" at {row.probe_stage}" if row.probe_stage else ""
    return f"{_interval(row.probe_A, row.probe_ci)}, {row.probe_n} cases{stage}"


def _probe_updated(row: EvalRow) -> str:
    if row.probe_updated_A is None:
        return "n/a (no belief written)" if row.probe_A is not None else "n/a"
    return _interval(row.probe_updated_A, row.probe_updated_ci)


def markdown_table(rows: Sequence[EvalRow]) -> str:
    """The report's table: one row per model x decoding."""
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for row in rows:
        cells = [
            row.label,
            _success(row),
            _num(row.mean_score),
            _pct(row.parse_rate),
            _pct(row.grounding),
            _num(row.tokens_per_step, 0),
            _num(row.s_per_step, 2),
            _belief(row),
            _probe(row),
            _probe_updated(row),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _writers(row: EvalRow) -> list[tuple[str, dict[str, Any]]]:
    """(who wrote the belief, its score as JSON): the model first, then each baseline."""
    if row.belief is None:
        return []
    return [("the model", row.belief["model"]), *row.belief["baselines"].items()]


def _ratio_cell(part: int, whole: int) -> str:
    return f"{part / whole:.0%} of {whole}" if whole else "n/a"


def _pr(counts: dict[str, Any]) -> str:
    return f"{_pct(counts.get('precision'))} / {_pct(counts.get('recall'))}"


def belief_table(rows: Sequence[EvalRow]) -> str:
    """One line per model row and belief writer (the model, then each baseline on the same
    steps): precision and recall once per change (with the count each is over), their F1, the
    every-step figures and the breakdown by fact type; the model's line says when it is no
    better than its best baseline."""
    lines = ["| " + " | ".join(BELIEF_COLUMNS) + " |", "|" + "---|" * len(BELIEF_COLUMNS)]
    for row in rows:
        writers = _writers(row)
        if not writers:
            lines.append("| " + " | ".join([row.label, "n/a (no belief stated)", *["n/a"] * 8]) + " |")
            continue
        for i, (name, score) in enumerate(writers):
            t = score["total"]
            by = score["by_type"]
            who = name if i else f"**{name}**" + (f" ({row.belief_verdict})" if row.belief_verdict else "")
            every = f"{_pct(t['precision_steps'])} / {_pct(t['recall_steps'])}"
            cells = [
                row.label if i == 0 else "",
                who,
                _ratio_cell(t["correct"], t["stated"]),
                _ratio_cell(t["recalled"], t["knowable"]),
                _pct(t["f1"]),
                every,
                *[_pr(by.get(kind, {})) for kind in TYPES],
            ]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def paired(a: EvalRow, b: EvalRow) -> dict[str, Any] | None:
    """The two rows' outcomes on the tasks both finished: how many both solved, `a` alone, `b`
    alone and neither, with McNemar's exact p over the tasks one arm alone solved; None when they
    share no finished task (or a row predates per-task outcomes)."""
    shared = a.outcomes.keys() & b.outcomes.keys()
    if not shared:
        return None
    pairs = [(a.outcomes[t], b.outcomes[t]) for t in shared]
    a_only, b_only = pairs.count((True, False)), pairs.count((False, True))
    return {
        "tasks": len(shared),
        "both": pairs.count((True, True)),
        "a_only": a_only,
        "b_only": b_only,
        "neither": pairs.count((False, False)),
        "mcnemar_p": mcnemar_exact(a_only, b_only),
    }


def success_tests(rows: Sequence[EvalRow]) -> list[dict[str, Any]]:
    """For each decoding and seed, between every two trained arms (the `sft` rows): a two-sided
    Fisher exact test of success over their finished episodes, and the paired comparison over
    the tasks both played (`paired`; the arms play the same held-out tasks, so McNemar's exact
    test, which reads only the tasks that split them, is the sharper of the two)."""
    out = []
    sft = [r for r in rows if r.model == "sft"]
    for decoding, seed in dict.fromkeys((r.decoding, r.seed) for r in sft):
        same = [r for r in sft if r.decoding == decoding and r.seed == seed]
        for a, b in itertools.combinations(same, 2):
            na, nb = _finished(a), _finished(b)
            p = (
                fisher_exact(a.successes, na - a.successes, b.successes, nb - b.successes)
                if na and nb
                else None
            )
            out.append(
                {
                    "decoding": decoding,
                    "seed": seed,
                    "a": a.label,
                    "b": b.label,
                    "a_successes": a.successes,
                    "a_finished": na,
                    "b_successes": b.successes,
                    "b_finished": nb,
                    "fisher_p": p,
                    "paired": paired(a, b),
                }
            )
    return out


def _paired_text(pair: dict[str, Any] | None) -> str:
    if pair is None:
        return ""
    return (
        f"; paired over {pair['tasks']} tasks: both solved {pair['both']}, the first alone "
        f"{pair['a_only']}, the second alone {pair['b_only']}, neither {pair['neither']} "
        f"(McNemar exact p = {pair['mcnemar_p']:.3g})"
    )


def _test_lines(tests: Sequence[dict[str, Any]]) -> list[str]:
    if not tests:
        return ["- n/a (fewer than two trained arms evaluated under one decoding)"]
    lines = []
    for t in tests:
        p = "n/a (an arm has no finished episode)" if t["fisher_p"] is None else f"p = {t['fisher_p']:.3g}"
        lines.append(
            f"- {t['a']} {t['a_successes']}/{t['a_finished']} against {t['b']} "
            f"{t['b_successes']}/{t['b_finished']}: Fisher {p}{_paired_text(t['paired'])}"
        )
    return lines


ENGINES = {
    "hf": "transformers (`hf:`)",
    "llama.cpp": "the embedded llama.cpp (each checkpoint as a {dtype} GGUF)",
}


def _measures(annotated: dict[str, Any]) -> str:
    m = annotated.get("measures") or {}
    parts = [
        f"{_pct(m['contradicted_share'])} of steps contradicted"
        if m.get("contradicted_share") is not None
        else "",
        f"{_pct(m['search_steps_share'])} search steps" if m.get("search_steps_share") is not None else "",
        f"{m['mean_receptacles_before_first_take']:.2f} receptacles before the first take"
        if m.get("mean_receptacles_before_first_take") is not None
        else "",
    ]
    return "; ".join(p for p in parts if p) or "no path measures"


def _step_time(trained: dict[str, Any]) -> str:
    """A training stage's time a step: the median over its loss log's timed steps (read from the
    model folder, so a run resumed across invocations, or slowed by another job for a while, is
    not misread), else the stage's own mean."""
    from evu_programs.train.losslog import read_loss_log, step_seconds  # transformers: not at import

    folder = ModelRef.parse(trained["model"]).path if trained.get("model") else None  # `hf:DIR`
    log = folder / "loss.jsonl" if folder is not None else None
    timed = step_seconds(read_loss_log(log)) if log is not None and log.is_file() else []
    if timed:
        return f"median {statistics.median(timed):.2f} s/step over {len(timed)} timed steps"
    return f"{trained.get('s_per_step', 'n/a')} s/step"


def _trained(config: SftCompareConfig, stages: dict[str, Any], arm: str) -> list[str]:
    out = []
    for seed in config.seeds:
        trained = stages.get(f"train/{arm}/seed-{seed}", {})
        losses = trained.get("losses") or []
        loss = f"loss {losses[0]:.3f} -> {losses[-1]:.3f}" if losses else "no loss recorded"
        out.append(f"seed {seed}: {len(losses)} steps, {loss}, {_step_time(trained)}")
    return out


def _context(config: SftCompareConfig, stages: dict[str, Any]) -> list[str]:
    lines = []
    for arm in config.arms:
        annotated = stages.get(f"annotate/{arm}", {})
        data = stages.get(f"export/{arm}", {})
        share = data.get("action_token_share")
        lines.append(
            f"- `{arm}`: {annotated.get('kept', 0)} expert episodes ({annotated.get('steps', 0)} steps; "
            f"{_measures(annotated)}), {data.get('samples', 0)} samples, mean target "
            f"{_num(data.get('target_tokens'), 0)} tokens ({_num(data.get('target_chars'), 0)} characters), "
            f"action line {_pct(share)} of the target tokens; "
            f"{f'{config.epochs} epoch(s)' if config.epochs else f'{config.steps} steps'} "
            f"({stages.get(f'train/{arm}/seed-{config.seeds[0]}', {}).get('precision', config.precision)}): "
            + "; ".join(_trained(config, stages, arm))
        )
    lines += _length_match(config, stages)
    return lines


def _length_match(config: SftCompareConfig, stages: dict[str, Any]) -> list[str]:
    """How close each length-matched control's mean target is to EVU's (the goal: within 10%)."""
    tokens = {arm: stages.get(f"export/{arm}", {}).get("target_tokens") for arm in config.arms}
    evu = next((t for arm, t in tokens.items() if arm.split("@")[0].endswith("+evu") and t), None)
    lines = []
    for arm, t in tokens.items():
        if "+filler" in arm and t and evu:
            lines.append(
                f"- length match: `{arm}`'s mean target is {t / evu:.0%} of EVU's "
                f"({t:.0f} / {evu:.0f} tokens)"
            )
    return lines


def _spread(values: Sequence[float]) -> tuple[float | None, float | None]:
    """The mean and standard deviation of `values` (None where there are too few)."""
    from statistics import mean, stdev

    return (mean(values) if values else None), (stdev(values) if len(values) > 1 else None)


def seed_summary(rows: Sequence[EvalRow]) -> list[dict[str, Any]]:
    """Per trained arm and decoding with several seeds: the seeds' success rates, their mean and
    spread (standard deviation, min-max), and the pooled count with its Wilson interval; and the
    seeds' shared-probe values (`probes`, None for a seed not probed) with their mean and sd."""
    from evu_programs.results.metrics import wilson_interval

    groups: dict[tuple[str, str], list[EvalRow]] = {}
    for row in rows:
        if row.model == "sft" and row.seed is not None and row.success_rate is not None:
            groups.setdefault((row.variant, row.decoding), []).append(row)
    out = []
    for (variant, decoding), same in groups.items():
        rates = [r.success_rate for r in same if r.success_rate is not None]
        k, n = sum(r.successes for r in same), sum(_finished(r) for r in same)
        probes = [r.probe_A for r in same]
        rate_mean, rate_sd = _spread(rates)
        probe_mean, probe_sd = _spread([p for p in probes if p is not None])
        out.append(
            {
                "variant": variant,
                "decoding": decoding,
                "seeds": [r.seed for r in same],
                "rates": rates,
                "mean": rate_mean,
                "sd": rate_sd,
                "min": min(rates),
                "max": max(rates),
                "pooled": [k, n],
                "pooled_ci": wilson_interval(k, n) if n else None,
                "probes": probes,
                "probe_mean": probe_mean,
                "probe_sd": probe_sd,
            }
        )
    return out


def probe_orders(rows: Sequence[EvalRow]) -> list[dict[str, Any]]:
    """For each decoding and seed with two or more probed trained arms: the arms from the highest
    shared-probe value to the lowest, so a reader sees whether one seed's ranking is the others'."""
    groups: dict[tuple[str, int | None], list[EvalRow]] = {}
    for row in rows:
        if row.model == "sft" and row.probe_A is not None:
            groups.setdefault((row.decoding, row.seed), []).append(row)
    return [
        {
            "decoding": decoding,
            "seed": seed,
            "order": [(r.variant, r.probe_A) for r in sorted(same, key=lambda r: -(r.probe_A or 0.0))],
        }
        for (decoding, seed), same in groups.items()
        if len(same) > 1
    ]


def seed_pair_tests(rows: Sequence[EvalRow]) -> list[dict[str, Any]]:
    """For each decoding and every two trained arms that share two or more seeds: per shared
    seed, the tasks each arm alone solved; how many seeds each arm solved more tasks
    in, with the sign test over those seeds (`seed_p`: each training run a unit; with 3 seeds it
    cannot go below 0.25); and the pooled tasks-alone counts with an exact sign-flip test that
    swaps the arms of a task on every seed at once (`task_p`: each task a unit, the trained
    models held fixed, so it speaks of these models, not of training in general). Each p-value
    has its Holm adjustment beside it (`seed_p_holm`, `task_p_holm`), the family being every pair
    of arms of the same decoding, so a reader who compares all the pairs is not misled by one."""
    by: dict[str, dict[str, dict[int, EvalRow]]] = {}  # decoding -> arm -> seed -> row
    for row in rows:
        if row.model == "sft" and row.seed is not None and row.outcomes:
            by.setdefault(row.decoding, {}).setdefault(row.variant, {})[row.seed] = row
    out = []
    for decoding, arms in by.items():
        family = []  # every pair of this decoding's arms: the family Holm adjusts over
        for arm_a, arm_b in itertools.combinations(arms, 2):
            seeds = sorted(arms[arm_a].keys() & arms[arm_b].keys())
            if len(seeds) >= 2:
                pairs = [(arms[arm_a][s], arms[arm_b][s]) for s in seeds]
                family.append(_across_seeds(decoding, arm_a, arm_b, pairs))
        for key in ("seed_p", "task_p"):
            for test, adjusted in zip(family, holm_adjust([t[key] for t in family]), strict=True):
                test[f"{key}_holm"] = adjusted
        out.extend(family)
    return out


def _across_seeds(
    decoding: str, arm_a: str, arm_b: str, pairs: Sequence[tuple[EvalRow, EvalRow]]
) -> dict[str, Any]:
    """`seed_pair_tests`'s entry for two arms, from their rows of each shared seed."""
    alone: list[list[int]] = []
    per_task: dict[str, int] = {}
    for a, b in pairs:
        pair = paired(a, b)  # None: the seed's rows share no finished task
        alone.append([pair["a_only"], pair["b_only"]] if pair else [0, 0])
        for task in a.outcomes.keys() & b.outcomes.keys():
            per_task[task] = per_task.get(task, 0) + int(a.outcomes[task]) - int(b.outcomes[task])
    a_ahead, b_ahead = sum(x > y for x, y in alone), sum(x < y for x, y in alone)
    return {
        "decoding": decoding,
        "a": arm_a,
        "b": arm_b,
        "seeds": [a.seed for a, _ in pairs],
        "per_seed": alone,
        "a_ahead": a_ahead,
        "b_ahead": b_ahead,
        "seed_p": mcnemar_exact(a_ahead, b_ahead),
        "a_only": sum(x for x, _ in alone),
        "b_only": sum(y for _, y in alone),
        "task_p": sign_flip_exact(list(per_task.values())),
    }


def _seed_pair_lines(tests: Sequence[dict[str, Any]]) -> list[str]:
    if not tests:
        return []
    lines = _table_head(
        "Arm against arm across training seeds",
        "Each seed trains both arms afresh and plays the same tasks. Alone: the tasks one arm alone "
        "solved, seed by seed. Seeds ahead: in how many seeds each arm solved more, with the sign "
        "test over the seeds (a training run is the unit). Pooled: the tasks-alone counts over the "
        "seeds, with an exact sign-flip test that swaps the arms of a task on every seed at once (a "
        "task is the unit and the trained models are held fixed, so it is about these models, not "
        "about what training gives in general). Beside each p-value, its Holm adjustment over every "
        "pair of arms of the decoding: read that one when asking whether any pair differs.",
        ("arms", "decoding", "seeds", "alone per seed", "seeds ahead (p; Holm)", "pooled alone (p; Holm)"),
    )
    for t in tests:
        alone = ", ".join(f"{a}/{b}" for a, b in t["per_seed"])
        lines.append(
            f"| {t['a']} against {t['b']} | {t['decoding']} | {', '.join(map(str, t['seeds']))} | {alone} | "
            f"{t['a_ahead']} against {t['b_ahead']} ({t['seed_p']:.2g}; {t['seed_p_holm']:.2g}) | "
            f"{t['a_only']} against {t['b_only']} ({t['task_p']:.2g}; {t['task_p_holm']:.2g}) |"
        )
    return [*lines, ""]


def _table_head(title: str, intro: str, columns: Sequence[str]) -> list[str]:
    """A report section's heading, its introduction and the header rows of its table."""
    return [f"## {title}", "", intro, "", "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]


def _seed_lines(summary: Sequence[dict[str, Any]]) -> list[str]:
    if not summary:
        return []
    lines = _table_head(
        "Success across training seeds",
        "The seeds play the same held-out tasks, so the pooled count is not a sample of independent "
        "episodes; the spread across seeds is the training noise.",
        ("arm", "decoding", "seeds", "success per seed", "mean (sd)", "min-max", "pooled (95% CI)"),
    )
    for g in summary:
        sd = "n/a" if g["sd"] is None else f"{g['sd']:.0%}"
        lo, hi = g["pooled_ci"] or (None, None)
        pooled = f"{g['pooled'][0]}/{g['pooled'][1]}" + (f" ({lo:.0%}-{hi:.0%})" if lo is not None else "")
        lines.append(
            f"| {g['variant']} | {g['decoding']} | {', '.join(map(str, g['seeds']))} | "
            f"{', '.join(f'{r:.0%}' for r in g['rates'])} | {g['mean']:.0%} ({sd}) | "
            f"{g['min']:.0%}-{g['max']:.0%} | {pooled} |"
        )
    return [*lines, "", *_probe_seed_lines(summary)]


def _probe_seed_lines(summary: Sequence[dict[str, Any]]) -> list[str]:
    probed = [g for g in summary if g.get("probe_mean") is not None]
    if not probed:
        return []
    lines = _table_head(
        "The shared probe across training seeds",
        "Every seed is probed on the same shared cases, so the spread is the training noise alone "
        "(each seed's case interval is in the main table).",
        ("arm", "decoding", "seeds", "probe per seed", "mean (sd)"),
    )
    for g in probed:
        sd = "n/a" if g["probe_sd"] is None else f"{g['probe_sd']:.2f}"
        values = ", ".join("n/a" if p is None else f"{p:+.2f}" for p in g["probes"])
        lines.append(
            f"| {g['variant']} | {g['decoding']} | {', '.join(map(str, g['seeds']))} | {values} | "
            f"{g['probe_mean']:+.2f} ({sd}) |"
        )
    return [*lines, ""]


def _order_lines(orders: Sequence[dict[str, Any]]) -> list[str]:
    """One line per decoding and seed: the arms by their shared-probe value, highest first."""
    if len({o["seed"] for o in orders}) < 2:
        return []  # one seed: the main table already shows its order
    lines = ["The arms by shared-probe value, highest first, seed by seed:", ""]
    for o in orders:
        ranked = " > ".join(f"{variant} ({value:+.2f})" for variant, value in o["order"])
        lines.append(f"- {o['decoding']}, seed {o['seed']}: {ranked}")
    return [*lines, ""]


_ARM = {"evu": "#c8453a", "other": "#9e9e9e"}
_MARKS = ("o", "s", "^", "D", "v")
_HOLLOW = {"color": "black", "markerfacecolor": "white"}
_RIGHT = 1.22  # the x range: room right of 100% for each bar's figure


def _colour(row: EvalRow) -> str:
    return _ARM["evu" if "evu" in row.variant else "other"]


def _plot(out: Path, rows: Sequence[EvalRow]) -> Path | None:
    from evu_programs.errors import MissingDependencyError
    from evu_programs.util.figures import pyplot, save

    try:
        plt = pyplot()
    except MissingDependencyError:
        return None
    names = list(dict.fromkeys(n for r in rows for n, _ in _writers(r)[1:]))
    fig, axes = plt.subplots(1, 3, figsize=(15, 0.6 * len(rows) + 2.4), sharey=True)
    ys = list(range(len(rows)))
    for ax in axes:
        ax.set_xlim(0, _RIGHT)
        ax.set_xticks([0, 0.25, 0.5, 0.75, 1.0], ["0", "25%", "50%", "75%", "100%"])
        ax.axvline(1.0, color="#bbbbbb", lw=0.8)
        ax.set_yticks(ys, [r.label for r in rows])
        ax.set_ylim(len(rows) - 0.5, -0.5)  # the first row on top
        ax.grid(axis="x", alpha=0.3)
    _success_panel(axes[0], rows)
    for ax, key, title in ((axes[1], "precision", "belief precision"), (axes[2], "recall", "belief recall")):
        _belief_panel(ax, rows, key, names)
        ax.set_title(f"{title} (once per change)")
    handles = [
        plt.Line2D([], [], marker=_MARKS[i % len(_MARKS)], ls="", label=n, **_HOLLOW)
        for i, n in enumerate(names)
    ]
    if handles and any(r.belief for r in rows):
        fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False,
                   title="baselines on the same steps (markers)", title_fontsize=8)  # fmt: skip
        fig.tight_layout(rect=(0, 0.12, 1, 1))
    else:
        fig.tight_layout()
    return save(fig, out / "results.png", dpi=110)


def _na(ax: Any, y: int, why: str = "n/a") -> None:
    ax.text(0.02, y, why, va="center", ha="left", fontsize=9, color="#555555")


def _success_panel(ax: Any, rows: Sequence[EvalRow]) -> None:
    """Success rates as bars, each with its 95% Wilson interval as a whisker."""
    ax.set_title("success (95% Wilson interval)")
    for y, row in enumerate(rows):
        if row.success_rate is None or row.success_ci is None:
            _na(ax, y, "n/a (no finished episode)")
            continue
        lo, hi = row.success_ci
        rate = row.success_rate
        ax.barh(y, rate, color=_colour(row), height=0.5)
        whisker = [[rate - lo], [hi - rate]]
        ax.errorbar(rate, y, xerr=whisker, fmt="|", color="black", capsize=4, markersize=10)
        ax.text(1.03, y, f"{row.successes}/{_finished(row)}", va="center", fontsize=8)


def _belief_panel(ax: Any, rows: Sequence[EvalRow], key: str, names: Sequence[str]) -> None:
    """The model's `key` (precision or recall) as a bar, each baseline's as a marker just
    above or below it (so equal values stay apart)."""
    for y, row in enumerate(rows):
        writers = _writers(row)
        if not writers:
            _na(ax, y, "n/a (no belief stated)")
            continue
        value = writers[0][1]["total"].get(key)
        if value is None:
            _na(ax, y, "n/a (nothing to count)")
        else:
            ax.barh(y, value, color=_colour(row), height=0.5)
            ax.text(1.03, y, f"{value:.0%}", va="center", fontsize=8)
        for name, score in writers[1:]:
            i = names.index(name)
            other = score["total"].get(key)
            if other is not None:
                offset = (i - (len(names) - 1) / 2) * 0.16
                ax.plot(other, y + offset, _MARKS[i % len(_MARKS)], markersize=6, clip_on=False, **_HOLLOW)


def _setting_line(config: SftCompareConfig) -> str:
    """The report's first line: what was trained on what, and what was held out."""
    context = "each arm's own" if config.context == "own" else f"`{config.context}` for every arm"
    history = "every past turn" if config.history is None else f"the last {config.history} turn(s)"
    expert = f", expert `{config.expert}`" if config.env == "alfworld" else ""
    return (
        f"env `{config.env}`, train split `{config.train_split}` (annotator: {config.annotator}{expert}), "
        f"base model `{config.base_model}`, training seeds {', '.join(map(str, config.seeds))}; "
        f"context: {context}, history: {history}, prompt: `{config.adapter}` adapter; "
        f"held out: `{config.eval_split}`, "
        f"{config.eval_limit or 'all'} tasks, step limit {config.max_steps or 'the task’s own'}, "
        f"played on {ENGINES[config.eval_engine].format(dtype=config.gguf_dtype)}."
    )


def _legend() -> str:
    """What the main table's belief and probe columns measure."""
    from evu_programs.probing.shared import CASE_DEFINITION

    return (
        "belief precision / recall: of the facts a model's belief stated, the share that were true "
        "and about something it had perceived; of the facts of the true observed state (what the "
        "env-grounded annotator would write along the same actions), the share the belief stated; "
        "each fact counted once per change. Probe A: the mean debiased belief value (> 0 agrees "
        "with the world) on one shared set of cases for every row, with a case bootstrap 95% "
        "interval; the matched stage is the prompt before anything of the step is written: "
        "`subsequent` for ReAct, `current` for an arm with fields before its thought (EVU, DBI, "
        "the filler), and `updated` (after the model wrote its belief) is shown "
        f"beside. The cases: {CASE_DEFINITION}. n/a: nothing to measure."
    )


_BASELINES = (
    "Each baseline writes a belief on the same steps of the model's own episodes and is scored "
    "by the same code: `last observation` restates what the last observation shows, `last go-to "
    "+ taken` says where the last move went and what the last take picked up, `constant` keeps "
    "the first step's belief. Counts are once per change; `every step` counts a persisting "
    "fact at every step. Fact types: precision / recall."
)


def write_report(
    out: Path,
    config: SftCompareConfig,
    rows: Sequence[EvalRow],
    stages: dict[str, Any],
    pending: int = 0,
) -> list[Path]:
    """Write `report.md`, `results.json` and (with matplotlib) `results.png` into `out`;
    `pending` evaluations not finished yet are announced at the top."""
    tests, seeds, orders = success_tests(rows), seed_summary(rows), probe_orders(rows)
    across = seed_pair_tests(rows)
    text = [
        "# SFT comparison",
        "",
        *([f"**In progress: {pending} evaluation(s) still to run.**", ""] if pending else []),
        _setting_line(config),
        "",
        *_context(config, stages),
        "",
        markdown_table(rows),
        "",
        _legend(),
        "",
        "## Belief against the true observed state, beside trivial baselines",
        "",
        _BASELINES,
        "",
        belief_table(rows),
        "",
        "## Success between the trained arms",
        "",
        "Arms of the same seed, two-sided: Fisher's exact test over the finished episodes, and, "
        "since the arms play the same tasks, McNemar's exact test over the tasks that one arm "
        "alone solved:",
        "",
        *_test_lines(tests),
        "",
        *_seed_lines(seeds),
        *_seed_pair_lines(across),
        *_order_lines(orders),
    ]
    written = [write_atomic(out / "report.md", "\n".join(text))]
    results = {
        "config": config.model_dump(mode="json"),
        "rows": [r.model_dump(mode="json") for r in rows],
        "success_tests": tests,
        "seed_summary": seeds,
        "seed_pair_tests": across,
        "probe_orders": orders,
        "stages": stages,
        "pending_evaluations": pending,
    }
    written.append(write_atomic(out / "results.json", json.dumps(results, indent=2, default=str) + "\n"))
    plot = _plot(out, rows)
    if plot is not None:
        written.append(plot)
    return written
