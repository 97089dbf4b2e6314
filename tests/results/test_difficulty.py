"""`evu report --by-difficulty`: ALFWorld runs by the paper's difficulty buckets, each X+evu run
beside its X run, with Wilson intervals and the relative gain."""

from __future__ import annotations

import pytest

from evu_programs.envs.base import Task
from evu_programs.records import EpisodeRecord
from evu_programs.testing.synthetic import write_synthetic_run
from tests.helpers import evu_in_process, one_error_line

#: (difficulty, react successes of 4, react+evu successes of 4)
BUCKETS = [("0-4", 2, 3), ("5-8", 1, 2), ("9-12", 0, 1), ("13-16", 2, 2)]


def _run(root, variant: str, wins: dict[str, int]):
    records = []
    for level, _, _ in BUCKETS:
        for i in range(4):
            task = Task(id=f"alfworld/unseen/{level}/{i}", env="alfworld", name="pick", variation=i,
                        split="unseen", data={"difficulty": level})  # fmt: skip
            records.append(EpisodeRecord(episode_id=task.id, task=task, variant=variant, mode="fused",
                                         model="m", success=i < wins[level]))  # fmt: skip
    return write_synthetic_run(root / variant, records, env="alfworld", split="unseen")


@pytest.fixture
def runs(tmp_path):
    react = _run(tmp_path, "react", {b: r for b, r, _ in BUCKETS})
    evu = _run(tmp_path, "react+evu", {b: e for b, _, e in BUCKETS})
    return react, evu


def test_buckets_rates_and_relative_gain(runs, tmp_path):
    done = evu_in_process("report", *map(str, runs), "--by-difficulty", "--csv", str(tmp_path / "d.csv"),
                          "--plot", str(tmp_path / "d.png"))  # fmt: skip
    assert done.returncode == 0, done.stderr
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("| react+evu vs react")]
    assert [ln.split(" | ")[3] for ln in lines] == ["0-4", "5-8", "9-12", "13-16"]
    assert "| 2/4 = 50% (15%-85%) | 3/4 = 75% (30%-95%) | +50% |" in lines[0]
    assert "+100%" in lines[1] and lines[2].endswith("| n/a |") and lines[3].endswith("| +0% |")
    csv = (tmp_path / "d.csv").read_text().splitlines()
    assert len(csv) == 5 and csv[0].startswith("base,evu,model")
    assert (tmp_path / "d.png").read_bytes()[:4] == b"\x89PNG"


def test_no_pair_or_no_alfworld_run_is_one_line(runs, tmp_path):
    react, _ = runs
    one_error_line(
        evu_in_process("report", str(react), "--by-difficulty"), "pairs each X+evu run with an X run"
    )
    records = [EpisodeRecord(episode_id="t", task=Task(id="t", env="scienceworld", name="x"), variant="react",
                             mode="fused", model="m")]  # fmt: skip
    sw = write_synthetic_run(tmp_path / "sw", records)
    one_error_line(evu_in_process("report", str(sw), "--by-difficulty"), "needs ALFWorld runs")
