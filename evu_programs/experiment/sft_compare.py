"""`sft_compare()`: the paper's training comparison in miniature, as one resumable experiment.

Stages, each a folder of `out` (see `stages.py` for reuse and resume), one set per arm (a
variant, with the `context` setting applied: `SftCompareConfig.arms`):

1. `annotate/<arm>`: the same expert tasks of the train split, annotated once per arm (by default
   from the env's true state, so every belief is true and shared fields are equal; on ALFWorld the
   searching expert with its seeded mistakes);
2. `export/<arm>`: each annotation as TRL `messages` data (its mean target length and the action
   line's share of the target tokens are measured from the file);
3. `train/<arm>/seed-<s>`: the same base model, steps and precision on each export, once per
   training seed;
4. `eval/<model>-<arm>-<decoding>[-seed-<s>]` (the seed for a trained model): the base model
   (under each arm) and each trained model (under its own arm) on the held-out tasks,
   unconstrained and with the action grammar;
   `probe-set/<arm>`: the held-out tasks' expert paths annotated once per arm, the probe's shared
   states; `probe/...`: each evaluated model probed on those shared cases;
5. `report.md`, `results.json` and `results.png` (see `report.py`).

`dry_run` lists these stages and runs nothing.

Everything is the product's public API in the order a user would call it."""

from __future__ import annotations

import functools
import itertools
import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from evu_programs.errors import EvuError
from evu_programs.experiment.config import SftCompareConfig, SharedProbeSettings, stage_identity
from evu_programs.experiment.metrics import EvalRow, eval_row, target_stats
from evu_programs.experiment.report import write_report
from evu_programs.experiment.stages import Stage
from evu_programs.fileio import claim_output, write_atomic
from evu_programs.lm.ref import ModelRef

__all__ = ["sft_compare", "stage_plan", "CompareResult", "EXPERIMENT_FILE"]

EXPERIMENT_FILE = "experiment.json"
#: Bumped when stage names or identities change shape, so an older folder is refused, not
#: silently redone stage by stage. 2: arms, seeds (`train/<arm>/seed-<s>`), identities made
#: from the keywords each stage passes. 3: each identity is the dump of the stage's typed config
#: (`AnnotateConfig`, `SftConfig`, `RunConfig`).
STAGE_FORMAT = 3
_FORMATS = {
    2: "arms, seeds, stage identities from each stage's keywords",
    3: "stage identities are the dumps of each stage's typed config",
}


class CompareResult:
    """What the experiment measured, and where it wrote its files."""

    def __init__(self, out: Path, config: SftCompareConfig, rows: list[EvalRow], stages: dict[str, Any]):
        self.out, self.config, self.rows, self.stages = out, config, rows, stages

    @property
    def report(self) -> Path:
        return self.out / "report.md"

    @property
    def results(self) -> Path:
        return self.out / "results.json"


def _is_experiment(path: Path) -> bool:
    return path.is_dir() and (path / EXPERIMENT_FILE).is_file()


def _check_format(out: Path) -> None:
    """Refuse, in one line, an experiment folder whose stages an earlier version made."""
    try:
        saved = json.loads((out / EXPERIMENT_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return
    found = saved.get("stage_format", 1) if isinstance(saved, dict) else 1
    if found != STAGE_FORMAT:
        raise EvuError(
            f"{out} holds an sft-compare experiment of stage format {found}; this version writes "
            f"format {STAGE_FORMAT} ({_FORMATS[STAGE_FORMAT]}): give a new --out"
        )


def _outcome(record: Any) -> str:
    return "error" if record.error else ("success" if record.success else "fail")


def _empty(folder: Path) -> None:
    """Remove what an unfinished attempt left in a stage folder (its `stage.json` stays)."""
    for entry in folder.iterdir():
        if entry.name != "stage.json":
            shutil.rmtree(entry) if entry.is_dir() else entry.unlink()


@dataclass(frozen=True)
class _Model:
    """A model to evaluate: the string that plays it, the identity it is known by, and the
    checkpoint the probe reads (`hf:DIR`)."""

    plays: str
    identity: str
    weights: str


@dataclass(frozen=True)
class _Done:
    """A stage's summary and its identity (what later stages that read it are identified by)."""

    summary: dict[str, Any]
    identity: str


class _Experiment:
    def __init__(self, config: SftCompareConfig, out: Path, on_event: Callable[[str], None]):
        self.config, self.out, self.say = config, out, on_event
        self.stages: dict[str, Any] = {}

    # -- 1-3: data and training --------------------------------------------------------------
    def annotate(self, arm: str) -> _Done:
        cfg = self.config.annotate_config(arm).model_copy(
            update={"cache_dir": str(self.out / "cache" / "annotate")}
        )

        def work(folder: Path, resume: bool) -> dict[str, Any]:
            from evu_programs.export.annotate import annotate

            result = annotate(
                config=cfg, out=folder / "run", resume=resume,
                on_episode=lambda r: self.say(f"  annotate {arm}: {r.episode_id} {_outcome(r)}"),
            )  # fmt: skip
            if not result.kept:
                raise EvuError(f"annotate {arm}: no expert episode reached success; nothing to train on")
            return {
                "run": str(result.out),
                "kept": len(result.kept),
                "dropped": {k: len(v) for k, v in result.dropped.items()},
                "steps": sum(r.steps for r in result.kept),
                "tasks": sorted(r.task.id for r in result.kept),
                "measures": result.measures,
            }

        return self._stage(f"annotate/{arm}", stage_identity(cfg), work)

    def export(self, arm: str, annotated: _Done) -> _Done:
        def work(folder: Path, resume: bool) -> dict[str, Any]:
            from evu_programs.export.api import export

            _empty(folder)
            result = export(annotated.summary["run"], "messages", out=folder / "sft.jsonl", only_success=True)
            return {"data": str(result.path), "samples": result.samples, "dropped": result.dropped}

        done = self._stage(f"export/{arm}", {"annotation": annotated.identity, "format": "messages"}, work)
        # measured from the data file every time, as the eval rows are from their runs
        stats = target_stats(Path(done.summary["data"]), self.tokenizer)
        self.stages[f"export/{arm}"].update(stats)
        return _Done({**done.summary, **stats}, done.identity)

    @functools.cached_property
    def tokenizer(self) -> Any:
        """The base model's tokenizer (target lengths are counted in its tokens)."""
        from transformers import AutoTokenizer

        from evu_programs.train.base import prepare_base_model

        return AutoTokenizer.from_pretrained(str(prepare_base_model(self.config.base_model)))

    def train(self, arm: str, seed: int, data: _Done) -> _Done:
        cfg = self.config.sft_config(data.summary["data"], seed)

        def work(folder: Path, resume: bool) -> dict[str, Any]:
            from evu_programs.train.sft import train_sft
            from evu_programs.train.sft_checkpoint import latest_checkpoint

            # an unfinished attempt goes on from its last checkpoint, if it saved one
            again = resume and latest_checkpoint(folder / "model") is not None
            if not again:
                _empty(folder)
            result = train_sft(
                config=cfg, out=folder / "model", resume=again,
                on_step=lambda p: self.say(f"  train {arm} seed {seed}: step {p.step} loss {p.loss:.4f}"),
            )  # fmt: skip
            return {
                "model": result.model,
                "samples": result.config.samples,
                "dropped_too_long": result.config.dropped_too_long,
                "losses": result.losses,
                "train_s": round(result.seconds, 1),
                "s_per_step": round(result.seconds / max(len(result.losses), 1), 2),
                "precision": result.config.precision or cfg.precision,
            }

        # the data by the identity of the stage that wrote it (its folder may move)
        return self._stage(self.seeded(f"train/{arm}", seed), cfg.identity(data.identity), work)

    @staticmethod
    def seeded(name: str, seed: int | None) -> str:
        """A stage name with its training seed (always, so that an experiment run one seed at a
        time reuses the seeds already trained)."""
        return name if seed is None else f"{name}/seed-{seed}"

    @staticmethod
    def label(name: str, arm: str, decoding: str, seed: int | None) -> str:
        """An evaluation's label: `sft-react_evu-none-seed-0` (its stage is `eval/<label>`)."""
        return _Experiment.seeded(f"{name}-{arm}-{decoding}".replace("+", "_"), seed).replace("/", "-")

    # -- 4: evaluation -------------------------------------------------------------------------
    def served(self, model: str) -> str:
        """The model string that plays `model` (`hf:DIR`) on the configured engine: itself, or
        the GGUF of its folder (`gguf_dtype`) on the embedded llama.cpp (converted once, kept
        beside it)."""
        if self.config.eval_engine == "hf":
            return model
        from evu_programs.lm.gguf_export import gguf_of

        ref = ModelRef.parse(model)
        self.say(f"  {model}: served by llama.cpp from its {self.config.gguf_dtype} GGUF")
        return str(ModelRef.gguf(gguf_of(ref.path or Path(model), dtype=self.config.gguf_dtype)))

    def evaluate(self, name: str, seed: int | None, model: _Model, arm: str, decoding: str) -> EvalRow:
        c = self.config
        cfg = c.eval_config(arm, decoding, model.plays).model_copy(
            update={"cache_dir": str(self.out / "cache" / "eval")}
        )
        # the model by its training stage's identity (its folder may move), and the engine that
        # plays it; workers and backend change how fast, not what. The probe reads the checkpoint
        # whatever engine plays, so its identity is the row's without the engine.
        engine = _hf_engine() if c.eval_engine == "hf" else f"{c.eval_engine}/{c.gguf_dtype}"
        row_settings = stage_identity(cfg, model=model.identity)
        settings = {**row_settings, "eval_engine": engine}
        label = self.label(name, arm, decoding, seed)

        def work(folder: Path, resume: bool) -> dict[str, Any]:
            from evu_programs.runs.runner import run

            result = run(
                config=cfg, out=folder / "run", resume=resume, progress=False,
                on_episode=lambda r: self.say(f"  {label}: {r.episode_id} {_outcome(r)}, {r.steps} steps"),
            )  # fmt: skip
            return {"run": str(result.out), "episodes": len(result.records)}

        done = self._stage(f"eval/{label}", settings, work)
        # Measured from the run directory every time, never taken from a saved summary: a
        # reused evaluation is then read by the checker and metrics of the code that reports it.
        row = eval_row(name, arm, decoding, Path(done.summary["run"]), c.env, c.env_options)
        if seed is not None and len(c.seeds) > 1:
            row = row.model_copy(update={"seed": seed})
        self.stages[f"eval/{label}"].update(row.model_dump(mode="json"))
        if c.probe:
            # validated, so a reused stage's JSON lists read as the same tuples as a fresh one's
            probed = self.probe(label, model.weights, arm, row_settings)
            row = EvalRow.model_validate(row.model_dump() | probed)
        return row

    @functools.cached_property
    def probe_set(self) -> dict[str, Any]:
        """The probe's shared trajectories: the held-out tasks' expert paths, annotated from the
        env's true state once per arm (`probe-set/<arm>`), so every row is probed on the same
        states in its own variant's prompts."""
        found: dict[str, Any] = {"runs": [], "identities": [], "note": None}
        for arm in self.config.arms:
            cfg = self.config.probe_set_config(arm)
            cfg = cfg.model_copy(update={"cache_dir": str(self.out / "cache" / "annotate")})

            def work(folder: Path, resume: bool, cfg: Any = cfg) -> dict[str, Any]:
                from evu_programs.export.annotate import annotate

                try:
                    result = annotate(config=cfg, out=folder / "run", resume=resume)
                except EvuError as exc:
                    return {"run": None, "note": f"no shared trajectories: {exc}"}
                return {"run": str(result.out), "kept": len(result.kept)}

            done = self._stage(f"probe-set/{arm}", stage_identity(cfg), work)
            found["identities"].append(done.identity)
            if done.summary.get("run"):
                found["runs"].append(done.summary["run"])
            else:
                found["note"] = done.summary.get("note")
        return found

    def probe(self, label: str, weights: str, arm: str, settings: dict[str, Any]) -> dict[str, Any]:
        """The shared probe of one row (`probing.shared`): the checkpoint `weights` (`hf:DIR`)
        under the row's variant on the shared cases, at the matched stage and at `updated`,
        counted in cases. Its calls are cached in `cache/probe`, whatever ran before it."""
        shared = self.probe_set
        how = SharedProbeSettings(max_cases=self.config.max_cases, weights=f"checkpoint{_hf_suffix()}")

        def work(folder: Path, resume: bool) -> dict[str, Any]:
            from evu_programs.lm.configure import configure_cache
            from evu_programs.probing.shared import shared_probe_value

            _empty(folder)
            configure_cache(self.out / "cache" / "probe")
            if shared["note"]:
                return {"probe_A": None, "probe_n": 0, "note": shared["note"]}
            return shared_probe_value(shared["runs"], arm, weights, folder, how.max_cases)

        identity = {**settings, **how.model_dump(mode="json"), "probe_set": shared["identities"]}
        found = self._stage(f"probe/{label}", identity, work).summary
        keys = ("probe_A", "probe_ci", "probe_stage", "probe_updated_A", "probe_updated_ci")
        return {
            **{k: found.get(k) for k in keys},
            "probe_n": found.get("probe_n", 0),
            "probe_note": found.get("note"),
        }

    def _stage(
        self, name: str, settings: dict[str, Any], work: Callable[[Path, bool], dict[str, Any]]
    ) -> _Done:
        stage = Stage(self.out, name, settings)
        summary = stage.run(work, self.say)
        self.stages[name] = {"identity": stage.identity, **summary}
        return _Done(summary, stage.identity)

    # -- the whole experiment ------------------------------------------------------------------
    def models(self) -> dict[tuple[str, str, int | None], _Model]:
        """Annotate, export and train every arm (stages 1-3): each model to evaluate, by (base or
        sft, arm, seed)."""
        from evu_programs.train.base import prepare_base_model

        c = self.config
        trained: dict[tuple[str, int], _Done] = {}
        for arm in c.arms:
            data = self.export(arm, self.annotate(arm))
            for each in c.seeds:
                trained[(arm, each)] = self.train(arm, each, data)
        models: dict[tuple[str, str, int | None], _Model] = {
            ("sft", a, s): _Model(self.served(t.summary["model"]), t.identity, t.summary["model"])
            for (a, s), t in trained.items()
        }
        if c.eval_base:
            weights = str(ModelRef.hf(prepare_base_model(c.base_model)))
            base = _Model(self.served(weights), c.base_model, weights)
            models |= {("base", a, None): base for a in c.arms}
        return models

    def __call__(self) -> list[EvalRow]:
        c = self.config
        models = self.models()
        # The comparison itself first (the trained models, under every decoding, seed by seed),
        # then the base rows: a run stopped early already holds the rows that answer the question.
        plan = [key for key in _evaluations(c) if (key[0], key[1], key[2]) in models]
        shown = list(itertools.product(c.arms, ("base", "sft"), [None, *c.seeds], c.decodings))
        rows: list[EvalRow] = []
        for name, arm, seed, decoding in plan:
            rows.append(self.evaluate(name, seed, models[(name, arm, seed)], arm, decoding))
            rows.sort(key=lambda r: shown.index((r.variant, r.model, r.seed, r.decoding)))
            # the report grows with each evaluation, so a long experiment can be read as it goes
            write_report(self.out, c, rows, self.stages, pending=len(plan) - len(rows))
        return rows


def _hf_suffix() -> str:
    """What transformers' placement here (`lm.hf.hf_placement`) adds to an identity: nothing on
    the CPU, `~cuda-bf16` on a GPU (which reads other numbers, so its stages are others)."""
    from evu_programs.lm.hf import hf_placement, placement_suffix

    return placement_suffix(hf_placement())


def _hf_engine() -> str:
    return f"hf{_hf_suffix()}"


def _evaluations(c: SftCompareConfig) -> list[tuple[str, str, int | None, str]]:
    """Every evaluation as (base or sft, arm, seed, decoding), in the order they are played."""
    return [
        (name, arm, seed, decoding)
        for name in ("sft", "base")
        for seed in ([None] if name == "base" else list(c.seeds))
        for decoding in c.decodings
        for arm in c.arms
        if name == "sft" or c.eval_base
    ]


def stage_plan(config: SftCompareConfig) -> list[str]:
    """The stages the experiment runs, in order (`dry_run` prints them)."""
    c = config
    plan: list[str] = []
    for arm in c.arms:
        plan += [f"annotate/{arm}", f"export/{arm}"]
        plan += [_Experiment.seeded(f"train/{arm}", s) for s in c.seeds]
    for name, arm, seed, decoding in _evaluations(c):
        label = _Experiment.label(name, arm, decoding, seed)
        plan.append(f"eval/{label}")
        if c.probe:
            if not any(p.startswith("probe-set/") for p in plan):
                plan += [f"probe-set/{arm}" for arm in c.arms]
            plan.append(f"probe/{label}")
    return plan


def sft_compare(
    config: SftCompareConfig | None = None,
    *,
    out: str | Path,
    on_event: Callable[[str], None] | None = None,
    overwrite: bool = False,
    **settings: Any,
) -> CompareResult:
    """Run the SFT comparison into `out` (see the module docstring) and write its report.

        Settings come from `config`, then `settings` (any `SftCompareConfig` field). `out` must be
        new, empty, or an earlier experiment's folder (whose finished stages are reused when their
        settings match); `overwrite` lets it write into a folder holding other files (they are left
    as they are). `on_event` receives one line per stage event and training step."""
    from evu_programs.experiment.config import load_config

    if config is None:
        config = load_config(**settings)
    elif settings:
        config = load_config(**{**config.model_dump(), **settings})
    config.check()
    out = Path(out)
    if config.dry_run:  # nothing is written: the plan alone
        plan = stage_plan(config)
        return CompareResult(out, config, [], {"plan": plan})
    empty_dir = out.is_dir() and not any(out.iterdir())
    if not empty_dir:
        claim_output(out, overwrite=overwrite, ours=_is_experiment)
    out.mkdir(parents=True, exist_ok=True)
    if _is_experiment(out):
        _check_format(out)
    record = {"stage_format": STAGE_FORMAT, **config.model_dump(mode="json")}
    write_atomic(out / EXPERIMENT_FILE, json.dumps(record, indent=2) + "\n")
    experiment = _Experiment(config, out, on_event or (lambda _: None))
    rows = experiment()
    stages_file = json.dumps(experiment.stages, indent=2, default=str) + "\n"
    write_atomic(out / "stages.json", stages_file)
    return CompareResult(out, config, rows, experiment.stages)
