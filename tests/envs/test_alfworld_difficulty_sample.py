"""The paper's difficulty sample: N tasks spread evenly over the four subgoal buckets, seeded,
written as a split file that `--split-file` reads back."""

from __future__ import annotations

import json

import pytest

from evu_programs.envs.alfworld.difficulty import stratified_sample
from evu_programs.envs.base import Task
from tests.helpers import evu_in_process, one_error_line


def _tasks(counts: dict[str, int]) -> list[Task]:
    return [
        Task(
            id=f"alfworld/unseen/{level}/{i}",
            env="alfworld",
            name="t",
            variation=i,
            data={"difficulty": level},
        )
        for level, k in counts.items()
        for i in range(k)
    ]


def test_even_over_the_buckets_and_made_up_where_one_is_short():
    tasks = _tasks({"0-4": 80, "5-8": 80, "9-12": 30, "13-16": 80, "17+": 5})
    chosen, took = stratified_sample(tasks, 200, seed=0)
    assert took == {"0-4": 57, "5-8": 57, "9-12": 30, "13-16": 56} and len(chosen) == 200
    assert all(t.data["difficulty"] != "17+" for t in chosen)
    assert [t.id for t in chosen] == [t.id for t in tasks if t in chosen]  # the tasks' own order
    again, _ = stratified_sample(tasks, 200, seed=0)
    other, _ = stratified_sample(tasks, 200, seed=1)
    assert again == chosen and other != chosen
    even, took = stratified_sample(_tasks({"0-4": 60, "5-8": 60, "9-12": 60, "13-16": 60}), 200, seed=3)
    assert set(took.values()) == {50}


@pytest.mark.alfworld
def test_the_command_writes_a_split_file_runs_read(tmp_path, monkeypatch):
    pytest.importorskip("alfworld")
    from evu_programs.envs.alfworld import generate_games
    from evu_programs.envs.alfworld.loader import load_split_file

    generate_games(tmp_path / "data", per_type=1, seed=5, split="unseen")
    monkeypatch.setenv("ALFWORLD_DATA", str(tmp_path / "data"))
    out = tmp_path / "sample.json"
    done = evu_in_process("alfworld", "sample-difficulty", "--out", str(out), "--n", "4")
    assert done.returncode == 0, done.stderr
    assert "wrote 4 of 6 unseen tasks" in done.stdout and "generated games" in done.stdout
    ids = json.loads(out.read_text())
    assert [t.id for t in load_split_file(out, "unseen")] == ids
    one_error_line(
        evu_in_process("alfworld", "sample-difficulty", "--out", str(out)), "--out"
    )  # not replaced
