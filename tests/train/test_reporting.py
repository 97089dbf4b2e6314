"""`--report-to`: the trainers' figures in TensorBoard (and W&B), besides their JSONL logs.

GRPO writes its step records through `reporting.Reporter`, read back here with TensorBoard's own
`EventAccumulator`; SFT hands the choice to TRL, whose event file must land in `OUT/logs`. The
W&B sink is checked through a stand-in `wandb` module (no network, no account); a missing
package is refused in one line before anything is written."""

from __future__ import annotations

import json
import sys
import types

import pytest

from tests.helpers import evu_in_process, one_error_line
from tests.train.sft_rows import write_sft

VARIANT = "nothinking+dbi"
LIGHT = "evu_programs.testing.lightenv:LIGHT_SPEC"


def _scalars(logdir, tag):
    """(step, value) of every event of `tag` under `logdir`, as TensorBoard itself reads them."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(logdir))
    events.Reload()
    return [(e.step, e.value) for e in events.Scalars(tag)]


@pytest.fixture(scope="module")
def light(tmp_path_factory):
    """A light-env gold run and a tiny base model whose tokenizer was trained on its calls."""
    from tiny_lm import build_tiny_base

    import evu_programs as evu
    from evu_programs.testing.lightenv import LIGHT_SPEC, LightEnv
    from evu_programs.testing.scripted import ScriptedLM, gold_responder

    task = LIGHT_SPEC.tasks("seen")[0]
    root = tmp_path_factory.mktemp("light")
    result = evu.run(VARIANT, env=LIGHT_SPEC, tasks=[task], out=root / "gold",
                     model=ScriptedLM(gold_responder(LightEnv().expert_actions(task))),
                     cache_dir=root / "cache")  # fmt: skip
    calls = [c for s in result.records[0].trajectory for c in s.calls]
    texts = [m["content"] for c in calls for m in c.messages] + [c.completion for c in calls]
    return root / "gold", build_tiny_base(texts, root / "base")


def test_report_to_takes_names_lists_and_commas_and_refuses_the_rest():
    from evu_programs.errors import EvuError
    from evu_programs.train.grpo_config import GrpoConfig
    from evu_programs.train.sft_config import SftConfig

    assert SftConfig(data="d.jsonl").report_to == ["none"] == GrpoConfig().report_to
    assert GrpoConfig(report_to="tensorboard").report_to == ["tensorboard"]
    assert SftConfig(data="d", report_to="wandb, tensorboard,wandb").report_to == ["wandb", "tensorboard"]
    assert GrpoConfig(report_to=["tensorboard", "wandb"]).report_to == ["tensorboard", "wandb"]
    with pytest.raises(EvuError, match=r"unknown report-to 'tb'; valid: none, tensorboard, wandb"):
        GrpoConfig(report_to="tb")
    with pytest.raises(EvuError, match="none with tensorboard"):
        SftConfig(data="d", report_to=["none", "tensorboard"])
    # where a run logs changes nothing it trains: the SFT comparison's stage identity ignores it
    assert SftConfig(data="d", report_to="tensorboard").identity("x") == SftConfig(data="d").identity("x")


@pytest.mark.parametrize(
    ("verb", "args", "needle"),
    [
        ("train-grpo", ["--env", LIGHT, "--report-to", "wandb", "--report-to", "tensorboard"],
         "--report-to wandb needs wandb: pip install wandb"),
        ("train-grpo", ["--env", LIGHT, "--split", "seen", "--report-to", "tensorboard"],
         "--report-to tensorboard needs tensorboard: pip install tensorboard"),
        ("train-sft", ["DATA", "--report-to", "none,tensorboard"], "none with tensorboard"),
        ("train-sft", ["DATA", "--report-to", "tensorboard"], "pip install tensorboard"),
    ],
)  # fmt: skip
def test_a_missing_package_is_one_line_before_anything_is_written(verb, args, needle, tmp_path, monkeypatch):
    for package in ("tensorboard", "wandb"):  # `import` of either now fails, as if not installed
        monkeypatch.setitem(sys.modules, package, None)
    data = tmp_path / "sft.jsonl"
    data.write_text("")
    out = tmp_path / "out"
    one_error_line(evu_in_process(verb, *[str(data) if a == "DATA" else a for a in args], "--out", str(out)),
                   needle)  # fmt: skip
    assert not out.exists()


def test_grpo_writes_each_steps_figures_to_tensorboard(light, tmp_path):
    """Two steps of the tiny model: TensorBoard holds the JSONL's figures at the same steps, the
    held-out evaluations beside them, and train_config.json records the choice (no departure)."""
    import evu_programs as evu
    from evu_programs.testing.lightenv import LIGHT_SPEC

    result = evu.train_grpo(
        LIGHT_SPEC, VARIANT, out=tmp_path / "rl", split="seen", limit=1, base_model=light[1], steps=2,
        group=2, max_steps=2, max_response=12, learning_rate=1e-3, keep_zero_advantage=True,
        eval_tasks=LIGHT_SPEC.tasks("unseen")[:1], report_to=["tensorboard"],
    )  # fmt: skip
    out = result.out
    logged = [json.loads(line) for line in (out / "grpo_log.jsonl").read_text().splitlines()]
    assert [row["step"] for row in logged] == [1, 2]
    for name in ("loss", "kl", "reward", "invalid_rate", "samples", "step_s"):
        assert _scalars(out / "logs", f"train/{name}") == [
            (row["step"], pytest.approx(row[name], rel=1e-6, abs=1e-7)) for row in logged
        ]
    evaluated = [json.loads(line) for line in (out / "eval.jsonl").read_text().splitlines()]
    assert _scalars(out / "logs", "eval/success") == [(e["step"], e["success"]) for e in evaluated]
    assert [e["step"] for e in evaluated] == [0, 2]
    config = json.loads((out / "train_config.json").read_text())
    assert config["config"]["report_to"] == ["tensorboard"]
    assert "report_to" not in config["paper_departures"] and "report_to" not in config["settings"]


def test_sft_hands_report_to_to_trl_and_its_events_land_in_out_logs(light, tmp_path):
    from evu_programs.train import train_sft
    from evu_programs.train.losslog import read_loss_log

    data = write_sft(light[0], tmp_path / "sft.jsonl", "messages")
    out = tmp_path / "sft"
    result = train_sft(data, out=out, base_model=light[1], steps=1, batch_size=2, report_to="tensorboard")
    losses = [(p.step, p.loss) for p in read_loss_log(out / "loss.jsonl")]
    assert len(losses) == 1 and _scalars(out / "logs", "train/loss") == [
        (step, pytest.approx(loss, rel=1e-6)) for step, loss in losses
    ]
    assert not (out / "trainer").exists()  # TRL's work folder goes; the logs stay
    assert result.config.config["report_to"] == ["tensorboard"]


def test_sft_trl_config_reports_to_the_sinks_asked(light, tmp_path):
    from evu_programs.train import build_trainer, read_sft_data

    data = read_sft_data(write_sft(light[0], tmp_path / "sft.jsonl", "messages"))
    settings = {"steps": 1, "learning_rate": 1e-3, "batch_size": 2, "max_length": 8192}
    trainer, _ = build_trainer(data, light[1], tmp_path / "w", report_to="tensorboard",
                               log_dir=tmp_path / "logs", **settings)  # fmt: skip
    assert trainer.args.report_to == ["tensorboard"]
    quiet, _ = build_trainer(data, light[1], tmp_path / "w2", **settings)
    assert quiet.args.report_to == []  # TRL's spelling of "none"


def test_a_resumed_reporter_replaces_the_steps_after_its_checkpoint(tmp_path):
    """A run stopped after step 3 and resumed from its step-2 checkpoint writes step 3 again:
    TensorBoard shows the resumed run's step 3, not both."""
    from evu_programs.train.reporting import Reporter

    first = Reporter(tmp_path, ["tensorboard"])
    for step in (1, 2, 3):
        first.log({"step": step, "loss": float(step)}, step)
    first.close()
    resumed = Reporter(tmp_path, ["tensorboard"], first=3)
    for step in (3, 4):
        resumed.log({"step": step, "loss": 10.0 * step, "note": "text", "kl": None}, step)
    resumed.close()
    assert _scalars(tmp_path, "train/loss") == [(1, 1.0), (2, 2.0), (3, 30.0), (4, 40.0)]


class _FakeRun:
    def __init__(self, **options):
        self.options, self.id, self.logged, self.finished = options, options.get("id", "run-1"), [], False

    def log(self, data, step):
        self.logged.append((data, step))

    def finish(self):
        self.finished = True


@pytest.fixture
def fake_wandb(monkeypatch):
    """A `wandb` module that records the runs it starts (the real one is not needed)."""
    module = types.ModuleType("wandb")
    module.runs = []

    def init(**options):
        module.runs.append(_FakeRun(**options))
        return module.runs[-1]

    module.init = init
    monkeypatch.setitem(sys.modules, "wandb", module)
    for name in ("WANDB_PROJECT", "WANDB_DIR", "RANK"):
        monkeypatch.delenv(name, raising=False)
    return module


def test_the_wandb_sink_logs_each_record_and_a_resume_continues_its_run(fake_wandb, tmp_path):
    from evu_programs.train.grpo_records import GRPOPoint
    from evu_programs.train.reporting import Reporter

    reporter = Reporter(tmp_path / "logs", ["wandb"], config={"steps": 2})
    point = GRPOPoint(step=1, reward=0.5, success=1.0, score=50.0, invalid_rate=0.0, episodes=2, loss=0.25)
    reporter.log(point, 1)
    reporter.log({"success": 0.0, "episodes": 1}, 1, prefix="eval")
    reporter.close()
    (run,) = fake_wandb.runs
    assert run.options == {"project": "evu-programs", "dir": str(tmp_path / "logs"), "config": {"steps": 2}}
    assert run.logged[0][1] == 1 and run.logged[0][0]["train/loss"] == 0.25
    assert "train/kl" not in run.logged[0][0] and "train/step" not in run.logged[0][0]  # unset, the axis
    assert run.logged[0][0] == {f"train/{k}": float(v) for k, v in point.model_dump().items()
                                if k != "step" and v is not None}  # fmt: skip
    assert run.logged[1] == ({"eval/success": 0.0, "eval/episodes": 1.0}, 1)
    assert run.finished
    Reporter(tmp_path / "logs", ["wandb"], first=2).close()
    assert fake_wandb.runs[1].options["id"] == "run-1" and fake_wandb.runs[1].options["resume"] == "allow"


def test_only_the_first_process_reports(fake_wandb, tmp_path, monkeypatch):
    from evu_programs.train.reporting import Reporter

    monkeypatch.setenv("RANK", "1")
    reporter = Reporter(tmp_path / "logs", ["wandb", "tensorboard"])
    reporter.log({"loss": 1.0}, 1)
    reporter.close()
    assert fake_wandb.runs == [] and not (tmp_path / "logs").exists()


def test_a_wandb_run_that_cannot_start_is_one_line(fake_wandb, tmp_path):
    from evu_programs.errors import EvuError
    from evu_programs.train.reporting import Reporter

    def refuse(**options):
        raise RuntimeError("api_key not configured (no-tty)\ncall wandb.login(key=[your_api_key])")

    fake_wandb.init = refuse
    with pytest.raises(EvuError) as caught:
        Reporter(tmp_path / "logs", ["wandb"])
    assert str(caught.value) == (
        "--report-to wandb: api_key not configured (no-tty) (run `wandb login`, or set WANDB_MODE=offline)"
    )
