"""Two processes train as one: `torchrun --nproc_per_node 2 -m evu_programs train-sft` on the
CPU (gloo) gives the losses of one process with the same global batch, and only the first
process writes the checkpoint and prints."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.train.sft_rows import write_sft

pytestmark = pytest.mark.slow


def _train(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, env=env, timeout=600)


def test_two_processes_train_like_one_with_the_same_global_batch(gold_run, tiny_base, tmp_path):
    data = write_sft(gold_run, tmp_path / "m.jsonl", "messages")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    common = ["train-sft", str(data), "--base-model", str(tiny_base), "--steps", "2", "--max-length",
              "8192", "--device", "cpu", "--precision", "fp32", "--seed", "3"]  # fmt: skip
    one = _train(
        [sys.executable, "-m", "evu_programs", *common, "--out", str(tmp_path / "one"), "--batch", "4"], env
    )
    assert one.returncode == 0, one.stderr[-2000:]
    launcher = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node",
        "2",
        "--master_port",
        "29517",
    ]
    two = _train(
        [*launcher, "-m", "evu_programs", *common, "--out", str(tmp_path / "two"), "--batch", "2"], env
    )
    assert two.returncode == 0, two.stderr[-2000:]
    assert two.stdout.count("trained ") == 1 and two.stdout.count("checkpoint: ") == 1  # the first prints

    def losses(out: str) -> list[float]:
        return [json.loads(line)["loss"] for line in (tmp_path / out / "loss.jsonl").read_text().splitlines()]

    assert len(losses("two")) == 2 and losses("two") == pytest.approx(losses("one"), rel=1e-4)
    written = sorted(p.name for p in (tmp_path / "two").iterdir())
    assert written == sorted(p.name for p in (tmp_path / "one").iterdir())  # one checkpoint, no extras
    assert not (tmp_path / ".two.training").exists()
