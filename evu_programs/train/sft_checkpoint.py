"""Resumable SFT runs: the Trainer's own checkpoints every `checkpoint_every` steps, and `resume`.

A checkpoint is transformers' `OUT/trainer/checkpoint-N/` (weights, optimiser, scheduler, RNG
states and the trainer state; only the last is kept). The run's config is written beside them
as `OUT/trainer/sft_config.json` when it starts. `train_sft(..., resume=True)` refuses a folder
without both, or one started with other settings (only how often it checkpoints and where it
logs may differ), then continues from the last checkpoint: the Trainer skips the batches that
checkpoint had seen, so the run takes the same steps as one never stopped. `loss.jsonl` is cut
back to the checkpoint's step. The finished run removes `OUT/trainer`, as before."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from evu_programs.errors import EvuError
from evu_programs.fileio import write_atomic
from evu_programs.train.resume import refuse_other_settings

__all__ = ["RESUME_MAY_CHANGE", "latest_checkpoint", "record_start", "check_resumable"]

#: Settings a resumed SFT run may set differently from the run it continues.
RESUME_MAY_CHANGE = frozenset({"checkpoint_every", "report_to"})
_CONFIG = "sft_config.json"
_STATE = "trainer_state.json"  # transformers' TRAINER_STATE_NAME


def _trainer_dir(out: Path) -> Path:
    return out / "trainer"


def latest_checkpoint(out: Path) -> Path | None:
    """The Trainer's newest whole checkpoint under `out`, if any. The Trainer writes
    `trainer_state.json` last, and removes the older checkpoint only after it, so a folder
    without it is a save the run was killed in, and the one before it is taken (transformers'
    `get_last_checkpoint` goes by the folder name alone)."""
    steps = {}
    for folder in _trainer_dir(out).glob("checkpoint-*"):
        step = folder.name.removeprefix("checkpoint-")
        if step.isdigit() and (folder / _STATE).is_file():
            steps[folder] = int(step)
    return max(steps, key=steps.__getitem__, default=None)


def record_start(out: Path, config: dict[str, Any]) -> None:
    """Write the run's config where a later `resume` compares it."""
    folder = _trainer_dir(out)
    folder.mkdir(parents=True, exist_ok=True)
    write_atomic(folder / _CONFIG, json.dumps(config, indent=2) + "\n")


def check_resumable(out: Path, config: dict[str, Any]) -> Path:
    """The checkpoint a resumed run starts from; one-line refusals for a folder that is no
    unfinished run of ours, a run of other settings, or one without a checkpoint yet."""
    try:
        saved = json.loads((_trainer_dir(out) / _CONFIG).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise EvuError(f"--resume: {out} holds no unfinished train-sft run of this version") from None
    refuse_other_settings(out, saved, config, RESUME_MAY_CHANGE)
    found = latest_checkpoint(out)
    if found is None:
        raise EvuError(f"--resume: {out} has no checkpoint yet (set --checkpoint-every): start it again")
    return found
