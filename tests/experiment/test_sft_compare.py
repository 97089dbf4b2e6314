"""The SFT comparison end to end at a tiny size: generated ALFWorld games, a tiny offline model.

Two train games and two held-out games; each arm's expert paths (ReAct, EVU and the
length-matched filler control) annotated from the env's true state, exported, trained 2 steps,
and every model played 2 steps per held-out game. The test checks the stages, the files, the
report's rows (belief precision and recall beside the trivial baselines, the probe on one shared
set of cases at matched stages, each arm's target length and action-token share, the Fisher exact
test of success between the trained arms, the plot), and that a second call reuses every stage."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.alfworld]

pytest.importorskip("alfworld", reason="the alfworld extra is not installed")

TYPES = ("pick_and_place_simple", "look_at_obj_in_light")
VARIANTS = ["react", "react+evu", "react+filler"]
DECODINGS = ["none", "actions"]


@pytest.fixture(scope="module")
def games(tmp_path_factory) -> Path:
    from evu_programs.envs.alfworld import generate_games

    root = tmp_path_factory.mktemp("alfworld-data")
    generate_games(root, per_type=1, seed=3, split="train", task_types=TYPES)
    generate_games(root, per_type=1, seed=4, split="unseen", task_types=TYPES)
    return root


@pytest.fixture(scope="module")
def tiny_alfworld_base(tmp_path_factory, games) -> Path:
    """A tiny base model whose tokenizer was trained on the prompts the experiment will send."""
    import evu_programs as evu
    from tests.train.tiny_lm import build_tiny_base

    mp = pytest.MonkeyPatch()
    mp.setenv("ALFWORLD_DATA", str(games))
    try:
        texts: list[str] = []
        for variant in VARIANTS:
            out = tmp_path_factory.mktemp("texts") / "run"
            result = evu.annotate(
                variant, "alfworld", "train", out=out, annotator="env", on_episode=lambda r: None
            )
            for record in result.kept:
                for step in record.trajectory:
                    for call in step.calls:
                        texts += [m["content"] for m in call.messages] + [call.completion]
    finally:
        mp.undo()
    assert texts
    return build_tiny_base(texts, tmp_path_factory.mktemp("tiny") / "base")


def test_two_tasks_two_steps(games, tiny_alfworld_base, tmp_path, monkeypatch):
    import evu_programs as evu

    monkeypatch.setenv("ALFWORLD_DATA", str(games))
    out = tmp_path / "exp"
    events: list[str] = []
    settings = dict(
        env="alfworld",
        variants=VARIANTS,
        base_model=str(tiny_alfworld_base),
        steps=2,
        learning_rate=1e-3,
        max_length=8192,
        eval_limit=2,
        max_steps=2,
        precision="fp32",
        decodings=DECODINGS,
        max_cases=2,
    )
    result = evu.sft_compare(out=out, on_event=events.append, **settings)

    # stages: one annotation, export and training per variant; base and sft x 2 decodings each
    for variant in VARIANTS:
        for stage in ("annotate", "export", "train"):
            folder = out / stage / variant / ("seed-0" if stage == "train" else "")
            saved = json.loads((folder / "stage.json").read_text())
            assert saved["summary"] is not None, (stage, variant)
        assert (out / "train" / variant / "seed-0" / "model" / "train_config.json").is_file()
    evals = sorted(p.name for p in (out / "eval").iterdir())
    assert len(evals) == 2 * len(VARIANTS) * len(DECODINGS)

    # the same expert tasks for both variants, and shared fields identical (ReAct's thought = EVU's)
    stages = result.stages
    assert stages["annotate/react"]["tasks"] == stages["annotate/react+evu"]["tasks"]
    assert len(stages["annotate/react"]["tasks"]) == 2
    assert stages["annotate/react+evu"]["measures"]["contradicted_share"] is not None  # the searching expert

    # what each arm trains on: EVU's targets are longer, the filler's within 10% of EVU's
    data = {v: stages[f"export/{v}"] for v in VARIANTS}
    for v in VARIANTS:
        assert data[v]["target_tokens"] > 0 and 0 < data[v]["action_token_share"] < 1, v
    assert data["react+evu"]["target_tokens"] > data["react"]["target_tokens"]
    assert data["react+evu"]["action_token_share"] < data["react"]["action_token_share"]
    assert abs(data["react+filler"]["target_tokens"] / data["react+evu"]["target_tokens"] - 1) <= 0.10

    # the probe: one shared set of cases (the held-out expert paths, one annotation per arm)
    for v in VARIANTS:
        assert json.loads((out / "probe-set" / v / "stage.json").read_text())["summary"]["run"]

    # files and rows
    for name in ("report.md", "results.json", "experiment.json", "stages.json"):
        assert (out / name).is_file(), name
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert len(rows) == len(result.rows) == 2 * len(VARIANTS) * len(DECODINGS)
    assert {(r["model"], r["variant"], r["decoding"]) for r in rows} == {
        (m, v, d) for m in ("base", "sft") for v in VARIANTS for d in DECODINGS
    }
    probed = [r for r in rows if r["probe_A"] is not None]
    assert probed and len({r["probe_n"] for r in probed}) == 1  # every row on the same cases
    for row in probed:
        # matched: before anything of step t is written (ReAct's prompt; EVU's and the filler's
        # first field's), with `updated` (after the belief) for the arm that writes one
        assert row["probe_stage"] == ("subsequent" if row["variant"] == "react" else "current"), row
        lo, hi = row["probe_ci"]
        assert lo <= row["probe_A"] <= hi
        assert (row["probe_updated_A"] is not None) == (row["variant"] == "react+evu"), row
    for row in rows:
        assert row["episodes"] == 2 and row["errors"] == 0, row
        assert 0 < row["steps"] <= 4
        assert row["tokens_per_step"] > 0 and row["s_per_step"] > 0
        if row["decoding"] == "actions":
            assert row["parse_rate"] == 1.0, row  # the grammar makes every reply parse
        if row["variant"] != "react+evu":  # ReAct (and its filler control) state no belief
            assert row["belief"] is None and row["belief_precision"] is None and row["belief_verdict"] is None
        elif row["decoding"] == "actions":  # the grammar writes every field: the belief is scored
            belief = row["belief"]
            assert belief is not None and row["belief_verdict"] is not None, row
            assert list(belief["baselines"]) == ["last observation", "last go-to + taken", "constant"]
            steps = belief["model"]["steps"]
            assert steps > 0 and all(b["steps"] == steps for b in belief["baselines"].values())
            total = belief["model"]["total"]
            assert row["belief_recall"] == total["recall"] and 0 <= total["recall"] <= 1
            assert total["knowable"] <= total["knowable_steps"]  # once per change <= every step
            assert set(belief["model"]["by_type"]) >= {
                "location",
                "holding",
                "object location",
                "object state",
            }
    report = (out / "report.md").read_text()
    main, beliefs, success = report.split("\n## ")[:3]
    table = [line for line in main.splitlines() if line.startswith("| ")]
    assert len(table) == 1 + len(rows)  # header + one row per model x decoding
    assert "belief precision / recall" in table[0] and f"sft react+evu ({DECODINGS[-1]})" in report
    assert "probe A, matched stage (95% CI)" in table[0] and "length match: `react+filler`" in report
    assert "action line" in main and "The cases: a case is step t" in main
    # the belief table: an n/a line per ReAct row, the model and its three baselines per EVU row
    belief_lines = [line for line in beliefs.splitlines() if line.startswith("| ")][1:]
    scored = [r for r in rows if r["belief"] is not None]
    assert len(belief_lines) == (len(rows) - len(scored)) + 4 * len(scored)
    for name in ("last observation", "last go-to + taken", "constant"):
        assert sum(f"|  | {name} |" in line for line in belief_lines) == len(scored), name
    # success: a two-sided Fisher exact test between every two trained arms, per decoding
    tests = json.loads((out / "results.json").read_text())["success_tests"]
    assert [t["decoding"] for t in tests] == [d for d in DECODINGS for _ in range(3)]
    assert all(0 < t["fisher_p"] <= 1 and t["a_finished"] == t["b_finished"] == 2 for t in tests)
    assert success.startswith("Success between the trained arms")
    assert success.count("Fisher p = ") == len(tests)
    # paired by task: the arms play the same held-out tasks, so every pair shares all of them
    for t in tests:
        pair = t["paired"]
        assert pair["tasks"] == 2 and pair["both"] + pair["a_only"] + pair["b_only"] + pair["neither"] == 2
        assert pair["both"] + pair["a_only"] == t["a_successes"] and 0 < pair["mcnemar_p"] <= 1
    assert success.count("McNemar exact p = ") == len(tests)
    if importlib.util.find_spec("matplotlib") is not None:
        assert (out / "results.png").read_bytes()[:4] == b"\x89PNG"

    # a second call reuses every finished stage and writes the same rows
    again: list[str] = []
    second = evu.sft_compare(out=out, on_event=again.append, **settings)
    assert all("reused" in line for line in again if ": " in line and not line.startswith("  "))
    assert [r.model_dump() for r in second.rows] == [r.model_dump() for r in result.rows]

    # the trained models on llama.cpp: annotation and training reused, each checkpoint converted
    # to a GGUF beside it and served by the embedded llama.cpp with its grammar
    pytest.importorskip("xllamacpp")
    from evu_programs.runs.store import open_run

    served_events: list[str] = []
    served = evu.sft_compare(
        out=out, on_event=served_events.append,
        **{**settings, "eval_engine": "llama.cpp", "decodings": ["actions"], "eval_base": False},
    )  # fmt: skip
    assert any(line.startswith("train/react+evu/seed-0: reused") for line in served_events)
    labels = [(r.model, r.variant, r.decoding) for r in served.rows]
    assert labels == [("sft", v, "actions") for v in VARIANTS]
    for variant, row in zip(VARIANTS, served.rows, strict=True):
        assert (out / "train" / variant / "seed-0" / "model" / "model-q8_0.gguf").is_file()  # the default
        assert row.episodes == 2 and row.errors == 0 and row.parse_rate == 1.0, row
        run_dir = Path(served.stages[f"eval/sft-{variant.replace('+', '_')}-actions-seed-0"]["run"])
        records = open_run(run_dir, need_episodes=True).records()
        models = {call.model for r in records for step in r.trajectory for call in step.calls}
        assert models and all(m.startswith("openai/gguf-model-q8_0-") for m in models), models
    assert "llama.cpp (each checkpoint as a q8_0 GGUF)" in (out / "report.md").read_text()
    # the probe reads each checkpoint itself in transformers, whatever engine played: the rows'
    # probe stages are reused from the transformers run, with the same figures
    first = {(r.variant, r.decoding): r for r in result.rows if r.model == "sft"}
    for variant, row in zip(VARIANTS, served.rows, strict=True):
        label = f"sft-{variant.replace('+', '_')}-actions-seed-0"
        assert any(e.startswith(f"probe/{label}: reused") for e in served_events), served_events
        before = first[(variant, "actions")]
        assert (row.probe_A, row.probe_n) == (before.probe_A, before.probe_n)
        probed = json.loads((out / "probe" / label / "shared.json").read_text())["rows"][0]["model"]
        assert probed.startswith("hf/model@"), probed


def test_a_stage_resumes_and_reruns_on_other_settings(tmp_path):
    """An unfinished stage resumes; a stage made with other settings runs again."""
    from evu_programs.experiment.stages import Stage

    root = tmp_path / "exp"
    calls = []

    def work(folder: Path, resume: bool):
        calls.append(resume)
        (folder / "part").write_text("x")
        if len(calls) == 1:
            raise KeyboardInterrupt  # killed mid-stage
        return {"n": 1}

    stage = Stage(root, "train/react", {"steps": 2})
    with pytest.raises(KeyboardInterrupt):
        stage.run(work, lambda _: None)
    assert stage.finished() is None
    assert stage.run(work, lambda _: None)["n"] == 1 and calls == [False, True]  # resumed
    assert Stage(root, "train/react", {"steps": 2}).finished()["n"] == 1
    other = Stage(root, "train/react", {"steps": 3})
    assert other.finished() is None
    assert other.run(lambda folder, resume: {"n": 2, "resume": resume}, lambda _: None)["resume"] is False


def test_bad_settings_are_one_line(tmp_path):
    from evu_programs.errors import EvuError, UnknownNameError
    from evu_programs.experiment import load_config

    with pytest.raises(UnknownNameError, match=r"unknown variant 'react\+nope'"):
        load_config(variants=["react", "react+nope"])
    with pytest.raises(EvuError, match="decodings"):
        load_config(decodings=["grammar"])
    with pytest.raises(EvuError, match="--annotator lm needs --annotator-model"):
        load_config(annotator="lm")
    toml = tmp_path / "exp.toml"
    toml.write_text('[sft-compare]\nenv = "alfworld"\nsteps = 3\nvariants = ["react", "react+dbi"]\n')
    config = load_config(toml, steps=5)
    assert (config.steps, config.variants) == (5, ["react", "react+dbi"])  # options win over the file


def test_cli_refuses_a_folder_of_other_files(tmp_path):
    from typer.testing import CliRunner

    from evu_programs.cli.app import app

    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "notes.txt").write_text("keep me")
    result = CliRunner().invoke(app, ["experiment", "sft-compare", "--out", str(folder), "--steps", "1"])
    assert result.exit_code == 2
    assert "already there" in result.output and "Traceback" not in result.output
    assert (folder / "notes.txt").read_text() == "keep me" and sorted(p.name for p in folder.iterdir()) == [
        "notes.txt"
    ]
